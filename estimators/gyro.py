"""Gyro integration alone as an estimator (the "G" input of the complementary filters, Fig. 4.1).

Aligned once from the first usable accelerometer (and magnetometer) sample by (2.10), (2.11), (2.5); then
only the gyro: by default ``q ← q ⊗ Exp(ω ΔT)`` (exact for a rate constant over the interval, no
singularity), or with ``euler_kinematics`` the thesis's (2.17) corrected and (2.18) on unwrapped Euler
angles (singular at ±90° pitch, where cos θ is floored at ``cos_pitch_min``). No bias estimate: the
output drifts with the gyro's bias, which is the point of the complementary filters.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from ._kernels import kernel
from .base import Estimator, param
from .rotations import quat_to_euler

__all__ = ["Gyro"]

G_EUL = K.S_HEADER         # unwrapped roll, pitch, yaw of the (2.18) integration (3)
GYRO_STATE_SIZE = G_EUL + 3


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    decl, euler_mode, cmin = coeffs[0], coeffs[1] != 0.0, coeffs[2]
    gyr_ok = K.gyro_ok(gyr, dt)
    if state[K.S_INIT] == 0.0:
        if K.align(state, acc, mag, decl):
            e = K.quat_to_euler(K.state_quat(state))
            state[G_EUL] = e[0]
            state[G_EUL + 1] = e[1]
            state[G_EUL + 2] = e[2]
    elif gyr_ok:
        w = K.corrected_rates(state, gyr)
        if euler_mode:
            r, p, y = K.euler_step(state[G_EUL], state[G_EUL + 1], state[G_EUL + 2], w[0], w[1], w[2], dt,
                                   cmin)  # (2.17), (2.18)
            state[G_EUL] = r
            state[G_EUL + 1] = p
            state[G_EUL + 2] = y
            K.set_state_quat(state, K.euler_to_quat(r, p, y))
        else:
            K.set_state_quat(state, K.quat_integrate(K.state_quat(state), w, dt))
    if K.gyro_ok(gyr, 1.0):
        K.corrected_rates(state, gyr)
    K.write_output(state, out)


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])


class Gyro(Estimator):
    """Gyro integration from an accelerometer/magnetometer initial alignment."""

    name = "gyro"
    STATE_SIZE = GYRO_STATE_SIZE
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    @dataclass(frozen=True)
    class Params:
        declination_rad: float = param(0.0, "Magnetic declination in rad (east positive), for the initial "
                                            "heading (2.5).", lo=-math.pi, hi=math.pi)
        euler_kinematics: bool = param(False, "Integrate Euler angles by (2.17), (2.18) instead of the "
                                              "quaternion (the thesis's form; singular at ±90° pitch).")
        cos_pitch_min: float = param(1e-3, "Floor on |cos pitch| in (2.17), bounding tan and sec "
                                           "(dimensionless).", lo=1e-9, hi=1.0)

    def _coefficients(self, p) -> np.ndarray:
        return np.array([p.declination_rad, 1.0 if p.euler_kinematics else 0.0, p.cos_pitch_min])

    def _on_set_attitude(self, state: np.ndarray) -> None:
        state[G_EUL:G_EUL + 3] = quat_to_euler(state[K.S_Q:K.S_Q + 4])
