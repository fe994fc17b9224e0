"""Reference of ``pcf`` (and of the PCF inside ``acf``): Mahony's passive complementary filter (5.1), plain numpy.

(5.1) ``dR̂/dt = R̂ (Ω× + k_P ω_mes×)``, ``ω_mes = vex(π_a(R̃))``, ``R̃ = R̂ᵀ R_y``, and Mahony's bias integrator
``db̂/dt = −k_I ω_mes``, with ``Ω = ω_y − b̂``. Per sample (Lie splitting: propagate, then correct against the
measurement of the same instant), as ``estimators.pcf`` states it:

    R̂⁻ = R̂ exp([Ω Δt]×)
    ω_mes = vex(π_a(R̂⁻ᵀ R_y))                       (9D: R_y from gravity and the horizontal field)
          = ĝ_meas × ĝ_est                           (6D: R_y with the estimate's heading)
    ω_mes ← w ω_mes + (1 − w) sin(δψ) ĝ_est          (the heading's share the accelerometer weight w removed)
    R̂ = R̂⁻ exp([min(k_P Δt, 1) ω_mes]×),   b̂ ← clip(b̂ − k_I Δt ω_mes, ±b_max) while |ω_mes| < windup

The first usable accelerometer sample aligns R̂ = R_y; the first usable field after a 6D alignment turns the
heading onto it at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._so3 import (Series, accmag_matrix, dt_usable, exp_so3, gyro_usable, heading_error, orthonormalise, pi_a,
                   rot_z, run_steps, usable, vex)

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass
class State:
    r: np.ndarray = field(default_factory=lambda: np.eye(3))   # R̂, body → NED
    bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))  # Ω of the last usable gyro sample
    initialised: bool = False
    heading_aligned: bool = False


def step(s: State, p, gyr, acc, mag, dt: float, acc_weight: float = 1.0) -> None:
    """One sample of (5.1) on ``s`` (``p``: ``PCF.Params`` or anything with its fields)."""
    gyr_ok = gyro_usable(gyr)
    an, mn = usable(acc), usable(mag)
    if not s.initialised:                               # alignment from this sample's R_y
        r_y, ok_acc, _ = accmag_matrix(acc, mag, p.declination_rad)
        if ok_acc:
            s.r, s.initialised, s.heading_aligned = r_y, True, mn > 0.0
        if gyr_ok:
            s.rates_rad_s = gyr - s.bias_rad_s
        return
    if not dt_usable(dt):
        if gyr_ok:
            s.rates_rad_s = gyr - s.bias_rad_s
        return
    r = s.r
    if gyr_ok:                                          # R̂⁻ = R̂ exp([Ω Δt]×)
        s.rates_rad_s = gyr - s.bias_rad_s
        r = r @ exp_so3(s.rates_rad_s * dt)
    m_unit = mag / mn if mn > 0.0 else np.zeros(3)
    if mn > 0.0 and not s.heading_aligned:              # first field after a 6D alignment: take its heading
        dpsi, ok = heading_error(r, m_unit, p.declination_rad)
        if ok:
            r, s.heading_aligned = rot_z(dpsi) @ r, True
    w = min(max(acc_weight, 0.0), 1.0)
    omega_mes = np.zeros(3)
    acc_used = an > 0.0 and w > 0.0
    if acc_used:
        r_y, _, ok_mag = accmag_matrix(acc, mag, p.declination_rad)
        if ok_mag:
            omega_mes = w * vex(pi_a(r.T @ r_y))                       # (5.1)
        else:
            omega_mes = w * np.cross(-acc / an, r.T @ E_Z)             # 6D: ĝ_meas × ĝ_est
    if mn > 0.0 and (w < 1.0 or not acc_used):
        me = r @ m_unit                                 # the heading from the field and the estimated tilt
        h = math.hypot(me[0], me[1])
        if h >= 0.05:
            sin_dpsi = (math.sin(p.declination_rad) * me[0] - math.cos(p.declination_rad) * me[1]) / h
            omega_mes = omega_mes + ((1.0 - w) if acc_used else 1.0) * sin_dpsi * (r.T @ E_Z)
    s.r = orthonormalise(r @ exp_so3(min(p.kp_1_s * dt, 1.0) * omega_mes))
    if gyr_ok and np.linalg.norm(omega_mes) < p.bias_windup_rad:       # anti-windup
        s.bias_rad_s = np.clip(s.bias_rad_s - p.ki_1_s2 * dt * omega_mes,
                               -p.gyro_bias_max_rad_s, p.gyro_bias_max_rad_s)


def run(p, gyr_rad_s, acc_m_s2, mag, dt_s) -> Series:
    """The PCF over N samples (FRD body frame; ``mag`` None: 6D; ``dt_s`` a float or (N,))."""
    return run_steps(State(), step, lambda s: (s.r, s.rates_rad_s, s.bias_rad_s), p, gyr_rad_s, acc_m_s2, mag, dt_s)
