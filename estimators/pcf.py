"""Mahony's passive complementary filter (thesis (5.1)) with the bias integrator, in quaternion form.

(5.1) ``dR̂/dt = R̂ (Ω× + k_P π_a(R̃))`` with ``R̃ = R̂ᵀ R_y``, ``π_a(X) = (X − Xᵀ)/2``, and Mahony's bias
integrator ``db̂/dt = −k_I vex(π_a(R̃))``, where ``Ω = ω_y − b̂`` is the bias-corrected gyro and ``R_y`` the
attitude measured by accelerometer and magnetometer.

In quaternions: with ``q̃ = q̂* ⊗ q_y`` (the rotation from the estimate to the measurement, body frame),
``vex(π_a(R(q̃))) = sin(α) n = 2 q̃_w q̃_v`` (the same for ``q̃`` and ``−q̃``), so per sample

    q̂⁻ = q̂ ⊗ Exp((ω_y − b̂) Δt),   ω_mes = 2 q̃_w q̃_v with q̃ = q̂⁻* ⊗ q_y,
    q̂ ← q̂⁻ ⊗ Exp(k_P Δt ω_mes),    b̂ ← b̂ − k_I Δt ω_mes

(propagate, then compare with the measurement of the same instant: Lie splitting of (5.1)).

``q_y`` is built from gravity and the horizontal field (``_kernels.accmag_quat``): the same rotation as
(2.10), (2.11), (2.5), without their singularity at ±90° pitch. Without a usable field (6D) ``R_y`` keeps
the estimate's heading and corrects the tilt only, for which ``ω_mes = ĝ_meas × ĝ_est``; without a usable
accelerometer only the heading is corrected, from the field and the estimated tilt
(``_kernels.heading_error``, as its sine). ``k_P Δt`` is capped at 1 (a long interval never overshoots the measurement)
and the bias is bounded by ``gyro_bias_max_rad_s``. One deviation from Mahony: the integrator runs only
while ``|ω_mes|`` is below ``bias_windup_rad`` (where ω_mes is a small-error measurement); otherwise a large
initial error winds the bias up and its slow mode (time constant ≈ k_P/k_I) leaves a degree of error for
a minute.

``pcf_core`` is the whole update with a weight ``acc_weight`` ∈ [0, 1] on the accelerometer's share of the
correction, so that an adaptive filter (the ACF) can steer it; the heading keeps its correction from the
field when that weight is cut back.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from ._kernels import Layout, Slot, inline_kernel, kernel
from .base import Estimator, param

__all__ = ["PCF", "pcf_core"]

# The PCF's own state after the common header, and its coefficients (derived from Params).
PCF_STATE = Layout("pcf state", [
    Slot("heading_aligned", 1, "1.0 once the heading has been aligned from the magnetometer", diag="bool"),
    Slot("correction_rad", 1, "|ω_mes| of the last sample, rad", diag="float"),
    Slot("acc_used", 1, "1.0 if the last sample's accelerometer corrected the estimate", diag="bool"),
    Slot("mag_used", 1, "1.0 if the last sample's magnetometer corrected the estimate", diag="bool"),
], start=K.S_HEADER)
P_HEAD = PCF_STATE.heading_aligned
P_CORR = PCF_STATE.correction_rad
P_ACC = PCF_STATE.acc_used
P_MAG = PCF_STATE.mag_used
PCF_STATE_SIZE = PCF_STATE.end

PCF_COEFFS = Layout("pcf coefficients", [
    Slot("kp_1_s", 1, "k_P of (5.1), 1/s"),
    Slot("ki_1_s2", 1, "k_I of the bias integrator, 1/s²"),
    Slot("gyro_bias_max_rad_s", 1, "bound on each bias axis, rad/s"),
    Slot("bias_windup_rad", 1, "the integrator runs while |ω_mes| is below this, rad"),
    Slot("declination_rad", 1, "magnetic declination, rad"),
], kind="coefficients")
C_KP = PCF_COEFFS.kp_1_s
C_KI = PCF_COEFFS.ki_1_s2
C_BMAX = PCF_COEFFS.gyro_bias_max_rad_s
C_WINDUP = PCF_COEFFS.bias_windup_rad
C_DECL = PCF_COEFFS.declination_rad


@inline_kernel
def pcf_core(state, kp, ki, bias_max, windup_rad, declination_rad, acc_weight, gyr, acc, mag, dt):
    """One PCF sample on ``state`` (the header plus the four entries above). See the module docstring."""
    an = K.vec3_ok(acc)
    mn = K.vec3_ok(mag)
    gyr_ok = K.gyro_ok(gyr, 1.0)
    if state[K.S_INIT] == 0.0:
        # Initial alignment from this sample ((2.10), (2.11), (2.5)); the gyro sample covers the interval
        # before it and is not integrated.
        if K.align(state, acc, mag, declination_rad):
            state[P_HEAD] = 1.0 if mn > 0.0 else 0.0
        if gyr_ok:
            K.corrected_rates(state, gyr)
        return
    if not (dt > 0.0 and math.isfinite(dt)):
        if gyr_ok:
            K.corrected_rates(state, gyr)
        return
    q = K.state_quat(state)
    if gyr_ok:
        # Propagate over the interval this gyro sample covers, then correct against this sample's
        # measurement (correcting the previous attitude against it would lag by one sample).
        w = K.corrected_rates(state, gyr)  # Ω = ω_y − b̂
        q = K.quat_integrate(q, w, dt)
    m_unit = K.scale3(mag, 1.0 / mn) if mn > 0.0 else (0.0, 0.0, 0.0)
    if mn > 0.0 and state[P_HEAD] == 0.0:
        # The first usable field after a 6D alignment sets the heading at once instead of slewing to it.
        dpsi, ok = K.heading_error(q, m_unit, declination_rad)
        if ok:
            q = K.quat_mul((math.cos(0.5 * dpsi), 0.0, 0.0, math.sin(0.5 * dpsi)), q)
            state[P_HEAD] = 1.0
    corr = (0.0, 0.0, 0.0)
    acc_used = False
    mag_used = False
    w_acc = min(max(acc_weight, 0.0), 1.0)
    if an > 0.0 and w_acc > 0.0:
        g_meas = K.gravity_dir(acc, an)
        qy, ok_a, ok_m = K.accmag_quat_norms(acc, an, mag, mn, declination_rad)
        if ok_m:
            # (5.1): vex(π_a(R̂ᵀ R_y)) = 2 q̃_w q̃_v with q̃ = q̂* ⊗ q_y.
            qt = K.quat_mul(K.quat_conj(q), qy)
            corr = K.scale3((qt[1], qt[2], qt[3]), 2.0 * qt[0] * w_acc)
            mag_used = True
        else:
            # 6D: R_y with the estimate's heading; vex reduces to ĝ_meas × ĝ_est.
            g_est = K.quat_rotate_inv(q, (0.0, 0.0, 1.0))
            corr = K.scale3(K.cross3(g_meas, g_est), w_acc)
        acc_used = True
    if mn > 0.0 and (w_acc < 1.0 or not acc_used):
        # The heading's share that the accelerometer weight removed (all of it without an accelerometer),
        # from the field and the estimated tilt.
        sin_dpsi, ok = K.heading_error_sin(q, m_unit, declination_rad)
        if ok:
            up = K.quat_rotate_inv(q, (0.0, 0.0, 1.0))  # earth vertical in body components
            k = (1.0 - w_acc if acc_used else 1.0) * sin_dpsi
            corr = (corr[0] + k * up[0], corr[1] + k * up[1], corr[2] + k * up[2])
            mag_used = True
    # (5.1) correction k_P Δt ω_mes (capped at the whole error), and the bias integrator.
    q = K.quat_normalize(K.quat_mul(q, K.quat_exp(K.scale3(corr, min(kp * dt, 1.0)))))
    if gyr_ok:
        kb = ki * dt if K.norm3(corr) < windup_rad else 0.0  # anti-windup: see the module docstring
        for i in range(3):
            b = state[K.S_BIAS + i] - kb * corr[i]  # db̂/dt = −k_I vex(π_a(R̃))
            state[K.S_BIAS + i] = min(max(b, -bias_max), bias_max)
    K.set_state_quat(state, q)
    state[P_CORR] = K.norm3(corr)
    state[P_ACC] = 1.0 if acc_used else 0.0
    state[P_MAG] = 1.0 if mag_used else 0.0


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    pcf_core(state, coeffs[C_KP], coeffs[C_KI], coeffs[C_BMAX], coeffs[C_WINDUP], coeffs[C_DECL], 1.0,
             gyr, acc, mag, dt)
    K.write_output(state, out)


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])


class PCF(Estimator):
    """Mahony's passive complementary filter (5.1) with gyro-bias integrator."""

    name = "pcf"
    STATE = PCF_STATE
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    @dataclass(frozen=True)
    class Params:
        kp_1_s: float = param(1.0, "Proportional gain k_P of (5.1) in 1/s: the inverse time constant with "
                                   "which the attitude follows the accelerometer and magnetometer.", lo=0.0, hi=1e4)
        ki_1_s2: float = param(0.02, "Integral gain k_I of the bias integrator in 1/s² (0 disables the bias "
                                     "estimate).", lo=0.0, hi=1e4)
        gyro_bias_max_rad_s: float = param(0.2, "Bound on each axis of the gyro-bias estimate in rad/s.",
                                           lo=0.0, hi=10.0)
        bias_windup_rad: float = param(0.2, "The bias integrator runs only while the correction |ω_mes| "
                                            "is below this, in rad (anti-windup during large errors).",
                                       lo=0.0, hi=2.0)
        declination_rad: float = param(0.0, "Magnetic declination in rad (east positive), added to the "
                                            "magnetic heading (2.5).", lo=-math.pi, hi=math.pi)

    def _coefficients(self, p) -> np.ndarray:
        return PCF_COEFFS.pack(kp_1_s=p.kp_1_s, ki_1_s2=p.ki_1_s2, gyro_bias_max_rad_s=p.gyro_bias_max_rad_s,
                               bias_windup_rad=p.bias_windup_rad, declination_rad=p.declination_rad)

    def _on_set_attitude(self, state: np.ndarray) -> None:
        state[P_HEAD] = 1.0  # a forced attitude includes its heading
