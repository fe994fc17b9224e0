"""``acf``: the thesis's adaptive complementary filter (section 5.3), in error form on the rotation group.

How the blocks are wired (Fig. 5.7 is not in the text; this is the reading of 5.3 and system.md), per sample:

1. **Observer** (Suh's test, (5.3)–(5.5)). ``f = |‖a‖²/g² − 1|`` (5.3); while ``f > δ`` the sample is flagged
   as externally accelerated. A dimensionless "measurement-noise ratio" ``r ≥ 1`` (the TSEKF's accelerometer
   covariance over its nominal value) grows with the accelerometer residual while flagged,
   ``r ← max(α₁ r + α₂ Δt ε, 1)`` (5.4), where ``ε = ‖a + R̂ᵀ g e_z‖ / g`` is the specific force not explained
   by gravity at the PCF's attitude, in g; unflagged it decays to nominal, ``r ← 1 + α₁ (r − 1)`` (5.5; the
   printed ``α₁ r + r_nom`` would settle at ``r_nom/(1 − α₁)``, not at the nominal the text describes).
   ``α₁ = exp(−Δt/τ)`` so that the behaviour does not depend on the sample rate. Why: it is the thesis's own
   observer, made rate-independent, and it measures *how much* the accelerometer is disturbed, not only
   whether.
2. **Adaptive state estimator**: Mahony's PCF (5.1) with the bias integrator (``estimators.pcf.pcf_core``,
   reused, not copied) with the accelerometer's share of the correction weighted by ``1/r``: while the
   observer flags external acceleration the accelerometer correction (and the bias integrator fed by it) is
   cut back and the gyro carries the estimate; the heading keeps its correction from the magnetometer. Its
   attitude ``q_P`` is the low-frequency attitude A, free of the external acceleration's high-frequency
   content, at every orientation.
3. **Compensated complementary filter** (chapter 4 with C', (4.1)–(4.7), (6.1)) in error form: ``q_G`` is
   propagated with the PCF's bias-corrected gyro ``ω − b̂`` (a sound choice for G, system.md: the bias the
   PCF learnt is removed before integrating); the small rotation between the low-frequency attitude and it,
   ``e = Log(q_P ⊗ q_G⁻¹)`` (earth frame), is filtered per axis: north/east (tilt) with
   ``F_AG = C'_AG·G_LA``, down (heading) with ``F_MG = C_MG·G_LM``; the output is ``Exp(F e + H ω_e) ⊗ q_G``.
   For one axis this is exactly ``O' = C'(G_L A + G_H G) = G + F (A − G) + H Ġ`` (estimators.design), the
   thesis's transfer functions; with ideal models ``H = 0`` and this is system.md's ``G + F (A − G)``.
   **Non-ideal sensor models** (``sensor_models="thesis-mti"``, ``"thesis-mti-rig"`` or a file) are honoured
   through ``H = (C'(G_L + G_H) − 1)/s``, applied to the earth-frame rate ``ω_e = R(q_G) (ω − b̂)`` — the one
   term of the per-angle chain that acts on G itself rather than on ``A − G``; it is exact for small errors
   about one axis and an approximation (rates in the earth frame instead of Euler rates) when several axes move.
   **Which path C' inverts** (issue 9): the filter is fed the PCF's attitude as A and the PCF-bias-corrected
   gyro as G, not the raw sensor angles the thesis's (4.3) assumes; per axis those are
   ``A = [s²G_G + (k_P s + k_I)G_A]/Δ·θ`` and ``G = [(s² + k_P s)G_G + k_I G_A]/Δ·θ``, ``Δ = s² + k_P s + k_I``.
   We keep this wiring and design C for it (``Design.path_models``, ``ACF.design``: P = G_L·A/θ + G_H·G/θ,
   C' = D/P), rather than feeding C' the accelerometer/magnetometer attitude. Why: the observer's attitude is
   what makes the ACF adaptive (while the observer flags external acceleration, A follows the gyro, at every
   orientation), and the raw accelerometer attitude would carry the external acceleration straight into the
   compensator, whose C' amplifies exactly the band the accelerometer's G_A lags in; with ideal models A and G
   are θ for both wirings, so the filters (and BROAD's figures) are unchanged to the bit, and with the
   thesis's models the chain ``C'·P`` is again exactly 1 (0 dB, 0°) for the sensor it is designed for, as
   ``Design.chain_response`` computes and tests/estimators/test_chain_response.py measures on a pitch sine.
   ``acf-euler`` shares the design.
4. **Re-anchoring** every sample: ``q_G`` is moved onto the output and the F filters' input history is shifted
   by the same rotation vector (``filters.bank_shift``). For one axis this leaves the output exactly unchanged
   (superposition), and it keeps ``e`` at the size of one step's difference, so the per-axis linear filtering
   is always in its small-error regime, ``Log`` never nears its ±π cut, and a body-frame gyro drift never turns
   into a rotating earth-frame error. Hence no singularity and no seam: it stays bounded through any
   orientation sequence (flips included).
5. **Large errors** (a 90° initial error, a saturated gyro, a long outage): the design above is linear in
   the small error; when its tilt part (north, east) exceeds ``max_tilt_error_rad``, or its heading part
   ``max_heading_error_rad``, the excess is taken at once (q_G moved onto the
   observer's side by it), so the output is never further than that from the adaptive observer and recovers
   in the PCF's time (seconds) rather than the compensator's slow poles' (tens of seconds with BROAD-tuned
   corners). Not in the thesis; a robustness measure.
6. **The ±90° switch** (Fig. 4.4) belongs to the Euler chain (``acf-euler``); nothing here is singular there.
   ``gimbal_branch`` reports ±1 while |pitch| is beyond ``switch_pitch_rad`` (where the Euler chain switches to
   (2.16)), 0 otherwise.

Bad input: dt ≤ 0 or not finite skips the sample; a non-finite or zero accelerometer or magnetometer sample
skips that correction inside the PCF (and the observer holds); a non-finite gyro sample skips propagation.

Defaults and figures (benchmarks/bench_broad.py, the twelve BROAD trials of ../shared/data/broad, one parameter
set, total RMSE over movement samples): tuned by coordinate search over k_P, k_I, δ, α₂, the corners and the
error bounds, then rounded. Mean total RMSE: ``acf`` 6.18° (worst trial 22.4°, 21_undisturbed_fast_combined;
worst single moment 36.9°); its own PCF with the same k_P, k_I 15.4°; ``acf`` with the thesis's corners
(0.3, 2.513 rad/s) 7.5°; ``acf-euler`` 13.9° (its chain loses the attitude near ±90° pitch on three trials);
``cf`` 41.3° (no observer: fast translation ruins it). Suh's TSEKF (``tsekf``) scores 5.9° on the same
trials. Per trial ``acf`` ≤ 1.27 × its PCF (27_disturbed_phone_vibration_B; tests/estimators/test_acf_broad.py
holds it ≤ 1.5×).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from ._kernels import Layout, Slot
from .base import param
from .cf import CFParams, DesignedEstimator
from .design import Design, design_from_params
from .filters import DT_REL_TOL, FilterBank, bank_ensure_dt, bank_reset, bank_shift, bank_size, bank_step
from .pcf import P_HEAD, PCF, PCF_COEFFS, PCF_STATE_SIZE, pcf_core

kernel = K.kernel
inline_kernel = K.inline_kernel

__all__ = ["ACF", "ACFParams", "observer_step"]


@dataclass(frozen=True)
class ACFParams(CFParams, PCF.Params):
    """The PCF's parameters (same names as ``pcf``), the design's (as ``cf``), and the observer's.

    Defaults tuned on the twelve BROAD trials in ../shared/data/broad (one parameter set, mean total RMSE,
    benchmarks/bench_broad.py); where they differ from the thesis or from ``pcf``'s defaults the field says so.
    ``cos_pitch_min`` and ``inclination_tau_s`` serve the Euler chain only (``acf-euler``, ``cf``), and
    ``switch_pitch_rad`` only ``gimbal_branch`` here; the error form has no singularity to guard.
    """

    kp_1_s: float = param(0.5, "Proportional gain k_P of the PCF (5.1) in 1/s: the inverse time constant with "
                               "which the adaptive observer follows the accelerometer and magnetometer (pcf: 1.0; "
                               "0.5 tuned on BROAD).", lo=0.0, hi=1e4)
    ki_1_s2: float = param(0.007, "Integral gain k_I of the PCF's gyro-bias integrator in 1/s² (0 disables it; "
                                  "0.007 tuned on BROAD).", lo=0.0, hi=1e4)
    highpass_corner_rad_s: float = param(0.05, "Corner of the high-pass G_H (4.2), rad/s (thesis 0.3; 0.05 tuned "
                                               "on BROAD: the gyro carries more, the observer's attitude less).",
                                         lo=0.001, hi=100.0)
    lowpass_corner_mag_rad_s: float = param(0.1, "Corner of the heading low-pass G_LM (4.4), rad/s (thesis 2.513; "
                                                 "0.1 from BROAD, whose field is disturbed in places: 0.04 scores "
                                                 "0.1° better there but leaves the heading loop underdamped, "
                                                 "ζ = 0.39). Keep the high-pass corner below 4× this (else the "
                                                 "compensator is unstable and the design is refused).",
                                            lo=0.001, hi=100.0)
    acc_norm_threshold: float = param(0.5, "δ of Suh's test (5.3): external acceleration is flagged while "
                                           "|‖a‖²/g² − 1| > δ (dimensionless; 0.5 ≈ ‖a‖ outside 0.71–1.22 g, tuned "
                                           "on BROAD).", lo=0.0, hi=10.0)
    observer_growth_1_s: float = param(150.0, "α₂ of (5.4): growth rate of the accelerometer noise ratio r per "
                                              "second per g of unexplained specific force, while flagged.",
                                       lo=0.0, hi=1e6)
    observer_decay_s: float = param(0.5, "Time constant of the decay of r towards nominal (α₁ = exp(−Δt/τ) in "
                                         "(5.4), (5.5)), s.", lo_open=True, lo=0.0, hi=1e3)
    gravity_m_s2: float = param(9.81, "Magnitude of gravity used by the observer (5.3), m/s².", lo=1.0, hi=20.0)
    max_tilt_error_rad: float = param(0.1, "Largest tilt (earth north/east part of the rotation) by which the "
                                            "output may lag the adaptive observer, rad: beyond it the excess is "
                                            "taken at once (the linear design is for small errors; recovers from a "
                                            "large error or a saturated gyro in the PCF's time).",
                                      lo_open=True, lo=0.0, hi=math.pi)
    max_heading_error_rad: float = param(1.0, "The same bound for the heading (earth down part), rad; larger than "
                                              "the tilt's because magnetic disturbances pull the observer's heading "
                                              "far (BROAD's magnet trials) and the slow heading filter should ride "
                                              "them out.", lo_open=True, lo=0.0, hi=math.pi)


# --- coefficient layout (the filter bank's block follows at C_BANK) ------------------------------------------
ACF_COEFFS = Layout("acf coefficients", [
    *PCF_COEFFS.slots,  # the PCF's, first (k_P, k_I, bias bound, anti-windup, declination)
    Slot("acc_norm_threshold", 1, "δ of Suh's test (5.3)"),
    Slot("observer_growth_1_s", 1, "α₂ of (5.4), per s per g"),
    Slot("observer_decay_s", 1, "τ of α₁ = exp(−Δt/τ) in (5.4), (5.5), s"),
    Slot("gravity_m_s2", 1, "g of the observer (5.3), m/s²"),
    Slot("switch_pitch_rad", 1, "|pitch| from which gimbal_branch is reported, rad"),
    Slot("dt_rel_tol", 1, "relative change of dt that rediscretises the filters"),
    Slot("max_tilt_error_rad", 1, "largest tilt by which the output may lag the observer, rad"),
    Slot("max_heading_error_rad", 1, "the same for the heading, rad"),
    # Derived from the parameters and the sample interval, not from the samples: kept here, on the coefficients'
    # side, and cached by the kernel (a changed parameter rebuilds the coefficients, and with them this cache).
    Slot("alpha1", 2, "observer: α₁ = exp(−Δt/τ) and the Δt it was computed for (0: not yet)", role="derived"),
], kind="coefficients")
C_KP = ACF_COEFFS.kp_1_s
C_KI = ACF_COEFFS.ki_1_s2
C_BMAX = ACF_COEFFS.gyro_bias_max_rad_s
C_WINDUP = ACF_COEFFS.bias_windup_rad
C_DECL = ACF_COEFFS.declination_rad
C_DELTA = ACF_COEFFS.acc_norm_threshold
C_GROW = ACF_COEFFS.observer_growth_1_s
C_DECAY = ACF_COEFFS.observer_decay_s
C_G = ACF_COEFFS.gravity_m_s2
C_SWITCH = ACF_COEFFS.switch_pitch_rad
C_DTTOL = ACF_COEFFS.dt_rel_tol
C_MAXERR = ACF_COEFFS.max_tilt_error_rad
C_MAXHEAD = ACF_COEFFS.max_heading_error_rad
C_A1 = ACF_COEFFS.alpha1
C_BANK = ACF_COEFFS.end

# --- state layout after the header (the filter bank's block follows at S_BANK) -------------------------------
ACF_STATE = Layout("acf state", [
    Slot("reinit", 1, "1.0: restart the filters at the next step (a design parameter changed)"),
    Slot("noise_ratio", 1, "observer: accelerometer noise ratio r ≥ 1 ((5.4), (5.5))"),
    Slot("observer_disturbed", 1, "observer: 1.0 while (5.3) flags external acceleration", diag="bool"),
    Slot("external_acceleration", 1, "observer: unexplained specific force ‖a + R̂ᵀ g e_z‖, m/s²", diag="float"),
    Slot("gimbal_branch", 1, "±1 while |pitch| ≥ switch_pitch_rad, else 0", diag="int"),
    Slot("qg_wxyz", 4, "gyro-propagated reference attitude q_G"),
    Slot("pcf", PCF_STATE_SIZE, "the PCF's own state: its header, then pcf.PCF_STATE"),
], start=K.S_HEADER)
S_REINIT = ACF_STATE.reinit
S_R = ACF_STATE.noise_ratio
S_DIST = ACF_STATE.observer_disturbed
S_EXT = ACF_STATE.external_acceleration
S_BRANCH = ACF_STATE.gimbal_branch
S_QG = ACF_STATE.qg_wxyz
S_PCF = ACF_STATE.pcf
S_BANK = ACF_STATE.end


def error_form_bank(design) -> FilterBank:
    """[F_AG north, F_AG east, F_MG down] and, unless both are identically zero (ideal models, no D_AG),
    [H_AG north, H_AG east, H_MG down]: K = 3 or 6."""
    att, head = design.chain_filters()
    filters = [att.f_low, att.f_low, head.f_low]
    if att.h_rate is not None or head.h_rate is not None:
        filters += [att.h_rate, att.h_rate, head.h_rate]
    return FilterBank(filters)


@inline_kernel
def observer_step(state, pcf, coeffs, acc, dt, s_r, s_dist, s_ext, c_a1):
    """Suh's test (5.3) and the adapted noise ratio (5.4), (5.5); returns the accelerometer weight 1/r.

    ``pcf`` is the PCF's state (its attitude before this sample's update gives the predicted gravity)."""
    an = K.vec3_ok(acc)
    if an == 0.0 or pcf[K.S_INIT] == 0.0:
        state[s_dist] = 0.0
        return 1.0 / state[s_r]
    g = coeffs[C_G]
    f = abs(an * an / (g * g) - 1.0)                                     # (5.3)
    up = K.quat_rotate_inv(K.state_quat(pcf), (0.0, 0.0, g))             # R̂ᵀ g e_z: −(expected specific force)
    ext = K.norm3((acc[0] + up[0], acc[1] + up[1], acc[2] + up[2]))
    if dt != coeffs[c_a1 + 1]:                                          # α₁ for this Δt, cached
        coeffs[c_a1] = math.exp(-dt / coeffs[C_DECAY])
        coeffs[c_a1 + 1] = dt
    a1 = coeffs[c_a1]
    r = state[s_r]
    if f > coeffs[C_DELTA]:
        r = max(a1 * r + coeffs[C_GROW] * dt * ext / g, 1.0)            # (5.4)
        state[s_dist] = 1.0
    else:
        r = 1.0 + a1 * (r - 1.0)                                         # (5.5), decaying to nominal
        state[s_dist] = 0.0
    state[s_r] = r
    state[s_ext] = ext
    return 1.0 / r


@kernel
def error_form_reset(state, coeffs, s_qg, so, co, q):
    """q_G = q and every filter at rest (e = 0, ω_e = 0): the output starts at q with no transient."""
    for i in range(4):
        state[s_qg + i] = q[i]
    k, n = bank_size(coeffs, co)
    for i in range(k):
        state[so + i] = 0.0
    bank_reset(state, so, coeffs, co)


@inline_kernel
def error_form_step(state, coeffs, s_qg, so, co, q_low, w, gyr_ok, dt, dt_rel_tol, max_tilt, max_head):
    """One sample of the compensated filter in error form (module docstring, 3–5); returns the output."""
    k, n = bank_size(coeffs, co)
    bank_ensure_dt(state, so, coeffs, co, dt, dt_rel_tol)
    qg = (state[s_qg], state[s_qg + 1], state[s_qg + 2], state[s_qg + 3])
    if gyr_ok:
        qg = K.quat_integrate(qg, w, dt)                                 # G: the bias-corrected gyro
    e = K.quat_log(K.quat_mul(q_low, K.quat_conj(qg)))                   # e = Log(q_A ⊗ q_G⁻¹), earth frame
    nt2 = e[0] * e[0] + e[1] * e[1]
    nh = abs(e[2])
    if nt2 > max_tilt * max_tilt or nh > max_head:
        # Beyond the small-error regime: move q_G (and with it the output) by the excess at once.
        nt = math.sqrt(nt2)
        kt = 1.0 - max_tilt / nt if nt > max_tilt else 0.0
        kh = 1.0 - max_head / nh if nh > max_head else 0.0
        qg = K.quat_normalize(K.quat_mul(K.quat_exp((kt * e[0], kt * e[1], kh * e[2])), qg))
        e = K.quat_log(K.quat_mul(q_low, K.quat_conj(qg)))
    state[so] = e[0]                                                     # the bank's inputs at so + i
    state[so + 1] = e[1]
    state[so + 2] = e[2]
    if k == 6:                                                           # H: non-ideal models only
        we = K.quat_rotate(qg, w) if gyr_ok else (0.0, 0.0, 0.0)         # ω_e, earth frame
        state[so + 3] = we[0]
        state[so + 4] = we[1]
        state[so + 5] = we[2]
    bank_step(state, so, coeffs, co)
    py = so + k                                                          # its outputs at so + K + i
    if k == 6:
        v = (state[py] + state[py + 3], state[py + 1] + state[py + 4], state[py + 2] + state[py + 5])  # F e + H ω_e
    else:
        v = (state[py], state[py + 1], state[py + 2])                    # F e
    q_out = K.quat_normalize(K.quat_mul(K.quat_exp(v), qg))
    # Re-anchor: q_G ← output, F's input history shifted by −v (its output drops by v, DC gain 1).
    state[so] = -v[0]
    state[so + 1] = -v[1]
    state[so + 2] = -v[2]
    for i in range(3, k):
        state[so + i] = 0.0
    bank_shift(state, so, coeffs, co)
    for i in range(4):
        state[s_qg + i] = q_out[i]
    return q_out


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    """The ACF, N samples ((N, 3) inputs, (N,) intervals, (N, O_SIZE) output): the one kernel behind both
    ``batch`` and ``update`` (``_step`` runs it on one sample). Per sample (module docstring, 1–6): observer,
    adaptive PCF, error-form compensated filter, output. The loop body is written here rather than in a
    per-sample function, and reads the samples as tuples, because numba counts references to every array
    it binds per sample (row views, a function's array arguments): two atomic operations each, measured at
    a third of the step's time."""
    pcf = state[S_PCF:S_PCF + PCF_STATE_SIZE]
    for i in range(gyr.shape[0]):
        g = (gyr[i, 0], gyr[i, 1], gyr[i, 2])
        a = (acc[i, 0], acc[i, 1], acc[i, 2])
        m = (mag[i, 0], mag[i, 1], mag[i, 2])
        h = dt[i]
        if not (h > 0.0 and math.isfinite(h)):
            K.write_output_row(state, K.quat_to_euler(K.state_quat(state)), out, i)
            continue
        was_init = pcf[K.S_INIT] != 0.0
        weight = observer_step(state, pcf, coeffs, a, h, S_R, S_DIST, S_EXT, C_A1)
        pcf_core(pcf, coeffs[C_KP], coeffs[C_KI], coeffs[C_BMAX], coeffs[C_WINDUP], coeffs[C_DECL], weight,
                 g, a, m, h)
        if pcf[K.S_INIT] == 0.0:
            K.write_output_row(state, K.quat_to_euler(K.state_quat(state)), out, i)
            continue
        q_low = K.state_quat(pcf)
        for j in range(3):
            state[K.S_BIAS + j] = pcf[K.S_BIAS + j]
        if not was_init or state[K.S_INIT] == 0.0:
            error_form_reset(state, coeffs, S_QG, S_BANK, C_BANK, q_low)
            state[K.S_INIT] = 1.0
            K.set_state_quat(state, q_low)
        else:
            if state[S_REINIT] != 0.0:
                error_form_reset(state, coeffs, S_QG, S_BANK, C_BANK, K.state_quat(state))
            ok = K.gyro_ok(g, h)
            w = K.corrected_rates(state, g) if ok else (0.0, 0.0, 0.0)   # ω − b̂ with the PCF's b̂
            q = error_form_step(state, coeffs, S_QG, S_BANK, C_BANK, q_low, w, ok, h, coeffs[C_DTTOL],
                                coeffs[C_MAXERR], coeffs[C_MAXHEAD])
            K.set_state_quat(state, q)
        state[S_REINIT] = 0.0
        e = K.quat_to_euler(K.state_quat(state))
        K.write_output_row(state, e, out, i)
        p = e[1]
        state[S_BRANCH] = (1.0 if p > 0.0 else -1.0) if abs(p) >= coeffs[C_SWITCH] else 0.0


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    """One sample: ``_batch`` on (1, ·) views of the sample and a one-entry array of its interval (scratch of
    this call, not of the state)."""
    dt1 = np.empty(1)
    dt1[0] = dt
    _batch(state, coeffs, gyr.reshape((1, 3)), acc.reshape((1, 3)), mag.reshape((1, 3)), dt1,
           out.reshape((1, K.O_SIZE)))


class ACF(DesignedEstimator):
    """The adaptive complementary filter (5.3): observer-steered PCF feeding the compensated filters, in
    error form on the rotation group (no singularity; the default estimator)."""

    name = "acf"
    Params = ACFParams
    STATE = ACF_STATE  # then the filter bank (DesignedEstimator._state_size)
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    @staticmethod
    def _head_coefficients(p) -> list:
        """The coefficients before the filter bank (``ACF_COEFFS``, shared with acf-euler); the derived α₁
        not yet computed."""
        return list(ACF_COEFFS.pack(
            kp_1_s=p.kp_1_s, ki_1_s2=p.ki_1_s2, gyro_bias_max_rad_s=p.gyro_bias_max_rad_s,
            bias_windup_rad=p.bias_windup_rad, declination_rad=p.declination_rad,
            acc_norm_threshold=p.acc_norm_threshold, observer_growth_1_s=p.observer_growth_1_s,
            observer_decay_s=p.observer_decay_s, gravity_m_s2=p.gravity_m_s2, switch_pitch_rad=p.switch_pitch_rad,
            dt_rel_tol=DT_REL_TOL, max_tilt_error_rad=p.max_tilt_error_rad,
            max_heading_error_rad=p.max_heading_error_rad, alpha1=(0.0, 0.0)))

    def _coefficients(self, p) -> np.ndarray:
        self._bank_cache = error_form_bank(self.design(p))
        head = self._head_coefficients(p)
        assert len(head) == ACF_COEFFS.size
        return np.concatenate([head, self._bank_cache.coeff_block()])

    @staticmethod
    def design(p) -> "Design":
        """The chapter-4 design for the path this filter runs: the PCF with ``p``'s k_P, k_I feeds A and G
        (module docstring, 3), so ``C' = D/P`` inverts that path (``Design.path_models``)."""
        return design_from_params(p.sensor_models, p.lowpass_corner_rad_s, p.lowpass_corner_mag_rad_s,
                                  p.highpass_corner_rad_s, observer_kp_1_s=p.kp_1_s, observer_ki_1_s2=p.ki_1_s2)

    def pcf_params(self) -> PCF.Params:
        """The parameters of this ACF's own PCF (for comparing with ``pcf`` alone)."""
        import dataclasses
        return PCF.Params(**{f.name: getattr(self.params, f.name) for f in dataclasses.fields(PCF.Params)})

    def _state_size(self) -> int:
        return S_BANK + self._bank_cache.state_size()

    def _initial_state(self) -> np.ndarray:
        s = super()._initial_state()
        s[S_PCF + K.S_Q] = 1.0
        s[S_R] = 1.0
        s[S_QG] = 1.0
        return s

    def _on_set_attitude(self, state) -> None:
        q = (state[0], state[1], state[2], state[3])
        state[S_PCF:S_PCF + 4] = q
        state[S_PCF + K.S_INIT] = 1.0
        state[S_PCF + P_HEAD] = 1.0  # a forced attitude includes its heading
        error_form_reset(state, self._coeffs, S_QG, S_BANK, C_BANK, q)

    def _diagnostics(self, state) -> dict:
        # observer_disturbed, external_acceleration, gimbal_branch: from ACF_STATE (base.diagnostics)
        return {"accelerometer_weight": float(1.0 / state[S_R]),
                "pcf_quat_wxyz": tuple(float(v) for v in state[S_PCF:S_PCF + 4])}
