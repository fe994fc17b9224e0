"""``cf``: the compensated complementary filter of chapter 4 alone, as an Euler-angle chain (Figs. 4.1, 4.4, 4.5).

Per angle (roll and pitch on the attitude path, yaw on the heading path)::

    A  = the low-frequency angle: (2.10), (2.11) from gravity, (2.5) from the field, and near ±90° pitch
         (|θ| ≥ switch) the roll of (2.16) from gravity and field (Fig. 4.4's switch), on the branch nearest
         the filter's previous roll; unwrapped (roll and yaw) so that a linear filter never sees the ±180° seam
    G  = the gyro-integrated angle: (2.17) corrected, integrated by (2.18) (trapezoidal form), unwrapped; the
         Euler-rate Jacobian is evaluated at the filter's previous *output* roll and pitch (the best attitude at hand; G's
         own drifting angles would mis-rotate the rates) and |cos θ| is floored (bounded tan θ and 1/cos θ)
    O' = C'·(G_L·A + G_H·G) = F_low·A + F_high·G        (4.1)–(4.7), (6.1); filters from estimators.design

``F_low = C'·G_L`` and ``F_high = C'·G_H`` are run as two state-space filters (Tustin, estimators.filters),
started at the first sample's steady state (output = A at start, no transient) and rediscretised when dt
changes. There is no bias estimator here: G_H's double zero at s = 0 rejects the ramp a constant gyro bias
puts into G. Without a valid field (6D), or for an invalid accelerometer sample, the missing A is replaced
by the previous output moved by the sample's gyro increment: with ideal models ``F_low + F_high = 1`` so O'
then follows the gyro alone.

The chain (``chain_reset``, ``chain_step``) is shared with ``acf-euler``, which feeds it the adaptive
observer's attitude as A instead of the raw sensor angles.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as K
from .base import Estimator, param
from .design import THESIS_HIGHPASS_CORNER_RAD_S, THESIS_LOWPASS_CORNER_RAD_S, Design, design_from_params
from .filters import DT_REL_TOL, FilterBank, bank_ensure_dt, bank_reset, bank_step, unwrap_to

log = logging.getLogger(__name__)
kernel = K.kernel

# --- the Euler chain's state block (relative to its offset ``so``) ---------------------------------------
CH_G = 0        # 3: integrated Euler angles G (2.18), unwrapped
CH_A = 3        # 3: last low-frequency angles A, unwrapped
CH_O = 6        # 3: last output O', unwrapped
CH_BANK = 9     # the filter bank: [F_low roll, F_low pitch, F_low yaw, F_high roll, F_high pitch, F_high yaw]


def euler_chain_bank(design: Design) -> FilterBank:
    att, head = design.chain_filters()
    return FilterBank([att.f_low, att.f_low, head.f_low, att.f_high, att.f_high, head.f_high])


@kernel
def chain_reset(state, coeffs, so, co, a0, a1, a2):
    """Start the chain at the steady state of the angles ``a`` (unwrapped; output O' = a)."""
    state[so + CH_G] = a0
    state[so + CH_G + 1] = a1
    state[so + CH_G + 2] = a2
    state[so + CH_A] = a0
    state[so + CH_A + 1] = a1
    state[so + CH_A + 2] = a2
    state[so + CH_O] = a0
    state[so + CH_O + 1] = a1
    state[so + CH_O + 2] = a2
    chain_reinit(state, coeffs, so, co)


@kernel
def chain_reinit(state, coeffs, so, co):
    """Restart the filters (after a change of design) so that the output stays at its last value:
    F_low at the steady state of A ≡ O' and F_high at that of the current G (its DC gain is 0)."""
    sb = so + CH_BANK
    for i in range(3):
        state[so + CH_A + i] = state[so + CH_O + i]
        state[sb + i] = state[so + CH_O + i]          # the bank's inputs at sb + i
        state[sb + 3 + i] = state[so + CH_G + i]
    bank_reset(state, sb, coeffs, co)


@kernel
def chain_step(state, coeffs, so, co, a, ok_att, ok_head, w, dt, cos_pitch_min, dt_rel_tol):
    """One sample of the chain: A = ``a`` (wrapped angles; ignored where not ok), body rates ``w`` (None-free
    3-tuple, already bias-corrected or raw), interval ``dt`` > 0. Returns the unwrapped output (roll, pitch, yaw)."""
    sb = so + CH_BANK
    bank_ensure_dt(state, sb, coeffs, co, dt, dt_rel_tol)
    o_roll, o_pitch = state[so + CH_O], state[so + CH_O + 1]
    # (2.17), (2.18): G integrated with the Jacobian at the previous output, |cos θ| floored.
    # (2.18) in its trapezoidal (Heun) form: the printed forward-Euler step leaves an O(ω²Δt) drift (0.16° in
    # 40 s of ±40° motion at 100 Hz) that the high-pass removes only at its corner; the average of the rates
    # at the start and at the predicted end of the interval is second order.
    r1 = K.euler_rates(w[0], w[1], w[2], o_roll, o_pitch, cos_pitch_min)
    r2 = K.euler_rates(w[0], w[1], w[2], o_roll + r1[0] * dt, o_pitch + r1[1] * dt, cos_pitch_min)
    g = (state[so + CH_G] + 0.5 * (r1[0] + r2[0]) * dt, state[so + CH_G + 1] + 0.5 * (r1[1] + r2[1]) * dt,
         state[so + CH_G + 2] + 0.5 * (r1[2] + r2[2]) * dt)
    # A unwrapped against its previous value; a missing A is replaced by the previous output moved by this
    # sample's gyro increment (then, with ideal models, the output follows the gyro exactly; the previous
    # output alone would close a loop with a one-sample delay that rejects slow motion).
    # Roll and yaw are unwrapped against the previous *output* (not the previous A): near ±90° pitch the
    # individual angles of A are ill-conditioned and jump, and unwrapping A against itself would let it slip
    # by 2π against the filter's state; against O' it stays within π of the estimate.
    if ok_att:
        a_roll = unwrap_to(o_roll, a[0])
        a_pitch = a[1]
    else:
        a_roll = o_roll + g[0] - state[so + CH_G]
        a_pitch = o_pitch + g[1] - state[so + CH_G + 1]
    if ok_head:
        a_yaw = unwrap_to(state[so + CH_O + 2], a[2])
    else:
        a_yaw = state[so + CH_O + 2] + g[2] - state[so + CH_G + 2]
    state[so + CH_A] = a_roll
    state[so + CH_A + 1] = a_pitch
    state[so + CH_A + 2] = a_yaw
    state[sb] = a_roll
    state[sb + 1] = a_pitch
    state[sb + 2] = a_yaw
    for i in range(3):
        state[so + CH_G + i] = g[i]
        state[sb + 3 + i] = g[i]
    bank_step(state, sb, coeffs, co)  # O' = F_low·A + F_high·G (outputs at sb + K + i, K = 6)
    for i in range(3):
        state[so + CH_O + i] = state[sb + 6 + i] + state[sb + 9 + i]
    return state[so + CH_O], state[so + CH_O + 1], state[so + CH_O + 2]


class DesignedEstimator(Estimator):
    """Shared plumbing of the estimators that carry a filter bank from estimators.design (cf, acf, acf-euler):
    the state size follows the design's filter order, and a parameter change that alters the design
    restarts the filters without a jump in the output (the kernel sees ``S_REINIT``)."""

    S_REINIT: int = K.S_HEADER       # state flag: restart the filters at the next step
    FIXED_STATE: int = 1              # entries of the subclass's own state before the bank block(s)

    def _state_size(self) -> int:
        raise NotImplementedError

    def _initial_state(self) -> np.ndarray:
        s = np.zeros(self._state_size())
        s[K.S_Q] = 1.0
        return s

    def set_param(self, name, value) -> None:
        size = self._state_size()
        super().set_param(name, value)
        if self._state_size() != size:
            log.info("%s: %s changed the filter order; restarting (re-aligns at the next sample)",
                     type(self).__name__, name)
            self.reset()
        else:
            self._state[self.S_REINIT] = 1.0


@dataclass(frozen=True)
class CFParams:
    sensor_models: str = param("ideal", "Sensor models of chapter 3: 'ideal', 'thesis-mti', or the path of a "
                               "sensor-models file (.toml/.json, see estimators.design).")
    lowpass_corner_rad_s: float = param(THESIS_LOWPASS_CORNER_RAD_S, "Corner of the attitude low-pass G_LA "
                                        "(4.1), rad/s.", lo=0.01, hi=100.0)
    lowpass_corner_mag_rad_s: float = param(THESIS_LOWPASS_CORNER_RAD_S, "Corner of the heading low-pass G_LM "
                                            "(4.4), rad/s.", lo=0.01, hi=100.0)
    highpass_corner_rad_s: float = param(THESIS_HIGHPASS_CORNER_RAD_S, "Corner of the high-pass G_H (4.2), "
                                         "rad/s.", lo=0.001, hi=100.0)
    declination_rad: float = param(0.0, "Magnetic declination added to the magnetometer heading (2.5), rad, "
                                   "east positive.", lo=-math.pi, hi=math.pi)
    switch_pitch_rad: float = param(math.radians(80.0), "|pitch| above which roll comes from gravity and field "
                                    "(2.16) instead of gravity alone (2.11) (Fig. 4.4), rad.", lo=0.1,
                                    hi=math.pi / 2)
    cos_pitch_min: float = param(0.02, "Floor of |cos θ| (dimensionless) in the Euler-rate kinematics (2.17): bounds tan θ and "
                                 "1/cos θ near ±90° pitch.", lo=1e-4, hi=0.5)
    inclination_tau_s: float = param(10.0, "Time constant in s of the running estimate of the field's inclination "
                                           "that (2.16) uses (as accmag's).", lo=0.0, hi=1e6, lo_open=True)


# coefficient layout
C_DECL, C_SWITCH, C_COSMIN, C_DTTOL, C_TAU, C_BANK = 0, 1, 2, 3, 4, 5
# state layout after the header: reinit flag, gimbal branch, inclination estimate, then the chain block
S_REINIT = K.S_HEADER
S_BRANCH = K.S_HEADER + 1
S_SINC = K.S_HEADER + 2        # running sin(field inclination) for (2.16) (K.track_inclination)
S_SINC_OK = K.S_HEADER + 3
S_CHAIN = K.S_HEADER + 4


@kernel
def _step(state, coeffs, gyr, acc, mag, dt, out):
    if not (dt > 0.0 and math.isfinite(dt)):
        K.write_output(state, out)  # no interval: nothing can be propagated or filtered
        return
    so, co = S_CHAIN, C_BANK
    if state[K.S_INIT] != 0.0:
        roll_ref = K.wrap_pi(state[so + CH_O])
    else:
        roll_ref = 0.0
    sin_incl = state[S_SINC] if state[S_SINC_OK] != 0.0 else math.nan
    roll, pitch, yaw, branch, ok_acc, ok_mag = K.accmag_euler(acc, mag, coeffs[C_DECL], coeffs[C_SWITCH],
                                                              roll_ref, state[K.S_INIT] != 0.0, sin_incl)
    if ok_acc:
        K.track_inclination(state, S_SINC, S_SINC_OK, acc, mag, pitch, coeffs[C_SWITCH], dt, coeffs[C_TAU])
    if state[K.S_INIT] == 0.0:
        if not ok_acc:
            K.write_output(state, out)
            return
        chain_reset(state, coeffs, so, co, roll, pitch, yaw)
        state[K.S_INIT] = 1.0
    elif state[S_REINIT] != 0.0:
        chain_reinit(state, coeffs, so, co)
    state[S_REINIT] = 0.0
    if K.gyro_ok(gyr, dt):
        w = K.corrected_rates(state, gyr)  # no bias estimate in cf: the raw rates (b̂ = 0)
    else:
        w = (0.0, 0.0, 0.0)  # a bad gyro sample: no propagation (rates held for the output)
    o = chain_step(state, coeffs, so, co, (roll, pitch, yaw), ok_acc, ok_mag, w, dt, coeffs[C_COSMIN],
                   coeffs[C_DTTOL])
    state[S_BRANCH] = (1.0 if pitch > 0.0 else -1.0) if (branch != 0 and ok_acc) else 0.0
    K.set_state_quat(state, K.euler_to_quat(o[0], o[1], o[2]))
    K.write_output(state, out)


@kernel
def _batch(state, coeffs, gyr, acc, mag, dt, out):
    for i in range(gyr.shape[0]):
        _step(state, coeffs, gyr[i], acc[i], mag[i], dt[i], out[i])


class CF(DesignedEstimator):
    """The compensated complementary filter alone (chapter 4), as the Euler chain of Figs. 4.1, 4.4, 4.5."""

    name = "cf"
    Params = CFParams
    step_kernel = staticmethod(_step)
    batch_kernel = staticmethod(_batch)

    def _bank(self, p) -> FilterBank:
        return euler_chain_bank(design_from_params(p.sensor_models, p.lowpass_corner_rad_s,
                                                   p.lowpass_corner_mag_rad_s, p.highpass_corner_rad_s))

    def _coefficients(self, p) -> np.ndarray:
        self._bank_cache = self._bank(p)
        return np.concatenate([[p.declination_rad, p.switch_pitch_rad, p.cos_pitch_min, DT_REL_TOL,
                                p.inclination_tau_s],
                               self._bank_cache.coeff_block()])

    def _state_size(self) -> int:
        return S_CHAIN + CH_BANK + self._bank_cache.state_size()

    def _on_set_attitude(self, state) -> None:
        e = K.quat_to_euler((state[0], state[1], state[2], state[3]))
        chain_reset(state, self._coeffs, S_CHAIN, C_BANK, e[0], e[1], e[2])

    def _diagnostics(self, state) -> dict:
        return {"gimbal_branch": int(state[S_BRANCH]), "observer_disturbed": False,
                "external_acceleration": 0.0}
