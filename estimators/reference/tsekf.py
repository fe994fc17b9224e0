"""Reference of ``tsekf``: Suh's two-step extended Kalman filter (5.2)–(5.7), multiplicative, plain numpy.

The filter runs on the error ``δx = (δθ, δω, δb)`` (9) about the nominal attitude ``R``, body rate ``ω`` and gyro
bias ``b``, with ``R_true = R exp([δθ]×)``. Per sample, in the order ``estimators.tsekf`` gives:

1. process noise of the interval, ``P += diag(0, σ_α² Δt I, σ_b² Δt I)`` (Q of (5.7));
2. (5.2) the gyro update ``z₂ = ω + b`` (``h = [0 eᵢ eᵢ]``, variance ``σ_g²``), one axis at a time;
3. (5.7) the time update ``R ← R exp([ω Δt]×)``, ``P ← Φ P Φᵀ`` with
   ``Φ = [[exp([ωΔt]×)ᵀ, Δt I, 0], [0, I, 0], [0, 0, I]]``;
4. (an accelerometer sample beyond 16 g is a fault and skipped) (5.3) the observer ``f = |‖z₁‖² − 1| > δ`` with ``z₁ = a/g₀``; (5.4) while flagged
   ``r_i ← min(max(α₁ r_i + α₂ e_i², r_nom), r_max)``, (5.5) otherwise ``r_i ← α₁ r_i + (1 − α₁) r_nom``, with the residual
   ``e = z₁ + ĝ``, ``ĝ = Rᵀ e_z``;
5. (5.6) the accelerometer update ``z₁ = −Rᵀ e_z`` (``h_i`` row i of ``−[ĝ]×`` over δθ, variance ``r_i``), one
   axis at a time, relinearised at the attitude left by the previous axis;
6. the field test: ``χ² = ((‖m‖/n_ref − 1)/σ_n)² + ((dip − dip_ref)/σ_dip)²``, ``dip = asin(m̂ · ĝ)``,
   against ``−2 ln p_fa`` once the reference holds 1 s of field; a passing field refines the reference
   (gain ``Δt/min(age + Δt, T_ref)``), a failing one the candidate (restarted when inconsistent with it), which
   becomes the reference after ``T_new`` steady or ``T_max`` of rejection; the heading variance is divided by
   ``w = (χ²_thr/χ²)^p`` while disturbed (skipped below 1e-6); after a rejection a passing field is taken only
   while its heading innovation also passes its χ² test, until it has done so for ``T_ok`` without a break
   (or the field has passed for ``T_new``: then the heading is what is wrong, and the field is trusted);
7. the heading update from the field, ``δψ = ĝᵀ δθ`` (variance ``σ_ψ²/w``, inflated to ``δψ²/χ²_thr − hPhᵀ``
   when the innovation fails the χ² test), its gain kept to the heading (``k = ĝ hPhᵀ/(hPhᵀ + r)`` on δθ, 0 on
   the tilt, the rate and the bias); the first field after a 6D alignment sets the heading at once.

Each scalar update: gain ``k = P hᵀ / (h P hᵀ + r)``, Joseph form ``P ← (I − k h) P (I − k h)ᵀ + r k kᵀ``, and the
estimate ``k·innovation`` injected at once (``R ← R exp([δθ]×)``, ``ω += δω``, ``b ← clip(b + δb, ±b_max)``). A
covariance that stops being finite or positive on its diagonal is reset to its initial value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._so3 import (Series, accmag_matrix, dt_usable, exp_so3, gyro_usable, heading_error, orthonormalise,
                   rot_z, run_steps, skew, usable)

E_Z = np.array([0.0, 0.0, 1.0])
NX = 9


@dataclass
class State:
    r: np.ndarray = field(default_factory=lambda: np.eye(3))     # R, body → NED
    w: np.ndarray = field(default_factory=lambda: np.zeros(3))   # ω̂, rad/s
    bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p: np.ndarray = field(default_factory=lambda: np.zeros((NX, NX)))
    acc_var_g2: np.ndarray = field(default_factory=lambda: np.zeros(3))   # r_i of (5.4), (5.5)
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    initialised: bool = False
    heading_aligned: bool = False
    mag_ref_s: float = 0.0          # undisturbed field in the reference so far, s
    mag_ref: tuple = (0.0, 0.0)     # reference (norm, dip rad)
    mag_cand_s: float = 0.0         # how long the candidate has been steady, s (0: none)
    mag_cand: tuple = (0.0, 0.0)    # candidate (norm, dip rad)
    mag_disturbed_s: float = 0.0
    mag_ok_s: float = 0.0
    mag_pass_s: float = 0.0


MAG_REF_MIN_S = 1.0
MAG_WEIGHT_MIN = 1e-6


def initial_covariance(p) -> np.ndarray:
    return np.diag(np.repeat([p.init_attitude_std_rad ** 2, p.gyro_noise_rad_s ** 2,
                              p.init_bias_std_rad_s ** 2], 3))


def scalar_update(s: State, p, h: np.ndarray, r: float, innovation: float, heading_only: bool = False) -> None:
    ph = s.p @ h
    var = h @ ph + r
    if not (var > 0.0 and math.isfinite(var) and math.isfinite(innovation)):
        return
    k = ph / var
    if heading_only:                       # only the attitude about the vertical: k = h (h P hᵀ)/var
        k = np.concatenate([h[0:3] * ((var - r) / var), np.zeros(NX - 3)])
    i_kh = np.eye(NX) - np.outer(k, h)
    s.p = i_kh @ s.p @ i_kh.T + r * np.outer(k, k)                        # Joseph form
    dx = k * innovation
    s.r = orthonormalise(s.r @ exp_so3(dx[0:3]))
    s.w = s.w + dx[3:6]
    s.bias_rad_s = np.clip(s.bias_rad_s + dx[6:9], -p.gyro_bias_max_rad_s, p.gyro_bias_max_rad_s)


def gated_variance(s: State, p, h: np.ndarray, r: float, innovation: float) -> float:
    """χ² test (1 degree of freedom): ``r``, or inflated so that the innovation sits on the threshold."""
    hph = float(h @ s.p @ h)
    if innovation * innovation > p.heading_gate_chi2 * (hph + r):
        return innovation * innovation / p.heading_gate_chi2 - hph
    return r


def field_factor(s: State, p, m_unit: np.ndarray, mn: float, dt: float) -> float:
    """The field test (step 6): the factor on the heading variance, 0 to skip the update."""
    d = float(m_unit @ (s.r.T @ E_Z))
    dip = math.atan2(d, math.sqrt(max(1.0 - d * d, 0.0)))
    thr, x = -2.0 * math.log(p.mag_false_alarm), np.array([mn, dip])
    if s.mag_ref_s == 0.0:
        s.mag_ref, s.mag_ok_s = (mn, dip), p.mag_min_ok_s

    def chi2(ref):
        return ((mn / ref[0] - 1.0) / p.mag_norm_sd) ** 2 + ((dip - ref[1]) / p.mag_dip_sd_rad) ** 2

    c2 = 0.0 if s.mag_ref_s < MAG_REF_MIN_S else chi2(s.mag_ref)
    if c2 <= thr:
        if s.mag_ref_s > 0.0:
            s.mag_ref = tuple(np.array(s.mag_ref) + dt / min(s.mag_ref_s + dt, p.mag_ref_tau_s) * (x - s.mag_ref))
        s.mag_ref_s += dt
        s.mag_pass_s += dt
        s.mag_disturbed_s, s.mag_cand_s = 0.0, 0.0
        return 1.0
    s.mag_ok_s = s.mag_pass_s = 0.0
    s.mag_disturbed_s += dt
    if s.mag_cand_s > 0.0 and chi2(s.mag_cand) <= thr:
        s.mag_cand = tuple(np.array(s.mag_cand) + dt / min(s.mag_cand_s + dt, p.mag_ref_tau_s) * (x - s.mag_cand))
        s.mag_cand_s += dt
    else:
        s.mag_cand, s.mag_cand_s = (mn, dip), dt
    if s.mag_cand_s >= p.mag_new_s or s.mag_disturbed_s >= p.mag_reject_max_s:     # a new field accepted
        s.mag_ref, s.mag_ref_s = s.mag_cand, s.mag_cand_s
        s.mag_disturbed_s, s.mag_cand_s, s.mag_ok_s = 0.0, 0.0, p.mag_min_ok_s
        return 1.0
    w = (thr / c2) ** p.mag_weight_power
    return 1.0 / w if w > MAG_WEIGHT_MIN else 0.0


def step(s: State, p, gyr, acc, mag, dt: float) -> None:
    gyr_ok, an, mn = gyro_usable(gyr), usable(acc), usable(mag)
    if not s.initialised:
        r_y, ok_acc, _ = accmag_matrix(acc, mag, p.declination_rad)
        if ok_acc:
            s.r, s.initialised, s.heading_aligned = r_y, True, mn > 0.0
            s.p = initial_covariance(p)
            s.w = gyr.copy() if gyr_ok else np.zeros(3)
            s.acc_var_g2 = np.full(3, p.acc_noise_g ** 2)
        if gyr_ok:
            s.rates_rad_s = gyr - s.bias_rad_s
        return
    if dt_usable(dt):                                                      # 1. Q of (5.7)
        s.p = s.p + np.diag(np.repeat([0.0, p.angular_accel_noise_rad_s2 ** 2 * dt, p.bias_noise_rad_s ** 2 * dt], 3))
    if gyr_ok:                                                             # 2. (5.2)
        for i in range(3):
            h = np.zeros(NX)
            h[3 + i] = h[6 + i] = 1.0
            scalar_update(s, p, h, p.gyro_noise_rad_s ** 2, gyr[i] - (s.w[i] + s.bias_rad_s[i]))
    if dt_usable(dt):                                                      # 3. (5.7)
        e = exp_so3(s.w * dt)
        s.r = orthonormalise(s.r @ e)
        phi = np.eye(NX)
        phi[0:3, 0:3] = e.T
        phi[0:3, 3:6] = dt * np.eye(3)
        s.p = phi @ s.p @ phi.T
        s.p = 0.5 * (s.p + s.p.T)
    if 0.0 < an < 16.0 * p.gravity_m_s2:                                    # beyond 16 g: a faulty sample
        z = acc / p.gravity_m_s2
        disturbed = abs(z @ z - 1.0) > p.observer_threshold_g2            # 4. (5.3)
        res = z + s.r.T @ E_Z
        r_nom, a1 = p.acc_noise_g ** 2, p.alpha1
        if disturbed:
            s.acc_var_g2 = np.minimum(np.maximum(a1 * s.acc_var_g2 + p.alpha2 * res * res, r_nom),
                                      p.acc_variance_max_g2)                      # (5.4), bounded
        else:
            s.acc_var_g2 = a1 * s.acc_var_g2 + (1.0 - a1) * r_nom                       # (5.5)
        for i in range(3):                                                 # 5. (5.6)
            g_hat = s.r.T @ E_Z
            h = np.zeros(NX)
            h[0:3] = -skew(g_hat)[i]
            scalar_update(s, p, h, s.acc_var_g2[i], z[i] + g_hat[i])
    if mn > 0.0:
        factor = field_factor(s, p, mag / mn, mn, dt if dt_usable(dt) else 0.0)  # 6. the field test
        dpsi, ok = heading_error(s.r, mag / mn, p.declination_rad)         # 7. heading
        if ok and not s.heading_aligned:
            s.r, s.heading_aligned = rot_z(dpsi) @ s.r, True
        elif ok:
            h = np.zeros(NX)
            h[0:3] = s.r.T @ E_Z
            r = factor * p.heading_noise_rad ** 2
            if factor == 1.0 and s.mag_ok_s < p.mag_min_ok_s:                # re-acquiring after a rejection
                if gated_variance(s, p, h, r, dpsi) == r:                   # the innovation passes too
                    s.mag_ok_s += dt if dt_usable(dt) else 0.0
                    scalar_update(s, p, h, r, dpsi, heading_only=True)
                elif s.mag_pass_s >= p.mag_new_s:                           # a steady field: the heading is wrong
                    s.mag_ok_s = p.mag_min_ok_s
                    scalar_update(s, p, h, gated_variance(s, p, h, r, dpsi), dpsi, heading_only=True)
                else:
                    s.mag_ok_s = 0.0
            elif factor > 0.0:
                scalar_update(s, p, h, gated_variance(s, p, h, r, dpsi), dpsi, heading_only=True)
    d = np.diag(s.p)
    if not (np.all(d >= 0.0) and np.all(np.isfinite(s.p))):
        s.p = initial_covariance(p)
    s.w = np.where(np.isfinite(s.w), s.w, 0.0)
    s.rates_rad_s = s.w.copy()


def run(p, gyr_rad_s, acc_m_s2, mag, dt_s) -> Series:
    """The TSEKF over N samples (FRD body frame; ``mag`` None: 6D; ``dt_s`` a float or (N,))."""
    return run_steps(State(), step, lambda s: (s.r, s.rates_rad_s, s.bias_rad_s), p, gyr_rad_s, acc_m_s2, mag, dt_s)
