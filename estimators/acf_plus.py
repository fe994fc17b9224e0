"""``acf-plus``: the thesis's ACF with its future work built in (chapters 7–8): bias at rest, external
acceleration, magnetic disturbances, free acceleration.

The thesis's ACF is a complementary filter in error form: the gyro carries the attitude, the accelerometer
and the magnetometer pull it back slowly through a low-pass on the *difference* (``O = G + F (A − G)``, (4.1)
–(4.7), system.md), and Suh's observer ((5.3)–(5.5)) cuts the accelerometer's share when the specific force
is not gravity. Its conclusion (seed lines ~1540–1562) names what it lacks: a mechanism against the gyro's
accumulated error under external forces, one against magnetic disturbances, and the separation of gravity
from linear acceleration. ``acf-plus`` keeps the complementary structure and adds those, each for a stated
reason (../shared/docs/estimator-findings.md measured which mattered on a prototype). The output is

    q = Rz(ψ_c) ⊗ Exp(κ τ ρ) ⊗ δ_inc ⊗ q_G

with ``q_G`` the gyro-propagated attitude (the *quasi-inertial* frame I: body → I), ``δ_inc`` an inclination
correction (horizontal rotations only), ``Exp(κ τ ρ)`` its lead over the low-pass's delay (step 3a)
and ``Rz(ψ_c)`` a heading correction about the earth's vertical. Per
sample:

1. **Gyro** (G of (4.1)): ``q_G ← q_G ⊗ Exp((ω − b̂) Δt)``, exact for a rate constant over the interval.
2. **Accelerometer low-passed in the quasi-inertial frame** (issue 10, item 2). ``a_I = R(q_G) a`` is the
   specific force in a frame that does not rotate with the body, so gravity is (nearly) constant there and a
   translational acceleration of zero mean over the filter's time averages out instead of tilting the
   estimate. A second-order Butterworth low-pass (``ω = √2/τ``, ``ζ = 1/√2``: a group delay of τ at low
   frequency like a first-order filter of time τ, but −40 dB/decade above; discretised exactly for each Δt,
   so independent of the sample rate) gives ``ā_I``. (Tried first: two first-order stages of τ/2, the same
   delay; they pass twice as much of a 0.5 Hz translation and scored 0.15° worse in inclination on BROAD's
   slow translation.) This is the complementary filter F = G_L of (4.2)
   applied where it belongs: the low-passed *direction of gravity* in a frame where only the gyro's error
   moves it. The prototype measured it as the mechanism that matters (inclination 5.6° → 0.9°).
3. **Inclination** (A − G of (4.3), in error form): ``δ_inc`` is rotated by the shortest (horizontal)
   rotation ``c`` taking ``R(δ_inc) ā_I`` onto the upward specific force ``−e_z``, weighted by the thesis's
   observer: ``δ_inc ← Exp(w c) ⊗ δ_inc``. The low-pass already is the filter, so with ``w = 1`` the whole
   remaining difference is taken each sample (it is one sample's change of the filtered direction).
3a. **Tilt lead over the low-pass's delay.** ``ā_I`` is gravity's direction as it was about τ ago (the
   Butterworth's group delay at low frequency), so a drift of the gyro frame at rate ``d`` leaves the tilt
   ``d τ`` behind, and ρ (below, the correction's rate low-passed over τ) is ``−d`` seen through that delay.
   The output's tilt is led by that lag: ``q = Rz(ψ_c) ⊗ Exp(κ τ ρ) ⊗ δ_inc ⊗ q_G`` with
   ``κ = lp(‖ω‖²)/(lp(‖ω‖²) + ω_c²)``, the share of ρ's variance that is the gyro's rate-proportional drift
   (scale factor, misalignment: it grows with ‖ω‖) rather than the accelerometer's translation noise (which
   does not); ``ω_c`` (``tilt_lead_rate_rad_s``) is the rate at which the two are equal. The lead touches
   only the output: the filter's own state, and the heading correction, run on ``δ_inc ⊗ q_G`` as before,
   so it cannot destabilise the loop. On BROAD (2026-12-16) both ``acf-plus`` without the lead and VQF
   left a tilt offset of 1–2° for tens of seconds on the fast combined trial (21), the same to 0.02°;
   a full lead (κ = 1) removed part of it but cost 0.1–0.2° on the translation trials, the rate weight
   keeps most of the gain (docs/results.md).
4. **Observer on what remains** ((5.3)–(5.5)). The prototype found that gating the low-pass's *input* by the
   accelerometer norm biases the averaged direction (6–24°: dropping samples asymmetrically). So Suh's test
   runs on the *output*: ``f = |‖ā‖²/g² − 1| > δ`` flags a sustained acceleration the low-pass did not
   cancel (a long push, a centripetal acceleration, a tap's aftermath); while flagged the noise ratio grows,
   ``r ← max(α₁ r + α₂ Δt ε/g, 1)`` (5.4), with ``ε = ‖R(δ_inc) ā_I + g e_z‖``; unflagged it decays,
   ``r ← 1 + α₁ (r − 1)`` (5.5, as in ``acf``), ``α₁ = exp(−Δt/τ_decay)``, and ``w = 1/r``.
5. **Gyro bias** (item 1), a per-body-axis Kalman filter on ``b`` with covariance ``P`` (3 × 3), random walk
   ``P += σ₀²/T_forget Δt I`` (the bias is forgotten over ``T_forget``):

   - *rest detection*: the gyro and the accelerometer low-passed (time ``τ_rest``); at rest when for at least
     ``T_rest`` both deviations ``‖ω − ω̄‖``, ``‖a − ā‖`` and the low-passed rate itself ``‖ω̄ − b̂‖`` stay
     below their thresholds. At rest ``ω̄`` measures the bias directly: three scalar updates with variance
     ``σ_rest² τ_rest/Δt`` (a low-passed signal carries one independent value per ``τ_rest``, not per
     sample), so the bias converges within a second or two of rest;
   - *in motion*, conservatively: the inclination correction's rate ``ρ = lp(w c/Δt)`` (earth frame,
     horizontal, low-passed over ``τ``) is the drift the accelerometer keeps taking out; a bias error δb
     drifts the gyro frame at ``R δb`` in the earth frame, which step 3 removes at ``−(R δb)_h`` as seen
     through the accelerometer's low-pass, so ``ρ = −H δb`` with ``H`` the north and east rows of ``R(q_6D)``
     passed through the same low-passes as ρ (the Butterworth, then ρ's own) (a body turning faster than τ would otherwise be read
     as a bias about the wrong axis: tried, it drove the vertical bias the wrong way), and ``H b = H b̂ − ρ``
     is a measurement of the bias along those two directions, with variance
     ``(σ² + 4 hPhᵀ) τ/Δt``: the ``τ/Δt`` again for correlated samples, the ``4 hPhᵀ`` keeping the loop
     closed through the ``τ``-lagged ``ρ`` damped (its gain times τ stays below ¼), and
     ``σ² = σ_motion² + s² lp(‖ω‖²) + (ε/(g τ))²`` the measurement's noise model: the bias's plausible
     change, the gyro's scale-factor error ``s`` at the present rates (at 200 °/s a 1 % error looks like a
     2 °/s bias: fast motion teaches nothing about the bias, and without this term the estimate wandered to
     1.8 °/s on BROAD's fast combined trial) and the sustained acceleration ε the low-pass still holds. Skipped
     while the observer flags external acceleration, and for the first 3τ after an alignment (or
     ``set_attitude``), when ρ is the alignment error settling, not a drift; With ``σ_motion`` the size of the bias's plausible change the gain
     is a few hundredths per second: the prototype's motion learning wandered (to 1.3 °/s) because it was not;
   - the estimate is bounded by ``bias_max_rad_s``; ``√(tr P/3)`` is reported as its 1σ.
6. **Magnetic disturbances** (item 3). The field's norm ``‖m‖`` and dip ``∠(m_E, horizontal)`` (in the
   corrected 6D earth frame, so the dip needs no heading) are compared with a learnt reference by a χ² test
   with two degrees of freedom from a noise model: ``(Δ‖m‖/(σ_n‖m‖_ref))² + (Δdip/σ_dip)² > −2 ln p_fa``, with
   ``σ_n``, ``σ_dip`` the 1σ spread of an undisturbed, calibrated field over orientations and ``p_fa`` the
   false-alarm probability (the reference is the field itself during the first 2τ after the alignment,
   while the tilt, and with it the dip, settles), not tuned percentages (the prototype's 2.5 % threshold overfitted: 1.87° in
   sample, 3.77° held out). Undisturbed samples refine the reference (time ``T_ref``). While disturbed the
   heading correction is weighted by ``(χ²_thr/χ²)²``, a redescending weight: a field just outside the test
   (a magnet a few cm away, a slightly off calibration) still corrects a little, a strongly disturbed one
   practically not at all, and the heading runs on the gyro. (A hard cut scored 2.75° on BROAD's 4 cm
   attached magnet against VQF's 1.09°: the gyro drifted over a minute of rejection.) A *candidate* field (the same statistics,
   restarted on every inconsistent sample) that stays consistent for ``T_new`` while the body moves (only
   motion shows that the field is homogeneous; at rest the gyro holds the heading anyway) becomes the
   reference; after ``T_reject_max`` of rejection the candidate is accepted anyway (re-acquire, bounded
   time on the gyro). After a rejection the field must pass the test for ``mag_min_ok_s`` without a break
   before it corrects the heading again. The magnetometer corrects the heading only (``Rz``): never the inclination.
7. **Heading** ((4.4) G_LM in error form): with the field in the output frame ``m_O = Rz(ψ_c) R(q_6D) m``
   the heading error is ``e = atan2(m_Oy, m_Ox) − declination`` and ``ψ_c ← ψ_c − k e``, ``k = 1 −
   exp(−Δt/τ_mag)``. **Recovery** (item 5): ``e`` low-passed over ``τ_fast``; while that mean error exceeds
   ``heading_fast_rad`` in a field that has passed the test for ``heading_fast_wait_s`` without a break
   (norm and dip as learnt: the error is the estimate's, not the field's; a disturbed field that passes the
   test at a few orientations does not last that long) the correction runs with ``τ_fast`` instead, until
   the mean error is below a quarter of ``heading_fast_rad`` (hysteresis, so that the recovery finishes). No field (6D): the heading runs on the gyro;
   the first usable field aligns it at once.
8. **Free acceleration** (item 4, chapter 8): ``a_free = R(q) a + g e_z`` in NED, m/s², gravity removed,
   in ``diagnostics()["free_acc_earth_m_s2"]`` and, for a whole recording, ``batch_free_acc``.
9. **Attitude variance** (a documented error model, not a Kalman covariance): per channel (tilt, heading)
   the gyro adds ``(N² + 2√(v P_b)) Δt`` (angle random walk of density N, and the bias's 1σ integrated
   over time, ``P_b = tr P/3``), and each correction pulls ``v`` towards the measurement's variance with
   the correction's gain (tilt ``w Δt/τ``, heading ``k`` while the field is undisturbed). ``v`` grows while
   the filter runs on the gyro alone.

Where it stands against VQF, and why (BROAD, the 12 trials in ../shared, 2026-12-16, defaults before
``tau_mag_s`` became 13 s; RMSE over movement samples, acf-plus / VQF from one run):

- *Inclination* ties VQF on ten trials (per trial within ±0.035°) because the error there is common to both:
  the per-sample inclination errors of the two correlate at 0.95–1.00 on every trial but 21 and 30, and the
  time constant hardly moves them (trial 07, fast rotation: 1.07° at τ = 1.5 s, 1.01° at 3 s, 1.08° at 6 s).
  Both run the same mechanism (gravity low-passed in the gyro-propagated frame, Laidig & Seel 2023), so what
  is left there is the sensor and the reference, not the filter. The margin (mean 0.675° against 0.699°) is
  the tilt lead's (step 3a) on the fast trials: 21, 1.50° against 1.72°; 30, 1.16° against 1.25°. The rest is
  a trade of τ: translation and vibration want it long (10: 0.31° → 0.23° at 6 s; 27: 0.40° → 0.29°), the
  fast and magnetic trials short (21: 1.50° → 1.95°; 35: 0.66° → 0.79°). The observer (step 4) never acts
  on these trials (δ from 0.02 to 0.2, α₂ = 0: identical figures) and the bias in motion barely
  (σ_motion ×10 or ÷3: ±0.002° mean).
- *Heading* is the larger part of the total, and there the magnetometer, not the gyro, limits it: with the
  magnetometer removed (6D) the heading drifts 0.003–0.05 °/s over whole trials, while the field measured in
  the lab pulls the heading 2–3° off as the body translates through it (10, 15: the error grows from 0.5° to
  2.2–2.8° over the trial, both filters). A slower heading correction therefore helps every undisturbed
  trial (τ_mag 9 → 20 s: 10, 1.84° → 1.36°; 15, 2.45° → 1.81°; 21, 3.69° → 2.90°) and hurts where the gyro
  must carry the heading through fast motion or a disturbance (30: 1.23° → 2.59°, the error grows to −4° in
  30 s of motion near the magnet and recovers at 1/τ_mag; 35: 1.05° → 1.94°). Cross-validation chose 13 s on
  every fold. On trial 27 (−4.5° offset already at rest) and on the attached-magnet trials every filter loses.
- Tried here and *not kept* (worse in sample at the defaults already, or, the Kalman gain, held out): the
  magnetometer's heading measured with the led tilt (step 3a; 07 heading 1.31° → 1.21°, but 21 3.69° →
  4.60°: mean total 2.259° → 2.319°); a Kalman gain for the heading from the error model (step 9), fast
  after a rejection and slow in a steady field (the bias's 1σ it integrates grows to 0.35 °/s in motion while
  the gyro drifts by 0.05 °/s at most; with a realistic random walk and selected by total, held out 2.156° /
  2.256° (A/B, leave one group out) against 2.106° / 2.096° for the plain gain over a like grid of τ_mag, τ,
  T_forget and σ_n); a heading gain growing with the rate (the gyro's
  scale-factor error; mean total 2.30–2.43°); the vertical bias learnt from the heading correction's rate
  like ρ (10: 1.87° → 1.97°: the lab field's slow error is read as a bias); a harder cut of the disturbed
  field's weight ((χ²_thr/χ²)^p, p = 4 … ∞: 33 improves to 1.77°, 35 worsens to 2.83°; mean 2.27–2.31°);
  online hard-iron calibration (a sphere fit does not shrink the attached magnets' norm spread: 19.8 %
  → 21.4 % on 33, so the disturbance is not a body-fixed offset); and the tilt lead weighted by a measured
  translation term, ``s² lp(‖ω‖²)/(s² lp(‖ω‖²) + lp(‖a_I + g e_z‖²)/(g τ)²)`` in place of ``ω_c`` (one
  parameter fewer; mean inclination 0.689–0.696° against 0.675°: the fast combined trial translates too, and
  21 lost most of its lead, 1.60–1.70° against 1.50°).

Bad input: ``Δt`` ≤ 0 or not finite skips the sample (output held); a non-finite or implausible gyro sample
skips propagation; a zero or non-finite accelerometer skips steps 2–5's accelerometer parts; a zero or
non-finite magnetometer (or None: 6D) skips 6–7.

State and coefficients are declared once by name (``STATE``, ``COEF`` below; the slots marked ``diag`` are what
``diagnostics()`` reports); what a step gives beside the attitude (step 8) is kept apart from the state, after it
(``LAST``: the next step never reads it), and the coefficients derived for the last Δt are on the coefficients'
side. ``estimators.reference.acf_plus`` is the same step in plain numpy, rotation matrices instead of quaternions,
and tests/estimators/test_acf_plus_reference.py holds the two to 1e-12 sample by sample.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from ._layout import Layout, Slot
from .base import AttitudeSeries, Estimator, param

kernel = K.kernel
inline_kernel = K.inline_kernel
uncounted_kernel = K.uncounted_kernel  # the entry kernels: no reference counts (estimators._jit)

__all__ = ["ACFPlus", "STATE", "LAST", "COEF", "slot_view"]


# --- the state and the coefficients, declared once by name (estimators/_layout.py) -----------------------

STATE = Layout("acf-plus state", [
    Slot("q_g", 4, "gyro-propagated attitude q_G (body → quasi-inertial frame I)"),
    Slot("q_inc", 4, "inclination correction δ_inc (I → 6D earth), horizontal rotations"),
    Slot("psi_c", 1, "heading correction ψ_c about the earth vertical, rad"),
    Slot("acc_lp", 3, "ā_I, the low-passed a_I, m/s²"),
    Slot("acc_lp_d", 3, "its rate of change (the second-order filter's other state), m/s³"),
    Slot("obs_r", 1, "observer noise ratio r ≥ 1 ((5.4), (5.5))", diag="float", key="observer_ratio"),
    Slot("obs_dist", 1, "1 while (5.3) flags ā", diag="bool", key="observer_disturbed"),
    Slot("rho", 2, "low-passed inclination-correction rate (earth north, east), rad/s"),
    Slot("h_lp", 6, "rows north, east of R(q_6D) through the accelerometer's low-pass"),
    Slot("h_lp_d", 6, "... its rates (the filter's other state), 1/s"),
    Slot("h_eff", 6, "... and then through ρ's low-pass: the motion measurement's rows H"),
    Slot("w2_lp", 1, "‖ω − b̂‖² low-passed over τ (the scale-factor term of the motion noise), rad²/s²"),
    Slot("bias_p", 9, "bias covariance P, (rad/s)², row-major"),
    Slot("rest_gyr", 3, "low-passed gyro for rest detection, rad/s"),
    Slot("rest_acc", 3, "low-passed accelerometer for rest detection, m/s²"),
    Slot("rest_t", 1, "time the rest conditions have held, s"),
    Slot("at_rest", 1, "1 while at rest", diag="bool"),
    Slot("mag_ref", 3, "1 once set; reference field norm (any unit) and dip (rad)"),
    Slot("mag_cand", 3, "candidate: time consistent (s), norm, dip"),
    Slot("mag_dist", 1, "1 while the field is rejected", diag="bool", key="mag_disturbed"),
    Slot("mag_dist_t", 1, "time rejected so far, s"),
    Slot("head_ok", 1, "1 once the heading is aligned from a field"),
    Slot("head_elp", 1, "low-passed heading error, rad"),
    Slot("head_fast", 1, "1 while the fast recovery runs", diag="bool", key="heading_recovery"),
    Slot("mag_ok_t", 1, "time the field has passed the test without a break, s"),
    Slot("var", 2, "error-model variances, tilt and heading, rad²"),
    Slot("resets", 1, "reset counter", diag="int", key="reset_counter"),
    Slot("age", 1, "time since the alignment, s"),
], start=K.S_HEADER)

# What the last sample gave beside the attitude (step 8), after the state: written by each step, read by
# ``diagnostics()`` and ``batch_free_acc``, never by the next step.
LAST = Layout("acf-plus outputs of the last sample", [
    Slot("free_acc", 3, "free acceleration, NED, m/s² (NaN: no usable accelerometer)", diag="floats",
         key="free_acc_earth_m_s2", role="scratch"),
    Slot("ext_m_s2", 1, "‖free acceleration‖, m/s²", diag="float", key="external_acceleration", role="scratch"),
], start=STATE.end, kind="scratch")

# The coefficients: the parameters as the kernel reads them, then the ones derived for the last Δt (a cache
# the kernel refills when Δt changes; NaN in ``dt`` forces it).
COEF = Layout("acf-plus coefficients", [
    Slot("g", 1, "gravity's magnitude g, m/s²"),
    Slot("tau_acc", 1, "τ of the quasi-inertial low-pass (step 2), s"),
    Slot("lead_wc2", 1, "ω_c² of the tilt lead (step 3a), rad²/s²"),
    Slot("delta", 1, "δ of Suh's test (5.3)"),
    Slot("grow", 1, "α₂ of (5.4), per s per g"),
    Slot("bias_max", 1, "bound on each axis of the bias, rad/s"),
    Slot("bias_q", 1, "bias random walk σ₀²/T_forget, (rad/s)²/s"),
    Slot("bias_r_rest", 1, "rest measurement variance × Δt (σ_rest² τ_rest), (rad/s)² s"),
    Slot("bias_r_motion", 1, "σ_motion² of the in-motion measurement, (rad/s)²"),
    Slot("gyro_scale2", 1, "s², the scale-factor error squared"),
    Slot("rest_gyr", 1, "rest threshold on the gyro deviations, rad/s"),
    Slot("rest_acc", 1, "rest threshold on the accelerometer deviation, m/s²"),
    Slot("rest_time", 1, "T_rest, s"),
    Slot("tau_rest", 1, "τ_rest of the rest low-passes, s"),
    Slot("mag_sn", 1, "σ_n, relative norm spread of the field"),
    Slot("mag_sd", 1, "σ_dip, rad"),
    Slot("mag_chi2", 1, "χ² threshold −2 ln p_fa (two degrees of freedom)"),
    Slot("mag_new", 1, "T_new, s"),
    Slot("mag_max", 1, "T_reject_max, s"),
    Slot("fast_rad", 1, "heading_fast_rad, rad"),
    Slot("fast_wait", 1, "heading_fast_wait_s, s"),
    Slot("mag_min_ok", 1, "mag_min_ok_s, s"),
    Slot("decl", 1, "declination, rad"),
    Slot("arw2", 1, "N², (rad/s)²/Hz"),
    Slot("var_incl", 1, "tilt measurement variance, rad²"),
    Slot("var_head", 1, "heading measurement variance, rad²"),
    Slot("p0", 1, "initial bias variance σ₀², (rad/s)²"),
    Slot("tau_decay", 1, "τ of α₁ in (5.4), (5.5), s"),
    Slot("tau_mag", 1, "τ_mag, s"),
    Slot("tau_fast", 1, "τ_fast, s"),
    Slot("tau_ref", 1, "T_ref, s"),
    Slot("dt", 1, "the Δt the derived coefficients below were computed for, s (NaN: none yet)", role="derived"),
    Slot("f00", 1, "Butterworth transition Φ₀₀", role="derived"),
    Slot("f01", 1, "Butterworth Φ₀₁, s", role="derived"),
    Slot("f10", 1, "Butterworth Φ₁₀, 1/s", role="derived"),
    Slot("f11", 1, "Butterworth Φ₁₁", role="derived"),
    Slot("a_rho", 1, "exp(−Δt/τ) of ρ's and lp(‖ω‖²)'s low-pass", role="derived"),
    Slot("a_rest", 1, "exp(−Δt/τ_rest)", role="derived"),
    Slot("a_obs", 1, "α₁ = exp(−Δt/τ_decay)", role="derived"),
    Slot("k_mag", 1, "1 − exp(−Δt/τ_mag)", role="derived"),
    Slot("k_fast", 1, "1 − exp(−Δt/τ_fast)", role="derived"),
    Slot("a_fast", 1, "exp(−Δt/τ_fast)", role="derived"),
    Slot("k_ref", 1, "1 − exp(−Δt/T_ref)", role="derived"),
], kind="coefficients")


def _offsets(layout: Layout):
    """The layout's slot offsets as a namedtuple, for the kernels: numba reads a global namedtuple's fields as
    compile-time constants (a ``Layout``'s attributes it cannot read)."""
    names = [slot.name for slot in layout.slots]
    return namedtuple(layout.title.replace("-", "_").replace(" ", "_"), names)(*(layout.offset(n) for n in names))


_S = _offsets(STATE)
_L = _offsets(LAST)
_C = _offsets(COEF)


def slot_view(layout: Layout, array: np.ndarray) -> dict:
    """Every slot of ``layout`` read from ``array``: floats for one-long slots, array copies otherwise."""
    return {slot.name: (float(array[layout.offset(slot.name)]) if slot.size == 1
                        else np.array(layout.view(array, slot.name))) for slot in layout.slots}


@dataclass(frozen=True)
class ACFPlusParams:
    """acf-plus's parameters: every one a physical quantity or a noise-model figure (module docstring)."""

    tau_acc_s: float = param(3.0, "Time constant of the accelerometer low-pass in the quasi-inertial frame, s: "
                                  "translational accelerations averaging to zero over it do not tilt the "
                                  "estimate.", lo_open=True, lo=0.0, hi=100.0)
    tilt_lead_rate_rad_s: float = param(4.0, "ω_c of the tilt lead (step 3a): the output's tilt leads the "
                                             "inclination correction by τ ρ lp(‖ω‖²)/(lp(‖ω‖²) + ω_c²), the "
                                             "share of ρ that is the gyro's rate-proportional drift; the rate "
                                             "at which that drift equals ρ's accelerometer noise, rad/s "
                                             "(1e6: no lead).", lo_open=True, lo=0.0, hi=1e6)
    tau_mag_s: float = param(13.0, "Time constant of the heading correction from the magnetometer, s "
                                   "(chosen by cross-validation, scripts/tune_acf_plus.py).",
                             lo_open=True, lo=0.0, hi=1000.0)
    acc_norm_threshold: float = param(0.05, "δ of Suh's test (5.3) on the low-passed accelerometer: external "
                                            "acceleration flagged while |‖ā‖²/g² − 1| > δ (dimensionless).",
                                      lo=0.0, hi=10.0)
    observer_growth_1_s: float = param(150.0, "α₂ of (5.4): growth of the noise ratio r per second per g of "
                                              "unexplained low-passed specific force, while flagged.",
                                       lo=0.0, hi=1e6)
    observer_decay_s: float = param(0.5, "Time constant of r's decay to nominal ((5.5)), s.",
                                    lo_open=True, lo=0.0, hi=1e3)
    gravity_m_s2: float = param(9.81, "Magnitude of gravity, m/s².", lo=1.0, hi=20.0)
    rest_gyr_rad_s: float = param(0.035, "Rest detection: largest gyro deviation from its low-pass (and "
                                         "low-passed rate) at rest, rad/s (2 °/s).", lo_open=True, lo=0.0,
                                  hi=10.0)
    rest_acc_m_s2: float = param(0.5, "Rest detection: largest accelerometer deviation from its low-pass at "
                                      "rest, m/s².", lo_open=True, lo=0.0, hi=100.0)
    rest_time_s: float = param(1.5, "Rest detection: how long the conditions must hold, s.", lo=0.0, hi=100.0)
    rest_filter_s: float = param(0.5, "Rest detection: time constant of its low-passes, s.",
                                 lo_open=True, lo=0.0, hi=100.0)
    bias_sd_init_rad_s: float = param(0.0087, "1σ of the gyro bias before any learning, rad/s (0.5 °/s).",
                                      lo_open=True, lo=0.0, hi=1.0)
    bias_forget_s: float = param(100.0, "Time over which the bias is forgotten (its random walk reaches the "
                                        "initial 1σ), s.", lo_open=True, lo=0.0, hi=1e6)
    bias_sd_rest_rad_s: float = param(0.0005, "1σ of the rest measurement of the bias (low-passed gyro), rad/s "
                                              "(0.03 °/s).", lo_open=True, lo=0.0, hi=1.0)
    bias_sd_motion_rad_s: float = param(0.0017, "1σ of the in-motion measurement of the bias from the "
                                                "inclination correction, rad/s (0.1 °/s); larger is more "
                                                "conservative.", lo_open=True, lo=0.0, hi=10.0)
    gyro_scale_sd: float = param(0.01, "1σ of the gyro's scale-factor and axis-misalignment error "
                                       "(dimensionless): an apparent bias of this fraction of the rate "
                                       "enters the in-motion bias measurement's noise.", lo=0.0, hi=1.0)
    bias_max_rad_s: float = param(0.05, "Bound on each axis of the bias estimate, rad/s.", lo=0.0, hi=10.0)
    mag_norm_sd: float = param(0.027, "1σ spread of an undisturbed field's norm over orientations, relative, dimensionless "
                                      "(a calibration figure; 2.7 %: with the default false-alarm probability "
                                      "the test rejects beyond 3.7σ, 10 %, the threshold VQF publishes).",
                               lo_open=True, lo=0.0, hi=1.0)
    mag_dip_sd_rad: float = param(0.047, "1σ spread of an undisturbed field's dip over orientations, rad "
                                         "(2.7°: rejection beyond 10°, as VQF's).",
                                  lo_open=True, lo=0.0, hi=1.0)
    mag_false_alarm: float = param(1e-3, "False-alarm probability of the field's χ² test per sample "
                                         "(dimensionless).", lo_open=True, lo=0.0, hi=0.5)
    mag_min_ok_s: float = param(0.5, "After a rejection, how long the field must pass the test without a break "
                                     "before it corrects the heading again, s (a disturbed field crossing the "
                                     "test's region for a moment is not taken).", lo=0.0, hi=100.0)
    mag_ref_tau_s: float = param(20.0, "Time constant with which undisturbed samples refine the reference "
                                       "field (and a candidate field is averaged), s.", lo_open=True, lo=0.0,
                                 hi=1e5)
    mag_new_s: float = param(20.0, "A steady new field seen this long in motion becomes the reference, s.",
                             lo=0.0, hi=1e5)
    mag_reject_max_s: float = param(60.0, "Longest time the heading runs on the gyro before the field is "
                                          "re-acquired, s.", lo=0.0, hi=1e5)
    heading_fast_rad: float = param(0.35, "Mean heading error (over heading_fast_tau_s) in an undisturbed "
                                          "field beyond which the fast recovery runs, rad.", lo_open=True,
                                    lo=0.0, hi=math.pi)
    heading_fast_wait_s: float = param(3.0, "How long the field must pass the test without a break before the "
                                            "fast heading recovery may run, s (a disturbed field that passes "
                                            "the test at a few orientations must not be taken fast).",
                                       lo=0.0, hi=100.0)
    heading_fast_tau_s: float = param(1.0, "Time constant of the fast heading recovery, and of the error mean "
                                           "that starts it, s.", lo_open=True, lo=0.0, hi=100.0)
    gyro_noise_rad_s: float = param(2e-4, "Gyro noise density N (rad/s per √Hz) of the error model.",
                                    lo=0.0, hi=1.0)
    incl_sd_rad: float = param(0.01, "1σ of the low-passed accelerometer's inclination, rad (error model).",
                               lo_open=True, lo=0.0, hi=1.0)
    head_sd_rad: float = param(0.05, "1σ of the magnetometer's heading, rad (error model).",
                               lo_open=True, lo=0.0, hi=3.2)
    declination_rad: float = param(0.0, "Magnetic declination, rad (east positive).", lo=-math.pi, hi=math.pi)


def coefficients(p: ACFPlusParams) -> np.ndarray:
    """The kernel's coefficient array for ``p`` (the Δt cache empty)."""
    c = np.full(COEF.size, np.nan)
    c[_C.g] = p.gravity_m_s2
    c[_C.tau_acc] = p.tau_acc_s
    c[_C.lead_wc2] = p.tilt_lead_rate_rad_s ** 2
    c[_C.delta] = p.acc_norm_threshold
    c[_C.grow] = p.observer_growth_1_s
    c[_C.bias_max] = p.bias_max_rad_s
    c[_C.bias_q] = p.bias_sd_init_rad_s ** 2 / p.bias_forget_s   # random walk: σ₀² reached after T_forget
    c[_C.bias_r_rest] = p.bias_sd_rest_rad_s ** 2 * p.rest_filter_s  # × 1/Δt: one value per τ_rest
    c[_C.bias_r_motion] = p.bias_sd_motion_rad_s ** 2
    c[_C.gyro_scale2] = p.gyro_scale_sd ** 2
    c[_C.rest_gyr] = p.rest_gyr_rad_s
    c[_C.rest_acc] = p.rest_acc_m_s2
    c[_C.rest_time] = p.rest_time_s
    c[_C.tau_rest] = p.rest_filter_s
    c[_C.mag_sn] = p.mag_norm_sd
    c[_C.mag_sd] = p.mag_dip_sd_rad
    c[_C.mag_chi2] = -2.0 * math.log(p.mag_false_alarm)  # χ² (2 degrees of freedom) quantile at 1 − p_fa
    c[_C.mag_new] = p.mag_new_s
    c[_C.mag_max] = p.mag_reject_max_s
    c[_C.fast_rad] = p.heading_fast_rad
    c[_C.fast_wait] = p.heading_fast_wait_s
    c[_C.mag_min_ok] = p.mag_min_ok_s
    c[_C.decl] = p.declination_rad
    c[_C.arw2] = p.gyro_noise_rad_s ** 2
    c[_C.var_incl] = p.incl_sd_rad ** 2
    c[_C.var_head] = p.head_sd_rad ** 2
    c[_C.p0] = p.bias_sd_init_rad_s ** 2
    c[_C.tau_decay] = p.observer_decay_s
    c[_C.tau_mag] = p.tau_mag_s
    c[_C.tau_fast] = p.heading_fast_tau_s
    c[_C.tau_ref] = p.mag_ref_tau_s
    return c


# --- the step --------------------------------------------------------------------------------------------

#: A relative change of Δt below this is the rounding of the time stamps, not a change of the rate: the
#: coefficients derived for the last Δt are kept. (t = k/f in float64 is off by up to half an ulp of t, at
#: t = 3500 s 2e-13 s, so Δt = diff(t) wanders by up to 1e-10 of 3.5 ms: compared exactly, every exp of the step
#: was recomputed on six samples in ten of a million-sample recording. Coefficients for a Δt off by 1e-9 are off
#: by about 1e-9 Δt/τ ≈ 1e-12 of themselves.)
DT_REL_TOL = 1e-9

@inline_kernel
def _refresh_dt(c, dt):
    """Every exp of the step, for this Δt (recomputed only when Δt changes by more than DT_REL_TOL)."""
    if abs(dt - c[_C.dt]) <= DT_REL_TOL * c[_C.dt]:  # False while c[dt] is NaN (none yet)
        return
    c[_C.dt] = dt
    # the second-order Butterworth low-pass of step 2, ω = √2/τ, ζ = 1/√2, discretised exactly (zero-order
    # hold): Φ = exp(A Δt) for A = [[0, 1], [−ω², −2ζω]], e^{At} = e^{−σt}(cos(ω_d t) I + sin(ω_d t)/ω_d (A + σI))
    w = math.sqrt(2.0) / c[_C.tau_acc]
    sig = w / math.sqrt(2.0)
    wd = w / math.sqrt(2.0)
    e = math.exp(-sig * dt)
    co, si = math.cos(wd * dt), math.sin(wd * dt) / wd
    c[_C.f00] = e * (co + sig * si)
    c[_C.f01] = e * si
    c[_C.f10] = -e * w * w * si
    c[_C.f11] = e * (co + (sig - 2.0 * sig) * si)
    c[_C.a_rho] = math.exp(-dt / c[_C.tau_acc])
    c[_C.a_rest] = math.exp(-dt / c[_C.tau_rest])
    c[_C.a_obs] = math.exp(-dt / c[_C.tau_decay])         # α₁ of (5.4), (5.5)
    c[_C.k_mag] = 1.0 - math.exp(-dt / c[_C.tau_mag])
    c[_C.k_fast] = 1.0 - math.exp(-dt / c[_C.tau_fast])
    c[_C.a_fast] = math.exp(-dt / c[_C.tau_fast])
    c[_C.k_ref] = 1.0 - math.exp(-dt / c[_C.tau_ref])


@inline_kernel
def _bias_update(state, c, h, z, r_base, r_hph, r_scale):
    """One scalar measurement ``z = h·b`` of the bias with variance ``(r_base + r_hph·hPhᵀ)·r_scale``."""
    p = _S.bias_p
    ph0 = state[p] * h[0] + state[p + 1] * h[1] + state[p + 2] * h[2]
    ph1 = state[p + 3] * h[0] + state[p + 4] * h[1] + state[p + 5] * h[2]
    ph2 = state[p + 6] * h[0] + state[p + 7] * h[1] + state[p + 8] * h[2]
    hph = h[0] * ph0 + h[1] * ph1 + h[2] * ph2
    s = hph + (r_base + r_hph * hph) * r_scale
    if not (s > 0.0) or not math.isfinite(s) or not math.isfinite(z):
        return
    b = K.S_BIAS
    y = z - (h[0] * state[b] + h[1] * state[b + 1] + h[2] * state[b + 2])
    k0, k1, k2 = ph0 / s, ph1 / s, ph2 / s
    bmax = c[_C.bias_max]
    state[b] = min(max(state[b] + k0 * y, -bmax), bmax)
    state[b + 1] = min(max(state[b + 1] + k1 * y, -bmax), bmax)
    state[b + 2] = min(max(state[b + 2] + k2 * y, -bmax), bmax)
    ks = (k0, k1, k2)
    phs = (ph0, ph1, ph2)
    for i in range(3):
        for j in range(3):
            state[p + 3 * i + j] -= ks[i] * phs[j]


@inline_kernel
def _north_east_rows(q):
    """The north and east rows of ``R(q)`` (body → earth) for a unit ``q``: ``R(q)ᵀ e_x`` and ``R(q)ᵀ e_y``,
    written out (rotating the unit vectors multiplied every zero of them: numba's flags keep ``0·x``)."""
    w, x, y, z = q
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x))


@inline_kernel
def _initialise(state, c, gyr, gyr_ok, acc, an, mag, mn):
    """Alignment from one sample ((2.10), (2.11), (2.5) via ``accmag_quat``): I = earth at this instant."""
    q0, _, ok_mag = K.accmag_quat_norms(acc, an, mag, mn, c[_C.decl])
    K.set_state_quat(state, q0)
    state[K.S_INIT] = 1.0
    s = _S
    for i in range(4):
        state[s.q_g + i] = q0[i]
        state[s.q_inc + i] = 1.0 if i == 0 else 0.0
    state[s.psi_c] = 0.0
    a_i = K.quat_rotate(q0, acc)
    for i in range(3):
        state[s.acc_lp + i] = a_i[i]
        state[s.acc_lp_d + i] = 0.0
        state[s.rest_gyr + i] = gyr[i] if gyr_ok else 0.0
        state[s.rest_acc + i] = acc[i]
    for i in range(9):
        state[s.bias_p + i] = c[_C.p0] if i % 4 == 0 else 0.0
    state[s.obs_r] = 1.0
    state[s.obs_dist] = 0.0
    state[s.rho] = 0.0
    state[s.rho + 1] = 0.0
    rows = _north_east_rows(q0)
    for i in range(6):
        state[s.h_lp + i] = rows[i]
        state[s.h_lp_d + i] = 0.0
        state[s.h_eff + i] = rows[i]
    state[s.w2_lp] = 0.0
    state[s.age] = 0.0
    state[s.rest_t] = 0.0
    state[s.at_rest] = 0.0
    state[s.mag_ref] = 0.0
    state[s.mag_dist] = 0.0
    state[s.mag_dist_t] = 0.0
    state[s.head_ok] = 1.0 if ok_mag else 0.0
    state[s.head_elp] = 0.0
    state[s.head_fast] = 0.0
    state[s.mag_ok_t] = 0.0
    state[s.var] = c[_C.var_incl]
    state[s.var + 1] = c[_C.var_head] if ok_mag else math.pi * math.pi
    fa = K.quat_rotate(q0, acc)
    state[_L.free_acc] = fa[0]
    state[_L.free_acc + 1] = fa[1]
    state[_L.free_acc + 2] = fa[2] + c[_C.g]
    state[_L.ext_m_s2] = K.norm3((fa[0], fa[1], fa[2] + c[_C.g]))


@inline_kernel
def _advance(state, c, gyr, acc, mag, dt):
    """One sample (module docstring, steps 1–9); the attitude lands in the state's header."""
    s = _S
    an = K.vec3_ok(acc)
    mn = K.vec3_ok(mag)
    if state[K.S_INIT] == 0.0:
        if an > 0.0:
            _initialise(state, c, gyr, K.gyro_ok(gyr, 1.0), acc, an, mag, mn)
        if K.gyro_ok(gyr, 1.0):
            K.corrected_rates(state, gyr)
        return
    if not (dt > 0.0 and math.isfinite(dt)):
        return
    _refresh_dt(c, dt)
    state[s.age] += dt
    gok = K.gyro_ok(gyr, dt)
    # 1. gyro: q_G ← q_G ⊗ Exp((ω − b̂) Δt)
    qg = (state[s.q_g], state[s.q_g + 1], state[s.q_g + 2], state[s.q_g + 3])
    if gok:
        w = K.corrected_rates(state, gyr)
        qg = K.quat_integrate(qg, w, dt)
        for i in range(4):
            state[s.q_g + i] = qg[i]
        ar = c[_C.a_rho]
        state[s.w2_lp] = ar * state[s.w2_lp] + (1.0 - ar) * K.dot3(w, w)
    # 5. bias: random walk, rest detection, rest update
    for i in range(3):
        state[s.bias_p + 4 * i] += c[_C.bias_q] * dt
    if gok and an > 0.0:
        a = c[_C.a_rest]
        for i in range(3):
            state[s.rest_gyr + i] = a * state[s.rest_gyr + i] + (1.0 - a) * gyr[i]
            state[s.rest_acc + i] = a * state[s.rest_acc + i] + (1.0 - a) * acc[i]
        b = K.S_BIAS
        rg = (state[s.rest_gyr], state[s.rest_gyr + 1], state[s.rest_gyr + 2])
        ra = (state[s.rest_acc], state[s.rest_acc + 1], state[s.rest_acc + 2])
        dg = K.norm3((gyr[0] - rg[0], gyr[1] - rg[1], gyr[2] - rg[2]))
        dr = K.norm3((rg[0] - state[b], rg[1] - state[b + 1], rg[2] - state[b + 2]))
        da = K.norm3((acc[0] - ra[0], acc[1] - ra[1], acc[2] - ra[2]))
        if dg < c[_C.rest_gyr] and dr < c[_C.rest_gyr] and da < c[_C.rest_acc]:
            state[s.rest_t] += dt
        else:
            state[s.rest_t] = 0.0
        state[s.at_rest] = 1.0 if state[s.rest_t] >= c[_C.rest_time] else 0.0
    else:
        state[s.rest_t] = 0.0
        state[s.at_rest] = 0.0
    if state[s.at_rest] != 0.0:
        for i in range(3):
            h = (1.0 if i == 0 else 0.0, 1.0 if i == 1 else 0.0, 1.0 if i == 2 else 0.0)
            _bias_update(state, c, h, state[s.rest_gyr + i], c[_C.bias_r_rest], 0.0, 1.0 / dt)
    # 2.–4. accelerometer low-passed in I, observer on the result, inclination correction
    qinc = (state[s.q_inc], state[s.q_inc + 1], state[s.q_inc + 2], state[s.q_inc + 3])
    k_tilt = 0.0
    q6 = (1.0, 0.0, 0.0, 0.0)
    have_q6 = False  # q_6D = δ_inc ⊗ q_G, once per sample: step 5 needs it after the tilt correction, 6–7 after it
    if an > 0.0:
        a_i = K.quat_rotate(qg, acc)
        f00, f01, f10, f11 = c[_C.f00], c[_C.f01], c[_C.f10], c[_C.f11]
        for i in range(3):
            y, v = state[s.acc_lp + i], state[s.acc_lp_d + i]
            state[s.acc_lp + i] = f00 * y + f01 * v + (1.0 - f00) * a_i[i]
            state[s.acc_lp_d + i] = f10 * y + f11 * v - f10 * a_i[i]
        a_e = K.quat_rotate(qinc, (state[s.acc_lp], state[s.acc_lp + 1], state[s.acc_lp + 2]))
        na = K.norm3(a_e)
        if na > K.TINY and math.isfinite(na):
            g = c[_C.g]
            f = abs(na * na / (g * g) - 1.0)                                   # (5.3) on ā
            ext = K.norm3((a_e[0], a_e[1], a_e[2] + g))
            a1 = c[_C.a_obs]
            r = state[s.obs_r]
            if f > c[_C.delta]:
                r = max(a1 * r + c[_C.grow] * dt * ext / g, 1.0)              # (5.4)
                state[s.obs_dist] = 1.0
            else:
                r = 1.0 + a1 * (r - 1.0)                                       # (5.5)
                state[s.obs_dist] = 0.0
            state[s.obs_r] = r
            w_acc = 1.0 / r
            # c: the shortest rotation taking ā's direction u onto −e_z, axis u × (−e_z) = (−u_y, u_x, 0)
            ux, uy, uz = a_e[0] / na, a_e[1] / na, a_e[2] / na
            sn = math.sqrt(ux * ux + uy * uy)
            ang = K.atan2_small(sn, -uz)
            if sn > 1e-12:
                cx, cy = -uy / sn * ang, ux / sn * ang
            elif uz > 0.0:
                cx, cy = math.pi, 0.0                                          # upside down: any horizontal axis
            else:
                cx, cy = 0.0, 0.0
            cx *= w_acc
            cy *= w_acc
            qinc = K.quat_normalize(K.quat_mul(K.quat_exp((cx, cy, 0.0)), qinc))
            for i in range(4):
                state[s.q_inc + i] = qinc[i]
            ar = c[_C.a_rho]
            state[s.rho] = ar * state[s.rho] + (1.0 - ar) * cx / dt
            state[s.rho + 1] = ar * state[s.rho + 1] + (1.0 - ar) * cy / dt
            k_tilt = w_acc * dt / c[_C.tau_acc]
            # 5. bias in motion: ρ = −H (b − b̂) with H the rows north, east of R(q_6D) through the same
            #    low-passes as ρ (the Butterworth, then ρ's own), so a body that turns faster than
            #    τ is not read as a bias
            q6 = K.quat_mul(qinc, qg)
            have_q6 = True
            rows = _north_east_rows(q6)
            for i in range(6):
                y, v = state[s.h_lp + i], state[s.h_lp_d + i]
                state[s.h_lp + i] = f00 * y + f01 * v + (1.0 - f00) * rows[i]
                state[s.h_lp_d + i] = f10 * y + f11 * v - f10 * rows[i]
                state[s.h_eff + i] = ar * state[s.h_eff + i] + (1.0 - ar) * state[s.h_lp + i]
            if (state[s.at_rest] == 0.0 and state[s.obs_dist] == 0.0 and gok
                    and state[s.age] >= 3.0 * c[_C.tau_acc]):
                he0 = (state[s.h_eff], state[s.h_eff + 1], state[s.h_eff + 2])
                he1 = (state[s.h_eff + 3], state[s.h_eff + 4], state[s.h_eff + 5])
                b = K.S_BIAS
                bb = (state[b], state[b + 1], state[b + 2])
                z0 = K.dot3(he0, bb) - state[s.rho]
                z1 = K.dot3(he1, bb) - state[s.rho + 1]
                # noise: the bias's plausible change, the scale-factor error at the present rates, and the
                # sustained acceleration the low-pass still holds (its tilt ext/g spread over τ)
                ta = c[_C.tau_acc]
                r_m = (c[_C.bias_r_motion] + c[_C.gyro_scale2] * state[s.w2_lp]
                       + (ext / (g * ta)) ** 2)
                _bias_update(state, c, he0, z0, r_m, 4.0, ta / dt)
                _bias_update(state, c, he1, z1, r_m, 4.0, ta / dt)
    # 6.–7. magnetic disturbance test and heading
    if not have_q6:
        q6 = K.quat_mul(qinc, qg)
    k_head = 0.0
    if mn > 0.0:
        m_e = K.quat_rotate(q6, mag)
        he = math.sqrt(m_e[0] * m_e[0] + m_e[1] * m_e[1])
        dip = math.atan2(m_e[2], he)
        if state[s.mag_ref] == 0.0 or state[s.age] < 2.0 * c[_C.tau_acc]:
            # no reference yet, or the tilt still settling from a one-sample alignment (its dip is not yet
            # the field's): the field as it is now
            state[s.mag_ref] = 1.0
            state[s.mag_ref + 1] = mn
            state[s.mag_ref + 2] = dip
            state[s.mag_cand] = 0.0
            state[s.mag_cand + 1] = mn
            state[s.mag_cand + 2] = dip
            state[s.mag_ok_t] = max(state[s.mag_ok_t], c[_C.mag_min_ok])
        sn_, sd_, thr = c[_C.mag_sn], c[_C.mag_sd], c[_C.mag_chi2]
        kr = c[_C.k_ref]
        xn = (mn / state[s.mag_ref + 1] - 1.0) / sn_
        xd = (dip - state[s.mag_ref + 2]) / sd_
        chi2 = xn * xn + xd * xd
        undisturbed = chi2 <= thr
        yn = (mn / state[s.mag_cand + 1] - 1.0) / sn_
        yd = (dip - state[s.mag_cand + 2]) / sd_
        if yn * yn + yd * yd <= thr:
            state[s.mag_cand + 1] += kr * (mn - state[s.mag_cand + 1])
            state[s.mag_cand + 2] += kr * (dip - state[s.mag_cand + 2])
            if state[s.at_rest] == 0.0:
                state[s.mag_cand] += dt
        else:
            state[s.mag_cand] = 0.0
            state[s.mag_cand + 1] = mn
            state[s.mag_cand + 2] = dip
        if undisturbed:
            state[s.mag_ok_t] += dt
            state[s.mag_ref + 1] += kr * (mn - state[s.mag_ref + 1])
            state[s.mag_ref + 2] += kr * (dip - state[s.mag_ref + 2])
            state[s.mag_dist] = 0.0
            state[s.mag_dist_t] = 0.0
        else:
            state[s.mag_ok_t] = 0.0
            state[s.head_elp] = 0.0
            state[s.head_fast] = 0.0
            state[s.mag_dist_t] += dt
            if state[s.mag_cand] >= c[_C.mag_new] or state[s.mag_dist_t] >= c[_C.mag_max]:
                state[s.mag_ref + 1] = state[s.mag_cand + 1]                   # a new field accepted
                state[s.mag_ref + 2] = state[s.mag_cand + 2]
                state[s.mag_dist] = 0.0
                state[s.mag_dist_t] = 0.0
                state[s.mag_ok_t] = c[_C.mag_min_ok]
                state[s.resets] += 1.0
                undisturbed = True
            else:
                state[s.mag_dist] = 1.0
        # weight of this sample's heading correction: 1 in a field that passes the test (for mag_min_ok_s),
        # (χ²_thr/χ²)² beyond it (a redescending weight: a field just outside the test still corrects a little,
        # a strongly disturbed one not at all)
        w_mag = 0.0
        if undisturbed:
            if state[s.mag_ok_t] >= c[_C.mag_min_ok]:
                w_mag = 1.0
        elif state[s.head_ok] != 0.0:
            w_mag = (thr / chi2) ** 2
        if w_mag > 0.0 and he > 0.05 * mn:
            psi = state[s.psi_c]
            cp, sp = math.cos(psi), math.sin(psi)
            e = K.wrap_pi(K.atan2_small(sp * m_e[0] + cp * m_e[1], cp * m_e[0] - sp * m_e[1]) - c[_C.decl])
            if not undisturbed:
                k_head = w_mag * c[_C.k_mag]
                psi = K.wrap_pi(psi - k_head * e)
            elif state[s.head_ok] == 0.0:
                psi = K.wrap_pi(psi - e)                                      # first field: aligned at once
                state[s.head_ok] = 1.0
                state[s.head_elp] = 0.0
                state[s.var + 1] = c[_C.var_head]
                state[s.resets] += 1.0
            else:
                af = c[_C.a_fast]
                state[s.head_elp] = af * state[s.head_elp] + (1.0 - af) * e
                # on beyond heading_fast_rad, off below a quarter of it (hysteresis: the recovery finishes)
                lim = c[_C.fast_rad] * (0.25 if state[s.head_fast] != 0.0 else 1.0)
                fast = abs(state[s.head_elp]) > lim and state[s.mag_ok_t] >= c[_C.fast_wait]
                state[s.head_fast] = 1.0 if fast else 0.0
                k_head = c[_C.k_fast] if fast else c[_C.k_mag]
                psi = K.wrap_pi(psi - k_head * e)
            state[s.psi_c] = psi
    # output q = Rz(ψ_c) ⊗ δ_inc ⊗ q_G
    # with the tilt led over the low-pass's delay by the inclination correction's mean rate (step 3a)
    half = 0.5 * state[s.psi_c]
    w2 = state[s.w2_lp]
    lead = c[_C.tau_acc] * w2 / (w2 + c[_C.lead_wc2])
    q6o = K.quat_mul(K.quat_exp((lead * state[s.rho], lead * state[s.rho + 1], 0.0)), q6)
    q = K.quat_normalize(K.quat_mul((math.cos(half), 0.0, 0.0, math.sin(half)), q6o))
    K.set_state_quat(state, q)
    # 8. free acceleration
    if an > 0.0:
        fa = K.quat_rotate(q, acc)
        g = c[_C.g]
        state[_L.free_acc] = fa[0]
        state[_L.free_acc + 1] = fa[1]
        state[_L.free_acc + 2] = fa[2] + g
        state[_L.ext_m_s2] = K.norm3((fa[0], fa[1], fa[2] + g))
    else:
        for i in range(3):
            state[_L.free_acc + i] = math.nan
        state[_L.ext_m_s2] = math.nan
    # 9. error-model variances: the gyro adds, each correction pulls towards the measurement's variance
    pb = (state[s.bias_p] + state[s.bias_p + 4] + state[s.bias_p + 8]) / 3.0
    vt = state[s.var]
    vt += (c[_C.arw2] + 2.0 * math.sqrt(max(vt * pb, 0.0))) * dt
    state[s.var] = vt + min(k_tilt, 1.0) * (c[_C.var_incl] - vt)
    vh = state[s.var + 1]
    vh += (c[_C.arw2] + 2.0 * math.sqrt(max(vh * pb, 0.0))) * dt
    state[s.var + 1] = vh + k_head * (c[_C.var_head] - vh)


@uncounted_kernel
def _step(state, c, gyr, acc, mag, dt, out):
    _advance(state, c, (gyr[0], gyr[1], gyr[2]), (acc[0], acc[1], acc[2]), (mag[0], mag[1], mag[2]), dt)
    K.write_output(state, out)


@uncounted_kernel
def _batch(state, c, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _advance(state, c, (gyr[i, 0], gyr[i, 1], gyr[i, 2]), (acc[i, 0], acc[i, 1], acc[i, 2]),
                 (mag[i, 0], mag[i, 1], mag[i, 2]), dt[i])
        K.write_output_row(state, K.quat_to_euler(K.state_quat(state)), out, i)


@uncounted_kernel
def _batch_attitude(state, c, gyr, acc, mag, dt, out):
    """``_batch`` without the Euler angles (``K.euler_rows`` fills them): the ZYX angles are a fifth of the
    step's time here (three atan2), and need nothing of the filter's sequence, so ``acf-bridge replay`` computes
    them in its writing thread while this loop runs the next chunk."""
    for i in range(gyr.shape[0]):
        _advance(state, c, (gyr[i, 0], gyr[i, 1], gyr[i, 2]), (acc[i, 0], acc[i, 1], acc[i, 2]),
                 (mag[i, 0], mag[i, 1], mag[i, 2]), dt[i])
        K.write_attitude_row(state, out, i)


@uncounted_kernel
def _batch_free(state, c, gyr, acc, mag, dt, out, free):
    for i in range(gyr.shape[0]):
        _advance(state, c, (gyr[i, 0], gyr[i, 1], gyr[i, 2]), (acc[i, 0], acc[i, 1], acc[i, 2]),
                 (mag[i, 0], mag[i, 1], mag[i, 2]), dt[i])
        K.write_output_row(state, K.quat_to_euler(K.state_quat(state)), out, i)
        for j in range(3):
            free[i, j] = state[_L.free_acc + j]


class ACFPlus(Estimator):
    """The thesis's ACF with rest bias, quasi-inertial accelerometer low-pass, magnetic rejection and free
    acceleration (module docstring)."""

    name = "acf-plus"
    Params = ACFPlusParams
    STATE = STATE  # its slots marked ``diag`` are diagnostics() by name, as LAST's
    SCRATCH = LAST
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)
    attitude_kernel = staticmethod(_batch_attitude)

    def _coefficients(self, params: ACFPlusParams) -> np.ndarray:
        return coefficients(params)

    def reset(self) -> None:
        """Back to the state before the first sample; the reset counter goes on counting (one more)."""
        resets = self._state[STATE.resets]
        super().reset()
        self._state[STATE.resets] = resets + 1.0

    def _on_set_attitude(self, state: np.ndarray) -> None:
        # The forced attitude becomes the gyro frame's; the accelerometer history moves with it (re-expressed
        # from the old I frame to the new one), so the tilt and heading recover through the filters.
        s = _S
        q = K.state_quat(state)
        q_old = (state[s.q_g], state[s.q_g + 1], state[s.q_g + 2], state[s.q_g + 3])
        if state[s.obs_r] == 0.0:  # never aligned: the filters start from this attitude
            state[s.obs_r] = 1.0
            state[s.bias_p:s.bias_p + 9] = np.eye(3).reshape(-1) * self._params.bias_sd_init_rad_s ** 2
            state[s.var:s.var + 2] = (self._params.incl_sd_rad ** 2, self._params.head_sd_rad ** 2)
            g = self._params.gravity_m_s2
            state[s.acc_lp:s.acc_lp + 3] = (0.0, 0.0, -g)
            state[s.acc_lp_d:s.acc_lp_d + 3] = 0.0
            state[s.head_ok] = 1.0
        else:
            move = K.quat_mul(q, K.quat_conj(q_old))
            for slot in (s.acc_lp, s.acc_lp_d):
                state[slot:slot + 3] = K.quat_rotate(move, K.row3(state[slot:slot + 3]))
        state[s.q_g:s.q_g + 4] = q
        state[s.q_inc:s.q_inc + 4] = (1.0, 0.0, 0.0, 0.0)
        state[s.psi_c] = 0.0
        state[s.rho:s.rho + 2] = 0.0
        state[s.age] = 0.0  # the forced attitude's transient is not a bias (step 5)
        rows = np.concatenate([K.quat_rotate_inv(q, (1.0, 0.0, 0.0)), K.quat_rotate_inv(q, (0.0, 1.0, 0.0))])
        for slot in (s.h_lp, s.h_eff):
            state[slot:slot + 6] = rows
        state[s.h_lp_d:s.h_lp_d + 6] = 0.0
        state[s.resets] += 1.0

    def batch_free_acc(self, gyr_rad_s, acc_m_s2, mag, dt_s) -> tuple[AttitudeSeries, np.ndarray]:
        """``batch`` that also returns the free acceleration of every sample, (N, 3) NED m/s², gravity
        removed (NaN where the accelerometer sample was unusable)."""
        saved = self._batch
        free_rows: list[np.ndarray] = []

        def with_free(state, c, gyr, acc, mag_, dt, out):
            free = np.empty((gyr.shape[0], 3))
            _batch_free(state, c, gyr, acc, mag_, dt, out, free)
            free_rows.append(free)

        self._batch = with_free
        try:
            series = self.batch(gyr_rad_s, acc_m_s2, mag, dt_s)
        finally:
            self._batch = saved
        return series, (free_rows[0] if free_rows else np.empty((0, 3)))

    def _diagnostics(self, state: np.ndarray) -> dict:
        """The values computed from slots (the slots themselves: ``STATE``'s and ``LAST``'s marked ``diag``)."""
        s = _S
        p = state[s.bias_p:s.bias_p + 9]
        vt, vh = float(state[s.var]), float(state[s.var + 1])
        return {
            "gyro_bias_sd_rad_s": float(math.sqrt(max((p[0] + p[4] + p[8]) / 3.0, 0.0))),
            "attitude_var_rad2": (vt, vt, vh),
            "gimbal_branch": 0,  # no Euler branch to report: the attitude is a quaternion throughout
        }
