"""Reference of ``acf``: the thesis's adaptive complementary filter (section 5.3) in error form, plain numpy.

Per sample, the blocks of ``estimators.acf``'s docstring, in their order:

1. Observer, Suh's test (5.3)–(5.5), made rate-independent with ``α₁ = exp(−Δt/τ)``:
   ``f = |‖a‖²/g² − 1|``; while ``f > δ``: ``r ← max(α₁ r + α₂ Δt ε, 1)`` with ``ε = ‖a + R̂_Pᵀ g e_z‖ / g``
   (5.4), else ``r ← 1 + α₁ (r − 1)`` (5.5). The PCF's attitude before this sample gives the expected gravity.
2. Adaptive state estimator: the PCF (5.1) with the accelerometer's share weighted by ``1/r``
   (``reference.pcf.step``); its attitude ``R_P`` is the low-frequency attitude A.
3. Compensated filter in error form, chapter 4: ``R_G ← R_G exp([(ω − b̂) Δt]×)``, the error
   ``e = Log(R_P R_Gᵀ)`` (earth frame) filtered per axis by ``F_AG = C'_AG G_LA`` (north, east) and
   ``F_MG = C_MG G_LM`` (down) — and ``H`` on ``ω_e = R_G (ω − b̂)`` for non-ideal models — output
   ``R = exp([F e + H ω_e]×) R_G``. Large errors: the part of ``e`` beyond ``max_tilt_error_rad`` (north, east)
   or ``max_heading_error_rad`` (down) is taken at once by ``R_G``.
4. Re-anchoring: ``R_G ← R`` and the F filters' whole input history shifted by ``−v`` (their output drops by ``v``).

The filters are the design's transfer functions (estimators.design, with the PCF's k_P, k_I in the path they
invert: ``Design.path_models``) in the design's own controllable-form realisation,
discretised by the trapezoidal rule (``design.discretise``) for the interval of the first sample and again
whenever an interval differs from the one in use by more than ``DT_REL_TOL`` (relative), their continuous state
carried over; they start at rest (``e = 0``) when the PCF aligns.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimators.design import design_from_params, discretise, realise
from estimators.filters import DT_REL_TOL

from . import pcf as ref_pcf
from ._so3 import Series, dt_usable, exp_so3, gyro_usable, log_so3, orthonormalise, run_steps, usable

E_Z = np.array([0.0, 0.0, 1.0])


class Filters:
    """K single-input single-output filters ``ẋ = A x + B u, y = C x + D u``, stepped by the trapezoidal rule."""

    def __init__(self, tfs):
        self.parts = [realise(tf) for tf in tfs]
        self.x = [np.zeros(a.shape[0]) for a, _, _, _ in self.parts]
        self.u_prev = np.zeros(len(tfs))
        self.dt = 0.0
        self.steps = [None] * len(tfs)

    def ensure_dt(self, dt: float) -> None:
        if abs(dt - self.dt) > DT_REL_TOL * self.dt:
            self.steps = [discretise(a, b, dt) if a.shape[0] else None for a, b, _, _ in self.parts]
            self.dt = dt

    def step(self, u: np.ndarray) -> np.ndarray:
        """``x⁺ = Φ x + Γ (u_prev + u)``, ``y = C x⁺ + D u``."""
        y = np.empty(len(self.parts))
        for i, ((_, _, c, d), st) in enumerate(zip(self.parts, self.steps)):
            if st is not None:
                phi, gam = st
                self.x[i] = phi @ self.x[i] + gam * (self.u_prev[i] + u[i])
            y[i] = (c @ self.x[i] if st is not None else 0.0) + d * u[i]
        self.u_prev = u.copy()
        return y

    def shift(self, du: np.ndarray) -> None:
        """Add ``du`` to each filter's whole input history: its steady state moves by ``−A⁻¹B du``."""
        for i, (a, b, _, _) in enumerate(self.parts):
            if a.shape[0]:
                self.x[i] = self.x[i] - np.linalg.solve(a, b) * du[i]
        self.u_prev = self.u_prev + du


@dataclass
class State:
    pcf: ref_pcf.State = field(default_factory=ref_pcf.State)
    r_g: np.ndarray = field(default_factory=lambda: np.eye(3))   # gyro-propagated reference attitude R_G
    r: np.ndarray = field(default_factory=lambda: np.eye(3))     # the output attitude
    ratio: float = 1.0                                             # the observer's noise ratio r ≥ 1
    rates_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    initialised: bool = False
    filters: Filters | None = None


def _filters(p) -> Filters:
    # C' = D/P for the path this filter runs: A and G come from the PCF with gains k_P, k_I (issue 9)
    att, head = design_from_params(p.sensor_models, p.lowpass_corner_rad_s, p.lowpass_corner_mag_rad_s,
                                   p.highpass_corner_rad_s, observer_kp_1_s=p.kp_1_s,
                                   observer_ki_1_s2=p.ki_1_s2).chain_filters()
    tfs = [att.f_low, att.f_low, head.f_low]
    if att.h_rate is not None or head.h_rate is not None:
        tfs += [att.h_rate, att.h_rate, head.h_rate]
    return Filters(tfs)


def observer_weight(s: State, p, acc: np.ndarray, dt: float) -> float:
    """(5.3)–(5.5): the accelerometer's weight ``1/r``."""
    an = usable(acc)
    if an > 0.0 and s.pcf.initialised:
        g = p.gravity_m_s2
        f = abs(an * an / (g * g) - 1.0)                                  # (5.3)
        eps = np.linalg.norm(acc + s.pcf.r.T @ (g * E_Z)) / g
        a1 = math.exp(-dt / p.observer_decay_s)
        if f > p.acc_norm_threshold:
            s.ratio = max(a1 * s.ratio + p.observer_growth_1_s * dt * eps, 1.0)   # (5.4)
        else:
            s.ratio = 1.0 + a1 * (s.ratio - 1.0)                          # (5.5), towards nominal
    return 1.0 / s.ratio


def step(s: State, p, gyr, acc, mag, dt: float) -> None:
    if not dt_usable(dt):
        return                                                            # no interval: nothing happens
    was_init = s.pcf.initialised
    ref_pcf.step(s.pcf, p, gyr, acc, mag, dt, acc_weight=observer_weight(s, p, acc, dt))
    if not s.pcf.initialised:
        return
    if not was_init or not s.initialised:                                # start: R_G = R = R_P, filters at rest
        s.r_g, s.r, s.initialised = s.pcf.r, s.pcf.r, True
        s.filters = _filters(p)
        return
    gyr_ok = gyro_usable(gyr)
    if gyr_ok:
        s.rates_rad_s = gyr - s.pcf.bias_rad_s                            # ω − b̂, the PCF's new b̂
    w = s.rates_rad_s if gyr_ok else np.zeros(3)
    s.filters.ensure_dt(dt)
    r_g = s.r_g @ exp_so3(w * dt) if gyr_ok else s.r_g                   # G
    e = log_so3(s.pcf.r @ r_g.T)                                          # e = Log(R_P R_Gᵀ), earth frame
    tilt, head = math.hypot(e[0], e[1]), abs(e[2])
    if tilt > p.max_tilt_error_rad or head > p.max_heading_error_rad:    # beyond the small-error regime
        kt = 1.0 - p.max_tilt_error_rad / tilt if tilt > p.max_tilt_error_rad else 0.0
        kh = 1.0 - p.max_heading_error_rad / head if head > p.max_heading_error_rad else 0.0
        r_g = exp_so3(np.array([kt * e[0], kt * e[1], kh * e[2]])) @ r_g
        e = log_so3(s.pcf.r @ r_g.T)
    k = len(s.filters.parts)
    u = np.concatenate([e, r_g @ w]) if k == 6 else e                    # H's input: ω_e = R_G (ω − b̂)
    y = s.filters.step(u)
    v = y[0:3] + y[3:6] if k == 6 else y                                 # F e (+ H ω_e)
    s.r = orthonormalise(exp_so3(v) @ r_g)
    s.filters.shift(np.concatenate([-v, np.zeros(k - 3)]))               # re-anchor: R_G ← R, history − v
    s.r_g = s.r


def run(p, gyr_rad_s, acc_m_s2, mag, dt_s) -> Series:
    """The ACF over N samples (FRD body frame; ``mag`` None: 6D; ``dt_s`` a float or (N,))."""
    return run_steps(State(), step, lambda s: (s.r, s.rates_rad_s, s.pcf.bias_rad_s),
                     p, gyr_rad_s, acc_m_s2, mag, dt_s)
