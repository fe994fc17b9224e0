"""The accelerometer-and-magnetometer attitude (thesis chapter 2) as an estimator: no filtering.

Each sample's attitude is (2.10) pitch, (2.11) roll — or, while |pitch| ≥ ``gimbal_switch_deg``, the (2.16)
roll from gravity and field, on the branch nearest the previous roll — and the (2.5) tilt-compensated
heading plus the declination. (2.16) takes the field's inclination from a running estimate learnt while
|pitch| is below the switch (``inclination_tau_s``). This is the "A" input of the complementary filters (Fig. 4.1) and the
accelerometer-only baseline of the tests. Without a usable field (6D) the yaw is held (0 until a field
arrives); without a usable accelerometer the whole attitude is held. Rates are the raw gyro (no bias
estimate), held over a bad gyro sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from ._kernels import kernel
from .base import Estimator, param

__all__ = ["AccMag"]

A_EUL = K.S_HEADER         # last roll, pitch, yaw (3)
A_BRANCH = A_EUL + 3       # 1 when the last roll came from (2.16), 0 for (2.11)
A_ACC = A_BRANCH + 1       # 1 if the last accelerometer sample was usable
A_MAG = A_ACC + 1          # 1 if the last magnetometer sample was usable
A_SINC = A_MAG + 1         # running estimate of sin(field inclination), for (2.16)
A_SINC_OK = A_SINC + 1     # 1 once A_SINC holds an estimate
ACCMAG_STATE_SIZE = A_SINC_OK + 1


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    decl, switch, tau = coeffs[0], coeffs[1], coeffs[2]
    sin_incl = state[A_SINC] if state[A_SINC_OK] != 0.0 else math.nan
    roll, pitch, yaw, branch, ok_a, ok_m = K.accmag_euler(acc, mag, decl, switch, state[A_EUL],
                                                          state[K.S_INIT] != 0.0, sin_incl)
    if ok_a:
        K.track_inclination(state, A_SINC, A_SINC_OK, acc, mag, pitch, switch, dt, tau)
    state[A_ACC] = 1.0 if ok_a else 0.0
    state[A_MAG] = 1.0 if ok_m else 0.0
    if ok_a:
        if not ok_m:
            yaw = state[A_EUL + 2]  # 6D: hold the heading
        state[A_EUL] = roll
        state[A_EUL + 1] = pitch
        state[A_EUL + 2] = yaw
        state[A_BRANCH] = branch
        K.set_state_quat(state, K.euler_to_quat(roll, pitch, yaw))
        state[K.S_INIT] = 1.0
    if K.gyro_ok(gyr, 1.0):
        K.corrected_rates(state, gyr)
    K.write_output(state, out)


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])


class AccMag(Estimator):
    """Attitude from accelerometer and magnetometer alone, (2.5), (2.10), (2.11), (2.16)."""

    name = "accmag"
    STATE_SIZE = ACCMAG_STATE_SIZE
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    @dataclass(frozen=True)
    class Params:
        declination_rad: float = param(0.0, "Magnetic declination in rad (east positive), added to the "
                                            "magnetic heading (2.5).", lo=-math.pi, hi=math.pi)
        gimbal_switch_deg: float = param(80.0, "|pitch| in degrees from which the roll comes from gravity and "
                                               "field (2.16) instead of gravity alone (2.11).", lo=0.0, hi=90.0)
        inclination_tau_s: float = param(10.0, "Time constant in s of the running estimate of the field's "
                                               "inclination that (2.16) uses.", lo=0.0, hi=1e6, lo_open=True)

    def _coefficients(self, p) -> np.ndarray:
        return np.array([p.declination_rad, math.radians(p.gimbal_switch_deg), p.inclination_tau_s])

    def _on_set_attitude(self, state: np.ndarray) -> None:
        from .rotations import quat_to_euler
        state[A_EUL:A_EUL + 3] = quat_to_euler(state[K.S_Q:K.S_Q + 4])

    def _diagnostics(self, state: np.ndarray) -> dict:
        return {"gimbal_branch": int(state[A_BRANCH]), "acc_valid": bool(state[A_ACC]),
                "mag_valid": bool(state[A_MAG]),
                "field_inclination_rad": float(math.asin(min(max(state[A_SINC], -1.0), 1.0)))}
