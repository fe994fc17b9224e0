"""A rigid-body vehicle for the closed loop: attitude dynamics, disturbances and what an IMU on it reads.

State: the attitude ``q`` (w, x, y, z; NED from FRD body, as everywhere in this project) and the body rates
``ω`` (rad/s, FRD). Dynamics, with the inertia ``J`` (a diagonal, principal axes along FRD):

    q̇ = ½ q ⊗ (0, ω)                      (quaternion kinematics)
    J ω̇ = τ_cmd,sat + τ_dist(t) − ω × Jω    (Euler's equation)

``τ_cmd`` is clipped per axis to the actuator limit; ``τ_dist`` is the sum of the gusts (1 − cos pulses,
which start and end without a jump). Integration is classical RK4 over (q, ω) with the commanded torque held
over the step (a zero-order hold, as a real controller applies it) and the quaternion renormalised after each
step.

The vehicle does not translate; an external acceleration (a shove, a turn) is a prescribed NED acceleration
``a_ext(t)`` that the accelerometer sees on top of gravity: ``f_body = Rᵀ (a_ext − g)`` with
``g = (0, 0, +9.81)`` NED, so a level vehicle at rest reads ``(0, 0, −9.81)`` (architecture.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators import rotations as rot

GRAVITY_NED_M_S2 = np.array([0.0, 0.0, 9.81])
# The earth magnetic field in NED, µT: 49 µT at 64° inclination (central Europe), north along x.
FIELD_NED_UT = 49.0 * np.array([np.cos(np.radians(64.0)), 0.0, np.sin(np.radians(64.0))])


@dataclass(frozen=True)
class Pulse:
    """A 1 − cos pulse of a 3-vector: zero before ``start_s``, peak ``peak`` at mid-pulse, zero after."""

    start_s: float
    duration_s: float
    peak: tuple[float, float, float]

    def value(self, t_s: float) -> np.ndarray:
        u = (t_s - self.start_s) / self.duration_s
        if u <= 0.0 or u >= 1.0:
            return np.zeros(3)
        return np.asarray(self.peak, dtype=float) * 0.5 * (1.0 - np.cos(2.0 * np.pi * u))

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


@dataclass(frozen=True)
class VehicleParams:
    """A small quadrotor's attitude dynamics."""

    inertia_kg_m2: tuple[float, float, float] = (0.02, 0.02, 0.04)
    """Principal moments of inertia about body x (roll), y (pitch), z (yaw), kg·m²."""
    torque_limit_n_m: tuple[float, float, float] = (0.6, 0.6, 0.3)
    """The largest torque the actuators give about each body axis, N·m (commands are clipped to it)."""
    gusts: tuple[Pulse, ...] = ()
    """Disturbance torques (body frame, N·m), summed."""
    external_accelerations: tuple[Pulse, ...] = ()
    """Accelerations of the vehicle in the NED frame (m/s²) that the accelerometer reads besides gravity."""


@dataclass
class VehicleState:
    t_s: float = 0.0
    quat_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))


class Vehicle:
    """The rigid body; ``step(torque, dt)`` advances it, ``imu()`` says what a body-frame IMU reads now."""

    def __init__(self, params: VehicleParams | None = None, quat_wxyz=None, rates_rad_s=None):
        self.params = params or VehicleParams()
        self._inertia = np.asarray(self.params.inertia_kg_m2, dtype=float)
        self._limit = np.asarray(self.params.torque_limit_n_m, dtype=float)
        if np.any(self._inertia <= 0) or np.any(self._limit <= 0):
            raise ValueError("VehicleParams: inertia_kg_m2 and torque_limit_n_m must be positive on every axis")
        self.state = VehicleState()
        if quat_wxyz is not None:
            self.state.quat_wxyz = rot.quat_normalize(np.asarray(quat_wxyz, dtype=float))
        if rates_rad_s is not None:
            self.state.rates_rad_s = np.asarray(rates_rad_s, dtype=float).copy()
        self.applied_torque_n_m = np.zeros(3)

    def disturbance_torque(self, t_s: float) -> np.ndarray:
        total = np.zeros(3)
        for gust in self.params.gusts:
            total += gust.value(t_s)
        return total

    def external_acceleration(self, t_s: float) -> np.ndarray:
        total = np.zeros(3)
        for pulse in self.params.external_accelerations:
            total += pulse.value(t_s)
        return total

    def _derivative(self, t_s: float, q: np.ndarray, w: np.ndarray, tau: np.ndarray):
        q_dot = 0.5 * rot.quat_mul(q, np.array([0.0, w[0], w[1], w[2]]))
        torque = tau + self.disturbance_torque(t_s)
        w_dot = (torque - np.cross(w, self._inertia * w)) / self._inertia
        return q_dot, w_dot

    def step(self, torque_cmd_n_m, dt_s: float) -> None:
        """Advance by ``dt_s`` with the commanded torque (clipped to the limits) held over the step (RK4)."""
        if dt_s <= 0:
            raise ValueError(f"Vehicle.step: dt_s must be positive, got {dt_s}")
        tau = np.clip(np.asarray(torque_cmd_n_m, dtype=float), -self._limit, self._limit)
        self.applied_torque_n_m = tau
        s = self.state
        t, q, w = s.t_s, s.quat_wxyz, s.rates_rad_s
        k1q, k1w = self._derivative(t, q, w, tau)
        k2q, k2w = self._derivative(t + dt_s / 2, q + dt_s / 2 * k1q, w + dt_s / 2 * k1w, tau)
        k3q, k3w = self._derivative(t + dt_s / 2, q + dt_s / 2 * k2q, w + dt_s / 2 * k2w, tau)
        k4q, k4w = self._derivative(t + dt_s, q + dt_s * k3q, w + dt_s * k3w, tau)
        q = q + dt_s / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        w = w + dt_s / 6 * (k1w + 2 * k2w + 2 * k3w + k4w)
        q = rot.quat_normalize(q)
        if q[0] < 0:  # keep one hemisphere so that logged quaternions are continuous
            q = -q
        self.state = VehicleState(t_s=t + dt_s, quat_wxyz=q, rates_rad_s=w)

    def imu(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gyr rad/s, specific force m/s², magnetic field µT), ideal, in the FRD body frame, now."""
        s = self.state
        q_body_from_ned = rot.quat_conj(s.quat_wxyz)
        acc = rot.quat_rotate(q_body_from_ned, self.external_acceleration(s.t_s) - GRAVITY_NED_M_S2)
        mag = rot.quat_rotate(q_body_from_ned, FIELD_NED_UT)
        return s.rates_rad_s.copy(), acc, mag
