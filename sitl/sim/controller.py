"""The closed loop's attitude controller and the plan it flies.

The controller is a quaternion PID (the usual multicopter attitude loop, reduced to one stage): with the
attitude estimate ``q̂`` (NED from FRD) and the setpoint ``q_d``, the body-frame error is
``q_e = q_d⁻¹ ⊗ q̂`` taken in the short hemisphere (``w ≥ 0``), its rotation vector ``e = Log(q_e)``, and

    τ = J (−ωn² e − 2ζωn ω̂) − K_i ∫e dt

with ``ω̂`` the body rates that came with the estimate. Per axis, away from the torque limit, the closed loop is
the second-order system ``s² + 2ζωn s + ωn²`` (the integral is slow, ``K_i`` small, for steady gusts), so a step
settles to 2 % in about ``4/(ζωn)``; ``settling_bound_s`` adds the time a torque-limited slew takes and an
allowance for the measurement delay of the chain. The integrator is frozen while the torque saturates
(anti-windup) and reset at each new setpoint.

The controller knows nothing of MAVLink: ``update`` takes an attitude and its age; the closed loop feeds it
either the daemon's ATTITUDE_QUATERNION or the vehicle's true state. When the estimate is older than
``stale_after_s`` it commands zero torque and reports the stream as lost — a real autopilot's failsafe would
take over there; this one lets the vehicle drift so that the failure is visible in the figures.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimators import rotations as rot


@dataclass(frozen=True)
class ControllerParams:
    natural_frequency_rad_s: float = 10.0
    """ωn of the per-axis closed loop, rad/s."""
    damping: float = 1.0
    """ζ of the per-axis closed loop (dimensionless)."""
    integral_rad_s: float = 0.3
    """Integral action as a fraction of the proportional gain per second, 1/s (K_i = J ωn² · this)."""
    stale_after_s: float = 0.25
    """An attitude older than this (s) is not used: the stream is declared lost and the torque goes to zero."""
    delay_allowance_s: float = 0.15
    """What the chain's measurement delay and output rate may add to the settling time, s (for the bound)."""
    settle_band_deg: float = 2.0
    """A step has settled once the attitude error stays inside this band, degrees."""


@dataclass(frozen=True)
class Setpoint:
    t_s: float
    euler_rpy_deg: tuple[float, float, float]

    @property
    def quat_wxyz(self) -> np.ndarray:
        return rot.euler_to_quat(np.radians(np.asarray(self.euler_rpy_deg, dtype=float)))


def default_plan(short: bool = False) -> tuple[list[Setpoint], float]:
    """The attitude steps (20°) the closed loop flies, and the flight's duration, s.

    The long plan steps roll, pitch and yaw by 20° and back, 2 s apart, then holds level for the gusts (see
    ``sitl.harness.closed_loop.default_disturbances``); the short one (CI) is a roll step and back.
    """
    if short:
        return [Setpoint(0.0, (0, 0, 0)), Setpoint(1.0, (20, 0, 0)), Setpoint(2.5, (0, 0, 0))], 6.0
    plan = [
        Setpoint(0.0, (0, 0, 0)),
        Setpoint(1.0, (20, 0, 0)),
        Setpoint(3.0, (0, 0, 0)),
        Setpoint(5.0, (0, 20, 0)),
        Setpoint(7.0, (0, 0, 0)),
        Setpoint(9.0, (0, 0, 20)),
        Setpoint(11.0, (0, 0, 0)),
    ]
    return plan, 17.0


class AttitudeController:
    def __init__(self, inertia_kg_m2, torque_limit_n_m, params: ControllerParams | None = None):
        self.params = p = params or ControllerParams()
        self._inertia = np.asarray(inertia_kg_m2, dtype=float)
        self._limit = np.asarray(torque_limit_n_m, dtype=float)
        self._kp = self._inertia * p.natural_frequency_rad_s**2
        self._kd = self._inertia * 2.0 * p.damping * p.natural_frequency_rad_s
        self._ki = self._kp * p.integral_rad_s
        self._integral = np.zeros(3)
        self._setpoint_q = np.array([1.0, 0.0, 0.0, 0.0])
        self.stream_lost = False

    def set_setpoint(self, quat_wxyz) -> None:
        self._setpoint_q = rot.quat_normalize(np.asarray(quat_wxyz, dtype=float))
        self._integral = np.zeros(3)

    def track(self, quat_wxyz) -> None:
        """Move the setpoint along a trajectory: like ``set_setpoint`` but the integral is kept."""
        self._setpoint_q = rot.quat_normalize(np.asarray(quat_wxyz, dtype=float))

    def error_rotvec(self, quat_wxyz) -> np.ndarray:
        """The body-frame rotation vector from the setpoint to ``quat_wxyz``, rad."""
        q_e = rot.quat_mul(rot.quat_conj(self._setpoint_q), np.asarray(quat_wxyz, dtype=float))
        if q_e[0] < 0:
            q_e = -q_e
        return rot.quat_log(q_e)

    def update(self, quat_wxyz, rates_rad_s, age_s: float, dt_s: float) -> np.ndarray:
        """The torque to command (N·m, body) from an attitude estimate ``age_s`` old."""
        if quat_wxyz is None or age_s > self.params.stale_after_s:
            self.stream_lost = True
            self._integral = np.zeros(3)
            return np.zeros(3)
        self.stream_lost = False
        e = self.error_rotvec(quat_wxyz)
        tau = -self._kp * e - self._kd * np.asarray(rates_rad_s, dtype=float) - self._ki * self._integral
        saturated = np.abs(tau) >= self._limit
        self._integral = np.where(saturated, self._integral, self._integral + e * dt_s)
        return np.clip(tau, -self._limit, self._limit)

    def settling_bound_s(self, step_deg: float) -> float:
        """How long a ``step_deg`` step may take to settle into the band: the design's, plus slew and delay.

        The linear part is the 2 % envelope ``4/(ζωn)`` of the second-order loop; a torque-limited slew of the
        step at the weakest axis's angular acceleration adds ``2√(θ/α)`` at most (a bang-bang move); the
        chain's delay allowance comes on top. The figure is computed from the design alone, never from a run.
        """
        p = self.params
        linear = 4.0 / (p.damping * p.natural_frequency_rad_s)
        alpha = float(np.min(self._limit / self._inertia))
        slew = 2.0 * np.sqrt(np.radians(step_deg) / alpha)
        return linear + slew + p.delay_allowance_s
