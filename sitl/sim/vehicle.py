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
        self._inertia_t = tuple(float(v) for v in self._inertia)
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
        if not self.params.gusts:
            return total
        for gust in self.params.gusts:
            total += gust.value(t_s)
        return total

    def external_acceleration(self, t_s: float) -> np.ndarray:
        total = np.zeros(3)
        if not self.params.external_accelerations:
            return total
        for pulse in self.params.external_accelerations:
            total += pulse.value(t_s)
        return total

    def _derivative(self, t_s: float, q, w, tau):
        """(q̇, ω̇) as tuples of floats: 4-vector numpy calls cost more than the arithmetic, in a real-time loop."""
        qw, qx, qy, qz = q
        p, r_q, r = w
        # q̇ = ½ q ⊗ (0, ω), Hamilton product written out
        q_dot = (0.5 * (-qx * p - qy * r_q - qz * r), 0.5 * (qw * p + qy * r - qz * r_q),
                 0.5 * (qw * r_q + qz * p - qx * r), 0.5 * (qw * r + qx * r_q - qy * p))
        jx, jy, jz = self._inertia_t
        hx, hy, hz = jx * p, jy * r_q, jz * r
        dist = self.disturbance_torque(t_s) if self.params.gusts else (0.0, 0.0, 0.0)
        # J ω̇ = τ − ω × Jω
        w_dot = ((tau[0] + dist[0] - (r_q * hz - r * hy)) / jx,
                 (tau[1] + dist[1] - (r * hx - p * hz)) / jy,
                 (tau[2] + dist[2] - (p * hy - r_q * hx)) / jz)
        return q_dot, w_dot

    def step(self, torque_cmd_n_m, dt_s: float) -> None:
        """Advance by ``dt_s`` with the commanded torque (clipped to the limits) held over the step (RK4)."""
        if dt_s <= 0:
            raise ValueError(f"Vehicle.step: dt_s must be positive, got {dt_s}")
        tau_arr = np.clip(np.asarray(torque_cmd_n_m, dtype=float), -self._limit, self._limit)
        self.applied_torque_n_m = tau_arr
        tau = tuple(float(v) for v in tau_arr)
        s = self.state
        t, q, w = s.t_s, tuple(s.quat_wxyz.tolist()), tuple(s.rates_rad_s.tolist())
        h = dt_s / 2

        def add(a, k, b):
            return tuple(ai + k * bi for ai, bi in zip(a, b))

        k1q, k1w = self._derivative(t, q, w, tau)
        k2q, k2w = self._derivative(t + h, add(q, h, k1q), add(w, h, k1w), tau)
        k3q, k3w = self._derivative(t + h, add(q, h, k2q), add(w, h, k2w), tau)
        k4q, k4w = self._derivative(t + dt_s, add(q, dt_s, k3q), add(w, dt_s, k3w), tau)
        q = np.array([q[i] + dt_s / 6 * (k1q[i] + 2 * k2q[i] + 2 * k3q[i] + k4q[i]) for i in range(4)])
        w = np.array([w[i] + dt_s / 6 * (k1w[i] + 2 * k2w[i] + 2 * k3w[i] + k4w[i]) for i in range(3)])
        q = q / np.sqrt(q @ q)
        if q[0] < 0:  # keep one hemisphere so that logged quaternions are continuous
            q = -q
        self.state = VehicleState(t_s=t + dt_s, quat_wxyz=q, rates_rad_s=w)

    def imu(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(gyr rad/s, specific force m/s², magnetic field µT), ideal, in the FRD body frame, now."""
        s = self.state
        earth = np.stack([self.external_acceleration(s.t_s) - GRAVITY_NED_M_S2, FIELD_NED_UT])
        acc, mag = rot.quat_rotate(rot.quat_conj(s.quat_wxyz), earth)  # Rᵀ v: earth → body
        return s.rates_rad_s.copy(), acc, mag
