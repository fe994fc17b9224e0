"""``acf-euler``: the adaptive complementary filter (5.3) as the thesis printed it, an Euler-angle chain.

The same blocks as ``acf`` (see its docstring for the observer and the adaptive PCF, which are shared code:
``acf.observer_step``, ``pcf.pcf_core``), but the compensated complementary filter of chapter 4 runs on
Euler angles, per angle, as in Figs. 4.1, 4.4 and 4.5 (``cf.chain_step``):

- A = the ZYX Euler angles of the adaptive observer's attitude ``q_P``, unwrapped. Fig. 4.4's switch: while
  |θ| ≥ ``switch_pitch_rad`` the roll comes from (2.16), i.e. from the observer's gravity direction and the
  measured field, on the branch nearest the previous output roll (without a usable field the previous
  output roll is held), and the yaw is the one consistent with that roll,
  ``ψ = atan2(−c_x, c_y)`` with ``c = R(q_P)·Rx(−φ)·e_y`` (defined even at exactly ±90°);
- G = the Euler angles integrated by (2.17) (corrected) and (2.18) from the PCF's bias-corrected gyro, with
  |cos θ| floored at ``cos_pitch_min`` (bounded tan θ and 1/cos θ);
- O' = F_low·A + F_high·G with ``F_low = C'·G_L``, ``F_high = C'·G_H`` (4.1)–(4.7), (6.1), C' designed for the
  PCF-fed paths as in ``acf`` (``ACF.design``: the compensator inverts the path it is fed).

It reproduces the thesis's design and inherits the kinematic singularity of (2.17) at ±90° pitch (expected;
system.md's implementers' notes): use ``acf`` when the vehicle can flip. Within ±45° of pitch both
realisations are the same linear filters and agree closely (tests/estimators/test_acf.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .acf import (C_BMAX, C_DECL, C_DTTOL, C_MAXHEAD, C_KI, C_KP, C_SWITCH, C_WINDUP, S_BRANCH, S_DIST, S_EXT,
                  C_A1, S_PCF, S_R, S_REINIT, ACF, ACF_COEFFS, ACFParams, observer_step)
from .cf import CH_BANK, CH_O, DesignedEstimator, chain_reinit, chain_reset, chain_step, euler_chain_bank
from .base import param
from .design import THESIS_HIGHPASS_CORNER_RAD_S, THESIS_LOWPASS_CORNER_RAD_S
from .pcf import P_HEAD, PCF_STATE_SIZE, pcf_core

kernel = K.kernel

__all__ = ["ACFEuler", "ACFEulerParams"]

@dataclass(frozen=True)
class ACFEulerParams(ACFParams):
    """As ``acf``'s, but with the thesis's corner frequencies by default (this realisation reproduces it)."""

    highpass_corner_rad_s: float = param(THESIS_HIGHPASS_CORNER_RAD_S, "Corner of the high-pass G_H (4.2), "
                                         "rad/s (the thesis's).", lo=0.001, hi=100.0)
    lowpass_corner_mag_rad_s: float = param(THESIS_LOWPASS_CORNER_RAD_S, "Corner of the heading low-pass G_LM "
                                            "(4.4), rad/s (the thesis's).", lo=0.001, hi=100.0)


C_COSMIN = ACF_COEFFS.end  # after acf's coefficients (their derived α₁ included)
C_BANK = C_COSMIN + 1
S_CHAIN = S_PCF + PCF_STATE_SIZE


@kernel
def low_frequency_angles(q, mag, prev_roll, switch_pitch_rad):
    """A from the observer's attitude ``q``: its Euler angles, with Fig. 4.4's (2.16) roll near ±90° pitch.
    Returns ``(roll, pitch, yaw, branch)``, branch ±1 when switched."""
    roll, pitch, yaw = K.quat_to_euler(q)
    if abs(pitch) < switch_pitch_rad:
        return roll, pitch, yaw, 0
    g = K.quat_rotate_inv(q, (0.0, 0.0, 1.0))        # the observer's gravity direction, body frame
    mn = K.vec3_ok(mag)
    ok = False
    if mn > 0.0:
        roll, ok = K.roll_from_gravity_and_field(g, K.scale3(mag, 1.0 / mn), K.wrap_pi(prev_roll))  # (2.16)
    if not ok:
        roll = K.wrap_pi(prev_roll)
    c = K.quat_rotate(q, (0.0, math.cos(roll), -math.sin(roll)))  # R·Rx(−φ)·e_y = Rz(ψ)·e_y
    yaw = math.atan2(-c[0], c[1])
    return roll, pitch, yaw, 1 if pitch > 0.0 else -1


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    if not (dt > 0.0 and math.isfinite(dt)):
        K.write_output(state, out)
        return
    pcf = state[S_PCF:S_PCF + PCF_STATE_SIZE]
    was_init = pcf[K.S_INIT] != 0.0
    weight = observer_step(state, pcf, coeffs, acc, dt, S_R, S_DIST, S_EXT, C_A1)
    pcf_core(pcf, coeffs[C_KP], coeffs[C_KI], coeffs[C_BMAX], coeffs[C_WINDUP], coeffs[C_DECL], weight,
             gyr, acc, mag, dt)
    if pcf[K.S_INIT] == 0.0:
        K.write_output(state, out)
        return
    for i in range(3):
        state[K.S_BIAS + i] = pcf[K.S_BIAS + i]
    q_low = K.state_quat(pcf)
    if not was_init or state[K.S_INIT] == 0.0:
        roll, pitch, yaw, branch = low_frequency_angles(q_low, mag, K.quat_to_euler(q_low)[0], coeffs[C_SWITCH])
        chain_reset(state, coeffs, S_CHAIN, C_BANK, roll, pitch, yaw)
        state[K.S_INIT] = 1.0
        state[S_BRANCH] = branch
        o = (roll, pitch, yaw)
    else:
        if state[S_REINIT] != 0.0:
            chain_reinit(state, coeffs, S_CHAIN, C_BANK)
        roll, pitch, yaw, branch = low_frequency_angles(q_low, mag, state[S_CHAIN + CH_O], coeffs[C_SWITCH])
        state[S_BRANCH] = branch
        ok = K.gyro_ok(gyr, dt)
        w = K.corrected_rates(state, gyr) if ok else (0.0, 0.0, 0.0)  # ω − b̂ with the PCF's b̂
        o = chain_step(state, coeffs, S_CHAIN, C_BANK, (roll, pitch, yaw), True, True, w, dt,
                       coeffs[C_COSMIN], coeffs[C_DTTOL])
    state[S_REINIT] = 0.0
    K.set_state_quat(state, K.euler_to_quat(o[0], o[1], o[2]))
    K.write_output(state, out)


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])


class ACFEuler(DesignedEstimator):
    """The ACF as the thesis's Euler-angle chain (to reproduce it); ``acf`` is the singularity-free default."""

    name = "acf-euler"
    Params = ACFEulerParams
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    def _coefficients(self, p) -> np.ndarray:
        self._bank_cache = euler_chain_bank(ACF.design(p))  # C' for the PCF-fed path, as acf
        head = ACF._head_coefficients(p) + [p.cos_pitch_min]
        assert len(head) == C_BANK
        return np.concatenate([head, self._bank_cache.coeff_block()])

    def _state_size(self) -> int:
        return S_CHAIN + CH_BANK + self._bank_cache.state_size()

    def _initial_state(self) -> np.ndarray:
        s = super()._initial_state()
        s[S_PCF + K.S_Q] = 1.0
        s[S_R] = 1.0
        return s

    def pcf_params(self):
        return ACF.pcf_params(self)

    def _on_set_attitude(self, state) -> None:
        q = (state[0], state[1], state[2], state[3])
        state[S_PCF:S_PCF + 4] = q
        state[S_PCF + K.S_INIT] = 1.0
        state[S_PCF + P_HEAD] = 1.0
        e = K.quat_to_euler(q)
        chain_reset(state, self._coeffs, S_CHAIN, C_BANK, e[0], e[1], e[2])

    def _diagnostics(self, state) -> dict:
        return {"observer_disturbed": bool(state[S_DIST]), "external_acceleration": float(state[S_EXT]),
                "accelerometer_weight": float(1.0 / state[S_R]), "gimbal_branch": int(state[S_BRANCH]),
                "pcf_quat_wxyz": tuple(float(v) for v in state[S_PCF:S_PCF + 4])}
