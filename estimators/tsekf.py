"""Suh's two-step extended Kalman filter (thesis (5.2)–(5.7)) with the adaptive accelerometer covariance.

Structure per sample, as the thesis orders it (Fig. 5.4):

1. (5.2) first measurement update, with the gyroscope: ``z₂ = ω + b + v₂`` (``C₂ = [0 I I]``, ``R₂ = σ_g² I``);
2. (5.3) the observer ``f = |a_x² + a_y² + a_z² − 1| > δ`` (accelerometer in g) flags external acceleration;
3. (5.4) while flagged, ``r_k = max(α₁ r_{k−1} + α₂ e², r_nom)`` per axis, with ``e = z₁ − C₁ x̂_{k,g}`` the
   accelerometer residual after step 1 (squared, so that it has the units of a variance);
   (5.5) otherwise ``r_k = α₁ r_{k−1} + (1 − α₁) r_nom``: a decay towards the nominal. The printed
   ``α₁ r_{k−1} + r_nom`` would settle at ``r_nom/(1 − α₁)``, not at the nominal the text describes;
4. (5.6) second measurement update, with the accelerometer: ``z₁ = f/g₀ = −R(q)ᵀ e_z + v₁`` with covariance
   ``R₁ = diag(r_k)``, Joseph-form covariance update as printed;
5. (5.7) time update ``x̂⁻_{k+1} = Φ_k x̂_k``, ``P⁻ = Φ P Φᵀ + Q``.

Our kernel receives each sample with the interval since the previous one, and a gyro sample is the rate
over that interval (as every estimator here integrates it). So per sample it adds the process noise of the
interval, runs step 1 with the new gyro sample, propagates the attitude over the interval with the updated
rate (5.7), then steps 2–4 with the new accelerometer: the thesis's cycle, with the prediction moved to
where the rate it uses was measured.

Realisation. The state is the attitude quaternion ``q``, the body rate ``ω`` and the gyro bias ``b``; the
filter runs on the 9-dimensional error ``δx = (δθ, δω, δb)`` with ``q_true = q ⊗ Exp(δθ)`` (a
multiplicative EKF, so the quaternion stays unit and every orientation is covered). Linearisations:
``∂(−R(q ⊗ Exp δθ)ᵀ e_z)/∂δθ = −[ĝ]×`` with ``ĝ = R(q)ᵀ e_z``; ``Φ = [[Exp(ωΔt)ᵀ, Δt I, 0], [0, I, 0],
[0, 0, I]]``; ``Q = diag(0, σ_α² Δt I, σ_b² Δt I)`` (a random-walk body rate of angular-acceleration
density σ_α, a random-walk bias). Measurements with diagonal covariance are processed one axis at a time
(equal to the joint update for a fixed linearisation point) and injected at once.

The thesis's filter has no magnetometer; heading here gets a third, scalar update from the field,
``δψ = ĝᵀ δθ`` with the measured ``δψ`` of ``_kernels.heading_error``. Its gain is kept to the heading
(``k = ĝ hPhᵀ/(hPhᵀ + σ_ψ²)`` on δθ, nothing on the tilt, the rate or the bias): with the Kalman gain, P's
correlations let a disturbed field, or the field during vibration, move the tilt and the bias (46° tilt under
a synthetic vibration, 5–13° heading left after a passing magnet). The innovation passes a χ² test (1 degree of
freedom); beyond it the variance is inflated until the innovation sits on the threshold (bounded pull, and
the heading's P grows, so a true error is still taken). Without a field the filter runs in 6D.

Magnetic disturbances (issue 10; the thesis's future work, chapter 7). The field's norm and its dip below the
estimated horizontal (``asin(m̂ · ĝ)``: no heading needed) are compared with a learnt reference by a χ² test
with two degrees of freedom from a noise model, ``((‖m‖/‖m‖_ref − 1)/σ_n)² + ((dip − dip_ref)/σ_dip)² >
−2 ln p_fa`` (``_field_test``). A field that passes refines the reference; a disturbed one has its heading
variance divided by ``(χ²_thr/χ²)^p`` (p = 50 by default: practically skipped) so the heading runs on the gyro
while P's heading variance grows. Re-acquisition: after a rejection, a field that passes is taken only while its
heading innovation passes its χ² test too, until both have agreed for ``mag_min_ok_s`` (an attached magnet's
field meets the reference's norm and dip at a few orientations with any azimuth, and the grown P would let it
pull hard); a field steady for ``mag_new_s`` is trusted even against the heading (then the heading is what
drifted). A disturbed field that stays steady for ``mag_new_s`` (its own running mean, the candidate), or any
field after ``mag_reject_max_s``, becomes the new reference: a sensor turning in place near a magnet cannot
tell its field from the Earth's, and the heading then follows the new field (the test's limit). The defaults
of ``heading_noise_rad`` and ``mag_weight_power`` were chosen by cross-validation on BROAD
(scripts/tune_tsekf.py, docs/results.md); ``σ_n``, ``σ_dip`` and ``p_fa`` are acf-plus's noise model.

Robustness (issue 10): the adaptive variance (5.4) is bounded by ``acc_variance_max_g2``: its residual holds
the filter's own tilt error, so an unbounded r grew on a wrong tilt and never let the accelerometer correct it;
and an accelerometer sample beyond 16 g is treated as a fault (skipped).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from ._kernels import Layout, Slot, kernel
from .base import Estimator, param

__all__ = ["TSEKF"]

NX = 9
ACC_PLAUSIBLE_G = 16.0  # the largest common MEMS accelerometer range: a larger specific force is a faulty sample
# The field test waits until the reference holds this much undisturbed field (s): by then the tilt has settled
# from its one-sample alignment (initial σ 0.1 rad, σ_acc 0.1 g: about a second) and the mean is far less noisy
# than one sample; after a new field is accepted the same holds.
MAG_REF_MIN_S = 1.0
MAG_WEIGHT_MIN = 1e-6  # a disturbed field weighted less than this is skipped (its variance would be ≥ 1e6 σ_ψ²)
TSEKF_STATE = Layout("tsekf state", [
    Slot("covariance", NX * NX, "error covariance P of (δθ, δω, δb), row-major"),
    Slot("rate_rad_s", 3, "estimated body rate ω̂, rad/s"),
    Slot("acc_variance_g2", 3, "adaptive accelerometer variances r_k of (5.4), (5.5), g²", diag="floats"),
    Slot("observer_disturbed", 1, "1.0 while the observer (5.3) flags external acceleration", diag="bool"),
    Slot("observer_f_g2", 1, "f of (5.3), g²", diag="float"),
    Slot("external_acceleration", 1, "unexplained specific force ‖f + R̂ᵀ g e_z‖ before the update, m/s²",
         diag="float"),
    Slot("heading_aligned", 1, "1.0 once the heading is aligned from the field", diag="bool"),
    Slot("mag_ref_s", 1, "how long undisturbed fields have gone into the reference, s (0: none yet)"),
    Slot("mag_ref_norm", 1, "reference field norm, the magnetometer's unit", diag="float"),
    Slot("mag_ref_dip_rad", 1, "reference dip of the field below the estimated horizontal, rad", diag="float"),
    Slot("mag_cand_s", 1, "how long the candidate field has been steady while disturbed, s (0: none)"),
    Slot("mag_cand_norm", 1, "candidate field norm, the magnetometer's unit"),
    Slot("mag_cand_dip_rad", 1, "candidate field dip, rad"),
    Slot("mag_disturbed", 1, "1.0 while the field fails its norm-and-dip test", diag="bool"),
    Slot("mag_disturbed_s", 1, "how long the field has failed the test without a break, s", diag="float"),
    Slot("mag_ok_s", 1, "how long, after a rejection, field and heading innovation have agreed without a break, s"),
    Slot("mag_pass_s", 1, "how long the field has passed its norm-and-dip test without a break, s"),
    Slot("mag_chi2", 1, "χ² (2 degrees of freedom) of the field's norm and dip against the reference",
         diag="float"),
], start=K.S_HEADER)
TSEKF_SCRATCH = Layout("tsekf scratch of one scalar update", [
    Slot("p_h", NX, "P·hᵀ", role="scratch"),
    Slot("a_h", NX, "(I − k h) P hᵀ", role="scratch"),
    Slot("gain", NX, "the gain k", role="scratch"),
    Slot("h", NX, "the measurement row h of the scalar update in progress", role="scratch"),
], start=TSEKF_STATE.end, kind="scratch")
T_P = TSEKF_STATE.covariance
T_W = TSEKF_STATE.rate_rad_s
T_R = TSEKF_STATE.acc_variance_g2
T_DIST = TSEKF_STATE.observer_disturbed
T_F = TSEKF_STATE.observer_f_g2
T_EXT = TSEKF_STATE.external_acceleration
T_HEAD = TSEKF_STATE.heading_aligned
T_MREF_S = TSEKF_STATE.mag_ref_s
T_MREF_N = TSEKF_STATE.mag_ref_norm
T_MREF_D = TSEKF_STATE.mag_ref_dip_rad
T_MCAND_S = TSEKF_STATE.mag_cand_s
T_MCAND_N = TSEKF_STATE.mag_cand_norm
T_MCAND_D = TSEKF_STATE.mag_cand_dip_rad
T_MDIST = TSEKF_STATE.mag_disturbed
T_MDIST_S = TSEKF_STATE.mag_disturbed_s
T_MCHI2 = TSEKF_STATE.mag_chi2
T_MOK_S = TSEKF_STATE.mag_ok_s
T_MPASS_S = TSEKF_STATE.mag_pass_s
T_SCR = TSEKF_SCRATCH.p_h        # P·hᵀ, then (I − k h) P hᵀ and k follow (NX each)
T_H = TSEKF_SCRATCH.h
TSEKF_STATE_SIZE = TSEKF_SCRATCH.end

TSEKF_COEFFS = Layout("tsekf coefficients", [
    Slot("g0", 1, "gravity, m/s²"), Slot("sigma_gyro", 1, "σ_g, rad/s"), Slot("sigma_alpha", 1, "σ_α, rad/s²/√Hz"),
    Slot("sigma_bias", 1, "σ_b, rad/s/√s"), Slot("r_nom", 1, "nominal accelerometer variance, g²"),
    Slot("sigma_psi", 1, "σ_ψ, rad"), Slot("delta", 1, "δ of (5.3)"), Slot("alpha1", 1, "α₁"),
    Slot("alpha2", 1, "α₂"), Slot("p0_attitude", 1, "initial attitude σ, rad"),
    Slot("p0_bias", 1, "initial bias σ, rad/s"), Slot("bias_max", 1, "bias bound, rad/s"),
    Slot("declination", 1, "magnetic declination, rad"),
    Slot("r_max", 1, "bound on the adaptive accelerometer variance, g²"),
    Slot("chi2_heading", 1, "χ² threshold of the heading innovation (1 degree of freedom)"),
    Slot("mag_norm_sd", 1, "σ of the field's relative norm"), Slot("mag_dip_sd", 1, "σ of the field's dip, rad"),
    Slot("chi2_field", 1, "χ² threshold of the field test (2 degrees of freedom), −2 ln p_fa"),
    Slot("mag_ref_tau", 1, "time constant of the reference's refinement, s"),
    Slot("mag_new", 1, "time a steady new field takes to become the reference, s"),
    Slot("mag_max", 1, "longest rejection before the candidate is accepted anyway, s"),
    Slot("mag_min_ok", 1, "time a field must pass the test after a rejection before it corrects the heading, s"),
    Slot("mag_power", 1, "exponent p of the disturbed field's weight (χ²_thr/χ²)^p"),
], kind="coefficients")
(C_G0, C_SG, C_SA, C_SB, C_RNOM, C_RPSI, C_DELTA, C_A1, C_A2, C_P0T, C_P0B, C_BMAX, C_DECL, C_RMAX, C_CHI2,
 C_MSN, C_MSD, C_MCHI2, C_MTAU, C_MNEW, C_MMAX, C_MOK, C_MPOW) = (TSEKF_COEFFS.offset(s.name) for s in TSEKF_COEFFS.slots)


@kernel
def _reset_covariance(state, coeffs):
    for i in range(NX * NX):
        state[T_P + i] = 0.0
    for i in range(3):
        state[T_P + i * (NX + 1)] = coeffs[C_P0T] ** 2
        state[T_P + (3 + i) * (NX + 1)] = coeffs[C_SG] ** 2
        state[T_P + (6 + i) * (NX + 1)] = coeffs[C_P0B] ** 2


@kernel
def _inject(state, dx0, dx1, dx2, dx3, dx4, dx5, dx6, dx7, dx8, bias_max):
    """Fold an error estimate into the nominal state (q ⊗ Exp(δθ), ω + δω, b + δb)."""
    q = K.quat_normalize(K.quat_mul(K.state_quat(state), K.quat_exp((dx0, dx1, dx2))))
    K.set_state_quat(state, q)
    state[T_W] += dx3
    state[T_W + 1] += dx4
    state[T_W + 2] += dx5
    state[K.S_BIAS] = min(max(state[K.S_BIAS] + dx6, -bias_max), bias_max)
    state[K.S_BIAS + 1] = min(max(state[K.S_BIAS + 1] + dx7, -bias_max), bias_max)
    state[K.S_BIAS + 2] = min(max(state[K.S_BIAS + 2] + dx8, -bias_max), bias_max)


@kernel
def _set_h(state, i0, v0, i1, v1, i2, v2):
    """The measurement row h (at T_H): zero but for up to three entries (index −1: unused)."""
    for j in range(NX):
        state[T_H + j] = 0.0
    if i0 >= 0:
        state[T_H + i0] = v0
    if i1 >= 0:
        state[T_H + i1] = v1
    if i2 >= 0:
        state[T_H + i2] = v2


@kernel
def _scalar_update(state, r, innov, bias_max, heading_only=False):
    """One scalar measurement ``innov = z − h x`` (h at T_H) of variance ``r``: gain, Joseph-form P
    (5.2)/(5.6), inject. ``heading_only``: the gain is kept to the attitude along h's first three entries (the
    heading update: the field must not move the tilt, the rate or the bias through P's correlations)."""
    h = state[T_H:T_H + NX]
    ph = T_SCR
    ah = T_SCR + NX
    kk = T_SCR + 2 * NX
    for i in range(NX):
        s = 0.0
        for j in range(NX):
            s += state[T_P + i * NX + j] * h[j]
        state[ph + i] = s
    s = r
    for i in range(NX):
        s += h[i] * state[ph + i]
    if not (s > 0.0) or not math.isfinite(s) or not math.isfinite(innov):
        return
    for i in range(NX):
        state[kk + i] = state[ph + i] / s
    if heading_only:
        # k = h₀ (h P hᵀ)/s on δθ (h₀ the unit vertical in body axes), 0 on the tilt, the rate and the bias:
        # the field moves the heading and nothing else (through P's correlations it moved the tilt and the
        # bias: 46° tilt under vibration, 5–13° heading left after a magnet); the Joseph form below keeps P
        # right for this (suboptimal) gain
        k_psi = (s - r) / s
        for i in range(NX):
            state[kk + i] = h[i] * k_psi if i < 3 else 0.0
    # Joseph form: P ← (I − k h) P (I − k h)ᵀ + r k kᵀ, as A = P − k (hP), then A − (A hᵀ) kᵀ + r k kᵀ.
    for i in range(NX):
        for j in range(NX):
            state[T_P + i * NX + j] -= state[kk + i] * state[ph + j]
    for i in range(NX):
        s2 = 0.0
        for j in range(NX):
            s2 += state[T_P + i * NX + j] * h[j]
        state[ah + i] = s2
    for i in range(NX):
        for j in range(NX):
            state[T_P + i * NX + j] += -state[ah + i] * state[kk + j] + r * state[kk + i] * state[kk + j]
    _inject(state, state[kk] * innov, state[kk + 1] * innov, state[kk + 2] * innov, state[kk + 3] * innov,
            state[kk + 4] * innov, state[kk + 5] * innov, state[kk + 6] * innov, state[kk + 7] * innov,
            state[kk + 8] * innov, bias_max)


@kernel
def _gated_variance(state, r, innov, chi2):
    """The variance of a scalar measurement (h at T_H) after its χ² test (1 degree of freedom): ``r`` if
    ``innov² ≤ χ²_thr (hPhᵀ + r)``, else inflated so that the innovation sits on the threshold. An outlier then
    moves the state by a bounded amount, and a true error that persists is still taken, slowly (P grows)."""
    hph = 0.0
    for i in range(NX):
        if state[T_H + i] != 0.0:
            for j in range(NX):
                hph += state[T_H + i] * state[T_P + i * NX + j] * state[T_H + j]
    if innov * innov > chi2 * (hph + r):
        return innov * innov / chi2 - hph
    return r


@kernel
def _field_test(state, coeffs, m_unit, mn, gb, dt):
    """The field's norm and dip against the learnt reference; returns the factor on the heading variance.

    ``χ² = ((‖m‖/‖m‖_ref − 1)/σ_n)² + ((dip − dip_ref)/σ_dip)²`` (2 degrees of freedom; the dip below the
    estimated horizontal, ``asin(m̂ · ĝ)``, needs no heading). A field that passes refines the reference (a
    running mean, then time constant ``T_ref``) and the factor is 1; beyond the threshold the factor is
    ``(χ²/χ²_thr)²``: a field just outside still corrects a little, a strongly disturbed one practically not at
    all (the heading runs on the gyro and its P grows, so the first good field is taken at once). A candidate
    (the disturbed field's own running mean, restarted on every sample inconsistent with it) that stays steady
    for ``T_new``, or any field after ``T_max`` of rejection, becomes the new reference. ``dt``: 0 if unusable."""
    d = m_unit[0] * gb[0] + m_unit[1] * gb[1] + m_unit[2] * gb[2]
    dip = math.atan2(d, math.sqrt(max(1.0 - d * d, 0.0)))
    tau = coeffs[C_MTAU]
    age = state[T_MREF_S]
    if age == 0.0:
        state[T_MREF_N] = mn
        state[T_MREF_D] = dip
        state[T_MOK_S] = coeffs[C_MOK]
    if age < MAG_REF_MIN_S:
        chi2 = 0.0
    else:
        xn = (mn / state[T_MREF_N] - 1.0) / coeffs[C_MSN]
        xd = (dip - state[T_MREF_D]) / coeffs[C_MSD]
        chi2 = xn * xn + xd * xd
    state[T_MCHI2] = chi2
    thr = coeffs[C_MCHI2]
    if chi2 <= thr:
        if age > 0.0:
            k = dt / min(age + dt, tau)  # the running mean of the samples so far, then a low-pass over T_ref
            state[T_MREF_N] += k * (mn - state[T_MREF_N])
            state[T_MREF_D] += k * (dip - state[T_MREF_D])
        state[T_MREF_S] = age + dt
        state[T_MPASS_S] += dt
        state[T_MDIST] = 0.0
        state[T_MDIST_S] = 0.0
        state[T_MCAND_S] = 0.0
        return 1.0
    state[T_MOK_S] = 0.0  # re-acquisition starts again (see _step)
    state[T_MPASS_S] = 0.0
    state[T_MDIST_S] += dt
    cs = state[T_MCAND_S]
    yn = (mn / state[T_MCAND_N] - 1.0) / coeffs[C_MSN] if cs > 0.0 else 0.0
    yd = (dip - state[T_MCAND_D]) / coeffs[C_MSD] if cs > 0.0 else 0.0
    if cs > 0.0 and yn * yn + yd * yd <= thr:
        k = dt / min(cs + dt, tau)
        state[T_MCAND_N] += k * (mn - state[T_MCAND_N])
        state[T_MCAND_D] += k * (dip - state[T_MCAND_D])
        state[T_MCAND_S] = cs + dt
    else:
        state[T_MCAND_N] = mn
        state[T_MCAND_D] = dip
        state[T_MCAND_S] = dt
    if state[T_MCAND_S] >= coeffs[C_MNEW] or state[T_MDIST_S] >= coeffs[C_MMAX]:
        # a new field: the candidate becomes the reference (refined from its own age on)
        state[T_MREF_N] = state[T_MCAND_N]
        state[T_MREF_D] = state[T_MCAND_D]
        state[T_MREF_S] = state[T_MCAND_S]
        state[T_MDIST] = 0.0
        state[T_MDIST_S] = 0.0
        state[T_MCAND_S] = 0.0
        state[T_MOK_S] = coeffs[C_MOK]
        return 1.0
    state[T_MDIST] = 1.0
    w = (thr / chi2) ** coeffs[C_MPOW]  # the redescending weight of a disturbed field's heading
    return 1.0 / w if w > MAG_WEIGHT_MIN else 0.0


@kernel
def _covariance_ok(state):
    for i in range(NX):
        d = state[T_P + i * (NX + 1)]
        if not (d >= 0.0) or not math.isfinite(d):
            return False
    for i in range(NX * NX):
        if not math.isfinite(state[T_P + i]):
            return False
    return True


@kernel
def _process_noise(state, coeffs, dt):
    """The Q of (5.7) for an interval Δt: random walks of the body rate and the bias."""
    qa = coeffs[C_SA] ** 2 * dt
    qb = coeffs[C_SB] ** 2 * dt
    for i in range(3):
        state[T_P + (3 + i) * (NX + 1)] += qa
        state[T_P + (6 + i) * (NX + 1)] += qb


@kernel
def _time_update(state, coeffs, dt):
    """(5.7): q ← q ⊗ Exp(ω̂ Δt); P ← Φ P Φᵀ with the block Φ of the module docstring."""
    w = (state[T_W], state[T_W + 1], state[T_W + 2])
    dq = K.quat_exp(K.scale3(w, dt))
    K.set_state_quat(state, K.quat_normalize(K.quat_mul(K.state_quat(state), dq)))
    # E = Exp(ωΔt)ᵀ, by rows: row i of R(dq)ᵀ is column i of R(dq), R(dq) e_i.
    e0 = K.quat_rotate(dq, (1.0, 0.0, 0.0))  # columns of R(dq) = rows of R(dq)ᵀ
    e1 = K.quat_rotate(dq, (0.0, 1.0, 0.0))
    e2 = K.quat_rotate(dq, (0.0, 0.0, 1.0))
    # M = Φ P (rows 0..2 mix, rows 3..8 unchanged), then P = M Φᵀ (columns likewise) + Q.
    for j in range(NX):
        p0 = state[T_P + 0 * NX + j]
        p1 = state[T_P + 1 * NX + j]
        p2 = state[T_P + 2 * NX + j]
        a0 = e0[0] * p0 + e0[1] * p1 + e0[2] * p2 + dt * state[T_P + 3 * NX + j]
        a1 = e1[0] * p0 + e1[1] * p1 + e1[2] * p2 + dt * state[T_P + 4 * NX + j]
        a2 = e2[0] * p0 + e2[1] * p1 + e2[2] * p2 + dt * state[T_P + 5 * NX + j]
        state[T_P + 0 * NX + j] = a0
        state[T_P + 1 * NX + j] = a1
        state[T_P + 2 * NX + j] = a2
    for i in range(NX):
        p0 = state[T_P + i * NX + 0]
        p1 = state[T_P + i * NX + 1]
        p2 = state[T_P + i * NX + 2]
        state[T_P + i * NX + 0] = e0[0] * p0 + e0[1] * p1 + e0[2] * p2 + dt * state[T_P + i * NX + 3]
        state[T_P + i * NX + 1] = e1[0] * p0 + e1[1] * p1 + e1[2] * p2 + dt * state[T_P + i * NX + 4]
        state[T_P + i * NX + 2] = e2[0] * p0 + e2[1] * p1 + e2[2] * p2 + dt * state[T_P + i * NX + 5]
    # keep P exactly symmetric
    for i in range(NX):
        for j in range(i + 1, NX):
            m = 0.5 * (state[T_P + i * NX + j] + state[T_P + j * NX + i])
            state[T_P + i * NX + j] = m
            state[T_P + j * NX + i] = m


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    bmax = coeffs[C_BMAX]
    an = K.vec3_ok(acc)
    mn = K.vec3_ok(mag)
    gyr_ok = K.gyro_ok(gyr, 1.0)
    if state[K.S_INIT] == 0.0:
        if K.align(state, acc, mag, coeffs[C_DECL]):
            state[T_HEAD] = 1.0 if mn > 0.0 else 0.0
            _reset_covariance(state, coeffs)
            for i in range(3):
                state[T_W + i] = gyr[i] if gyr_ok else 0.0
                state[T_R + i] = coeffs[C_RNOM]
        if gyr_ok:
            K.corrected_rates(state, gyr)
        K.write_output(state, out)
        return
    dt_ok = dt > 0.0 and math.isfinite(dt)
    if dt_ok:
        _process_noise(state, coeffs, dt)  # Q of (5.7): the rate may have changed over the interval
    # (5.2) gyroscope update, one axis at a time: z₂ᵢ = ωᵢ + bᵢ.
    if gyr_ok:
        for i in range(3):
            _set_h(state, 3 + i, 1.0, 6 + i, 1.0, -1, 0.0)
            innov = gyr[i] - (state[T_W + i] + state[K.S_BIAS + i])
            _scalar_update(state, coeffs[C_SG] ** 2, innov, bmax)
    if dt_ok:
        _time_update(state, coeffs, dt)  # (5.7) over the interval this gyro sample covers
    if an > 0.0 and an < ACC_PLAUSIBLE_G * coeffs[C_G0]:  # beyond any accelerometer's range: a fault
        g0 = coeffs[C_G0]
        z = (acc[0] / g0, acc[1] / g0, acc[2] / g0)
        # (5.3) the accelerometer-norm observer, in g.
        f = abs(z[0] * z[0] + z[1] * z[1] + z[2] * z[2] - 1.0)
        state[T_F] = f
        disturbed = f > coeffs[C_DELTA]
        state[T_DIST] = 1.0 if disturbed else 0.0
        q = K.state_quat(state)
        gb = K.quat_rotate_inv(q, (0.0, 0.0, 1.0))  # ĝ: earth down in body components
        e = (z[0] + gb[0], z[1] + gb[1], z[2] + gb[2])  # z₁ − C₁ x̂_{k,g}, with C₁ x̂ = −ĝ
        state[T_EXT] = g0 * K.norm3(e)
        rnom = coeffs[C_RNOM]
        a1 = coeffs[C_A1]
        for i in range(3):
            if disturbed:
                # (5.4), bounded: the residual holds the filter's own tilt error too, so an unbounded r would
                # stop the accelerometer from ever correcting a wrong tilt (vibration at the alignment: 46°)
                state[T_R + i] = min(max(a1 * state[T_R + i] + coeffs[C_A2] * e[i] * e[i], rnom), coeffs[C_RMAX])
            else:
                state[T_R + i] = a1 * state[T_R + i] + (1.0 - a1) * rnom  # (5.5), decaying to nominal
        # (5.6) accelerometer update, one axis at a time; H row i of −[ĝ]× over δθ.
        for i in range(3):
            q = K.state_quat(state)
            gb = K.quat_rotate_inv(q, (0.0, 0.0, 1.0))
            if i == 0:
                _set_h(state, 1, gb[2], 2, -gb[1], -1, 0.0)
            elif i == 1:
                _set_h(state, 0, -gb[2], 2, gb[0], -1, 0.0)
            else:
                _set_h(state, 0, gb[1], 1, -gb[0], -1, 0.0)
            _scalar_update(state, state[T_R + i], z[i] + gb[i], bmax)
    if mn > 0.0:
        q = K.state_quat(state)
        m_unit = K.scale3(mag, 1.0 / mn)
        # the field's norm and dip against the reference: a disturbed field's heading counts for less
        factor = _field_test(state, coeffs, m_unit, mn, K.quat_rotate_inv(q, (0.0, 0.0, 1.0)),
                             dt if dt_ok else 0.0)
        dpsi, ok = K.heading_error(q, m_unit, coeffs[C_DECL])
        if ok:
            if state[T_HEAD] == 0.0:
                # First field after a 6D alignment: take its heading at once.
                K.set_state_quat(state, K.quat_mul((math.cos(0.5 * dpsi), 0.0, 0.0, math.sin(0.5 * dpsi)), q))
                state[T_HEAD] = 1.0
            else:
                gb = K.quat_rotate_inv(q, (0.0, 0.0, 1.0))
                _set_h(state, 0, gb[0], 1, gb[1], 2, gb[2])
                r = factor * coeffs[C_RPSI] ** 2
                if factor == 1.0 and state[T_MOK_S] < coeffs[C_MOK]:
                    # re-acquiring after a rejection: a field that passes the norm-and-dip test must also agree
                    # with the heading (its innovation within the χ² test, P having grown on the gyro) for
                    # T_ok without a break; an attached magnet's field crosses the reference's norm and dip at
                    # a few orientations with any azimuth, and the grown P would let it pull hard
                    if _gated_variance(state, r, dpsi, coeffs[C_CHI2]) == r:
                        state[T_MOK_S] += dt if dt_ok else 0.0
                        _scalar_update(state, r, dpsi, bmax, True)
                    elif state[T_MPASS_S] >= coeffs[C_MNEW]:
                        # a field steady for T_new that keeps disagreeing: the heading is what is wrong (it
                        # drifted on the gyro, or was pulled before the test flagged the field): trust the field
                        state[T_MOK_S] = coeffs[C_MOK]
                        _scalar_update(state, _gated_variance(state, r, dpsi, coeffs[C_CHI2]), dpsi, bmax, True)
                    else:
                        state[T_MOK_S] = 0.0
                elif factor > 0.0:  # 0: a disturbed field weighted below MAG_WEIGHT_MIN, skipped
                    # χ² test of the innovation: a disturbed field pulls the heading by a bounded amount
                    r = _gated_variance(state, r, dpsi, coeffs[C_CHI2])
                    _scalar_update(state, r, dpsi, bmax, True)
    if not _covariance_ok(state):
        _reset_covariance(state, coeffs)  # never let a numerical failure poison later samples
    for i in range(3):
        if not math.isfinite(state[T_W + i]):
            state[T_W + i] = 0.0
        state[K.S_RATES + i] = state[T_W + i]
    K.write_output(state, out)


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])


class TSEKF(Estimator):
    """Suh's two-step EKF (5.2)–(5.7), multiplicative, with a heading update from the magnetometer."""

    name = "tsekf"
    STATE = TSEKF_STATE
    STATE_SIZE = TSEKF_STATE_SIZE  # the state, then TSEKF_SCRATCH
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    @dataclass(frozen=True)
    class Params:
        gravity_m_s2: float = param(9.81, "Gravity in m/s², the unit g of the observer (5.3).", lo=1.0, hi=100.0,
                                    lo_open=True)
        gyro_noise_rad_s: float = param(0.01, "Standard deviation of the gyro measurement (R₂ of (5.2)) in rad/s.",
                                        lo=0.0, hi=10.0, lo_open=True)
        angular_accel_noise_rad_s2: float = param(20.0, "Random-walk density of the body rate in the motion "
                                                        "model, rad/s² per √Hz (Q of (5.7)).", lo=0.0, hi=1e4,
                                                  lo_open=True)
        bias_noise_rad_s: float = param(1e-4, "Random-walk density of the gyro bias in rad/s per √s.",
                                        lo=0.0, hi=1.0)
        acc_noise_g: float = param(0.1, "Nominal standard deviation of the accelerometer (r_nom = σ² of "
                                         "(5.4), (5.5)) in g.", lo=0.0, hi=10.0, lo_open=True)
        heading_noise_rad: float = param(0.5, "Standard deviation of the magnetometer heading in rad (per "
                                              "sample: it sets how fast the field corrects the heading; chosen "
                                              "by cross-validation on BROAD among 0.3, 0.5, 1, "
                                              "scripts/tune_tsekf.py).",
                                         lo=0.0, hi=10.0, lo_open=True)
        observer_threshold_g2: float = param(0.1, "δ of (5.3): |a²/g² − 1| above it flags external "
                                                  "acceleration (dimensionless, in g²).", lo=0.0, hi=100.0)
        alpha1: float = param(0.98, "α₁ of (5.4), (5.5): per-sample memory of the adaptive accelerometer "
                                    "variance (dimensionless).", lo=0.0, hi=1.0)
        alpha2: float = param(5.0, "α₂ of (5.4): weight of the squared residual added to the variance while "
                                   "disturbed (dimensionless).", lo=0.0, hi=1e6)
        heading_gate_chi2: float = param(3.84, "χ² threshold (1 degree of freedom) of the heading innovation, "
                                               "beyond which its variance is inflated to sit on it (dimensionless; 3.84: 5 % "
                                               "false alarms; chosen on BROAD among 3.84, 10.83, none).",
                                         lo=0.0, hi=1e6, lo_open=True)
        acc_variance_max_g2: float = param(1.0, "Bound on the adaptive accelerometer variance r_k of (5.4), "
                                                "g²: the residual also holds the filter's own tilt error, and "
                                                "an unbounded r would never let the accelerometer correct it "
                                                "(1 g²: an external acceleration as large as gravity).",
                                           lo=0.0, hi=1e6, lo_open=True)
        mag_norm_sd: float = param(0.027, "1σ of an undisturbed field's norm over orientations, relative to the "
                                          "reference (dimensionless; the field test's noise model).", lo=0.0,
                                   hi=10.0, lo_open=True)
        mag_dip_sd_rad: float = param(0.047, "1σ of an undisturbed field's dip below the estimated horizontal, "
                                             "rad (the field test's noise model: calibration and tilt error).",
                                      lo=0.0, hi=10.0, lo_open=True)
        mag_false_alarm: float = param(1e-3, "False-alarm probability per sample of the field's χ² test (2 "
                                             "degrees of freedom, threshold −2 ln p; dimensionless).", lo=0.0,
                                       hi=0.5, lo_open=True)
        mag_min_ok_s: float = param(0.5, "After a rejection, how long a field that passes the test must also "
                                         "agree with the heading (innovation within its χ² test) without a "
                                         "break before it is trusted again, s (an attached magnet's field "
                                         "meets the reference's norm and dip at a few orientations).",
                                    lo=0.0, hi=1e6)
        mag_weight_power: float = param(50.0, "Exponent p of a disturbed field's weight (χ²_thr/χ²)^p on its "
                                              "heading update (its variance divided by it; dimensionless): 0 "
                                              "ignores the test, 2 lets a field just outside it correct a "
                                              "little, 50 is practically a hard cut (chosen by "
                                              "cross-validation among 2 and 50).", lo=0.0, hi=100.0)
        mag_ref_tau_s: float = param(20.0, "Time constant with which undisturbed fields refine the reference "
                                           "(and a candidate field is averaged), s.", lo=0.0, hi=1e6, lo_open=True)
        mag_new_s: float = param(20.0, "A disturbed field steady this long becomes the reference, s.", lo=0.0,
                                 hi=1e6)
        mag_reject_max_s: float = param(60.0, "Longest time the heading runs on the gyro before the field is "
                                              "taken as the new reference anyway, s.", lo=0.0, hi=1e6)
        init_attitude_std_rad: float = param(0.1, "Initial attitude uncertainty after alignment or "
                                                  "set_attitude, in rad.", lo=0.0, hi=10.0, lo_open=True)
        init_bias_std_rad_s: float = param(0.02, "Initial gyro-bias uncertainty in rad/s.", lo=0.0, hi=10.0)
        gyro_bias_max_rad_s: float = param(0.2, "Bound on each axis of the gyro-bias estimate in rad/s.",
                                           lo=0.0, hi=10.0)
        declination_rad: float = param(0.0, "Magnetic declination in rad (east positive), added to the "
                                            "magnetic heading.", lo=-math.pi, hi=math.pi)

    def _coefficients(self, p) -> np.ndarray:
        c = np.zeros(TSEKF_COEFFS.size)
        c[C_G0] = p.gravity_m_s2
        c[C_SG] = p.gyro_noise_rad_s
        c[C_SA] = p.angular_accel_noise_rad_s2
        c[C_SB] = p.bias_noise_rad_s
        c[C_RNOM] = p.acc_noise_g ** 2
        c[C_RPSI] = p.heading_noise_rad
        c[C_DELTA] = p.observer_threshold_g2
        c[C_A1] = p.alpha1
        c[C_A2] = p.alpha2
        c[C_P0T] = p.init_attitude_std_rad
        c[C_P0B] = p.init_bias_std_rad_s
        c[C_BMAX] = p.gyro_bias_max_rad_s
        c[C_DECL] = p.declination_rad
        c[C_RMAX] = p.acc_variance_max_g2
        c[C_CHI2] = p.heading_gate_chi2
        c[C_MSN] = p.mag_norm_sd
        c[C_MSD] = p.mag_dip_sd_rad
        c[C_MCHI2] = -2.0 * math.log(p.mag_false_alarm)  # the χ² (2 degrees of freedom) quantile at 1 − p_fa
        c[C_MTAU] = p.mag_ref_tau_s
        c[C_MNEW] = p.mag_new_s
        c[C_MMAX] = p.mag_reject_max_s
        c[C_MOK] = p.mag_min_ok_s
        c[C_MPOW] = p.mag_weight_power
        return c

    def _on_set_attitude(self, state: np.ndarray) -> None:
        # A forced attitude has the initial uncertainty again, and includes its heading.
        P = np.zeros((NX, NX))
        P[0:3, 0:3] = np.eye(3) * self._params.init_attitude_std_rad ** 2
        P[3:6, 3:6] = np.eye(3) * self._params.gyro_noise_rad_s ** 2
        P[6:9, 6:9] = np.eye(3) * self._params.init_bias_std_rad_s ** 2
        state[T_P:T_P + NX * NX] = P.reshape(-1)
        state[T_R:T_R + 3] = self._params.acc_noise_g ** 2
        state[T_HEAD] = 1.0
        state[T_MREF_S] = 0.0  # a new tilt: the field's dip is learnt again
        state[T_MCAND_S] = 0.0
        state[T_MDIST] = 0.0
        state[T_MDIST_S] = 0.0

    def _diagnostics(self, state: np.ndarray) -> dict:
        # the slots marked diag in TSEKF_STATE come from base.diagnostics; this is the computed one
        P = state[T_P:T_P + NX * NX].reshape(NX, NX)
        return {"attitude_std_rad": tuple(float(np.sqrt(max(P[i, i], 0.0))) for i in range(3))}
