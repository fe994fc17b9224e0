"""Discrete linear filters with persistent state, as numba kernels (the chapter-4 filters at run time).

A :class:`FilterBank` holds K single-input single-output filters (transfer functions from
:mod:`estimators.design`), each realised in continuous state space ``ẋ = A x + B u, y = C x + D u`` and padded to
a common state size N. At run time the kernel steps every filter with the trapezoidal rule (Tustin)

    (I − ½T·A) x⁺ = (I + ½T·A) x + ½T·B (u + u⁺),     y⁺ = C x⁺ + D u⁺,

i.e. ``x⁺ = Φ x + Γ (u + u⁺)``. The state is the continuous state, so:

- **the real sample interval is honoured**: ``Φ, Γ`` are computed for the interval in use and recomputed
  (``bank_set_dt``: a Gauss-Jordan solve of an N×N system per filter, N ≤ 13, a few µs) whenever a sample's
  ``dt`` differs from it by more than a relative tolerance; the state carries over unchanged. With the default
  tolerance 1e-3 the corner frequencies are off by at most 0.1 % between rediscretisations, and a steady-rate
  stream (BROAD, an MTi at a fixed rate) rediscretises once. A per-sample closed-form discretisation would cost
  the solve on every sample for no measurable gain (see estimators.design for the Tustin error budget);
- **start at steady state**: for a constant input u₀ the steady state ``x = −A⁻¹B·u₀`` is independent of T;
  ``bank_reset`` starts every filter there (its output is then DC-gain·u₀ with no start-up transient; the
  compensator poles near −0.167 ± 0.166j rad/s would otherwise ring for ~20 s);
- **re-anchoring**: ``bank_shift`` adds a constant Δu to a filter's whole input history (state += −A⁻¹B·Δu),
  which by superposition shifts its output by DC-gain·Δu exactly. The error-form ACF uses it to move its
  reference attitude without a transient.

Angles must be filtered unwrapped (a linear filter across the ±180° seam is wrong): :func:`unwrap_to` keeps
an angle continuous with the previous one.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ._kernels import kernel
from .design import TF, realise

DT_REL_TOL = 1e-3  # relative change of dt that triggers a rediscretisation


class FilterBank:
    """K SISO filters padded to a common state size; the coefficient and state arrays the kernels use.

    ``tfs`` may contain ``None`` for "the zero filter" (output 0), kept so that channel indices stay fixed.
    """

    def __init__(self, tfs: Sequence[TF | None]):
        real = [realise(tf) if tf is not None else (np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0) for tf in tfs]
        k = len(real)
        n = max(1, max(r[0].shape[0] for r in real))
        self.a = np.zeros((k, n, n))
        self.b = np.zeros((k, n))
        self.c = np.zeros((k, n))
        self.d = np.zeros(k)
        self.xss = np.zeros((k, n))     # steady state per unit constant input: −A⁻¹B
        self.dcgain = np.zeros(k)
        for i, (a, b, c, d) in enumerate(real):
            m = a.shape[0]
            self.a[i, :m, :m], self.b[i, :m], self.c[i, :m], self.d[i] = a, b, c, d
            if m:
                self.xss[i, :m] = -np.linalg.solve(a, b)
            self.dcgain[i] = self.c[i] @ self.xss[i] + d
        self.n_filters, self.n_states = k, n

    def new_state(self) -> dict[str, np.ndarray]:
        """Fresh (uninitialised) state arrays: x, previous input, Φ, Γ and the dt they were built for."""
        k, n = self.n_filters, self.n_states
        return {"x": np.zeros((k, n)), "u_prev": np.zeros(k), "phi": np.zeros((k, n, n)),
                "gam": np.zeros((k, n)), "dt_disc": np.zeros(1), "tmp": np.zeros(n)}

    # Flat packing into an estimator's coefficient and state arrays (estimators.base: one float64 array each).
    def coeff_block(self) -> np.ndarray:
        """``[K, N, A, B, C, D, −A⁻¹B]`` flattened: read back in a kernel with :func:`bank_coeff_views`."""
        return np.concatenate([[self.n_filters, self.n_states], self.a.ravel(), self.b.ravel(), self.c.ravel(),
                               self.d, self.xss.ravel()])

    def state_size(self) -> int:
        """Floats of state :func:`bank_state_views` expects: dt in use, Φ, Γ, x, previous input, scratch,
        and the input and output vectors of a step."""
        k, n = self.n_filters, self.n_states
        return 1 + k * n * n + 2 * k * n + k + n + 2 * k


@kernel
def _solve_inplace(m: np.ndarray, r: np.ndarray) -> None:
    """Solve ``m·X = r`` for X (r overwritten, m destroyed) by Gauss-Jordan with partial pivoting."""
    n = m.shape[0]
    ncol = r.shape[1]
    for col in range(n):
        piv = col
        best = abs(m[col, col])
        for i in range(col + 1, n):
            if abs(m[i, col]) > best:
                best = abs(m[i, col])
                piv = i
        if piv != col:
            for j in range(n):
                t = m[col, j]; m[col, j] = m[piv, j]; m[piv, j] = t
            for j in range(ncol):
                t = r[col, j]; r[col, j] = r[piv, j]; r[piv, j] = t
        inv = 1.0 / m[col, col]
        for j in range(n):
            m[col, j] *= inv
        for j in range(ncol):
            r[col, j] *= inv
        for i in range(n):
            if i != col:
                f = m[i, col]
                if f != 0.0:
                    for j in range(n):
                        m[i, j] -= f * m[col, j]
                    for j in range(ncol):
                        r[i, j] -= f * r[col, j]


@kernel
def bank_set_dt(a: np.ndarray, b: np.ndarray, dt: float, phi: np.ndarray, gam: np.ndarray,
                dt_disc: np.ndarray) -> None:
    """Trapezoidal Φ = (I − ½TA)⁻¹(I + ½TA), Γ = (I − ½TA)⁻¹·½TB for every filter, for interval ``dt``."""
    k, n = b.shape[0], b.shape[1]
    h = 0.5 * dt
    m = np.empty((n, n))
    r = np.empty((n, n + 1))
    for f in range(k):
        for i in range(n):
            for j in range(n):
                eye = 1.0 if i == j else 0.0
                m[i, j] = eye - h * a[f, i, j]
                r[i, j] = eye + h * a[f, i, j]
            r[i, n] = h * b[f, i]
        _solve_inplace(m, r)
        for i in range(n):
            for j in range(n):
                phi[f, i, j] = r[i, j]
            gam[f, i] = r[i, n]
    dt_disc[0] = dt


@kernel
def bank_ensure_dt(a: np.ndarray, b: np.ndarray, dt: float, rel_tol: float, phi: np.ndarray, gam: np.ndarray,
                   dt_disc: np.ndarray) -> None:
    """Rediscretise when ``dt`` differs from the interval in use by more than ``rel_tol`` (relative)."""
    if abs(dt - dt_disc[0]) > rel_tol * dt_disc[0]:
        bank_set_dt(a, b, dt, phi, gam, dt_disc)


@kernel
def bank_reset(xss: np.ndarray, u0: np.ndarray, x: np.ndarray, u_prev: np.ndarray) -> None:
    """Start every filter at the steady state of the constant input ``u0`` (one value per filter)."""
    k, n = xss.shape[0], xss.shape[1]
    for f in range(k):
        for i in range(n):
            x[f, i] = xss[f, i] * u0[f]
        u_prev[f] = u0[f]


@kernel
def bank_shift(xss: np.ndarray, du: np.ndarray, x: np.ndarray, u_prev: np.ndarray) -> None:
    """Add the constant ``du`` to each filter's entire input history: output shifts by DC-gain·du."""
    k, n = xss.shape[0], xss.shape[1]
    for f in range(k):
        for i in range(n):
            x[f, i] += xss[f, i] * du[f]
        u_prev[f] += du[f]


@kernel
def bank_step(phi: np.ndarray, gam: np.ndarray, c: np.ndarray, d: np.ndarray, x: np.ndarray,
              u_prev: np.ndarray, u: np.ndarray, y: np.ndarray, tmp: np.ndarray) -> None:
    """One trapezoidal step of every filter with inputs ``u`` (K,): outputs into ``y`` (K,); ``tmp`` (N,) scratch."""
    k, n = c.shape[0], c.shape[1]
    for f in range(k):
        us = u_prev[f] + u[f]
        for i in range(n):
            acc = gam[f, i] * us
            for j in range(n):
                acc += phi[f, i, j] * x[f, j]
            tmp[i] = acc
        out = d[f] * u[f]
        for i in range(n):
            x[f, i] = tmp[i]
            out += c[f, i] * tmp[i]
        y[f] = out
        u_prev[f] = u[f]


@kernel
def bank_coeff_views(coeffs: np.ndarray, co: int):
    """``(A, B, C, D, −A⁻¹B)`` views of a :meth:`FilterBank.coeff_block` stored at ``coeffs[co:]``."""
    k = int(coeffs[co])
    n = int(coeffs[co + 1])
    p = co + 2
    a = coeffs[p:p + k * n * n].reshape((k, n, n))
    p += k * n * n
    b = coeffs[p:p + k * n].reshape((k, n))
    p += k * n
    c = coeffs[p:p + k * n].reshape((k, n))
    p += k * n
    d = coeffs[p:p + k]
    p += k
    xss = coeffs[p:p + k * n].reshape((k, n))
    return a, b, c, d, xss


@kernel
def bank_state_views(state: np.ndarray, so: int, k: int, n: int):
    """``(dt_disc (1,), Φ, Γ, x, u_prev, tmp, u, y)`` views of a bank's state stored at ``state[so:]``."""
    dt_disc = state[so:so + 1]
    p = so + 1
    phi = state[p:p + k * n * n].reshape((k, n, n))
    p += k * n * n
    gam = state[p:p + k * n].reshape((k, n))
    p += k * n
    x = state[p:p + k * n].reshape((k, n))
    p += k * n
    u_prev = state[p:p + k]
    p += k
    tmp = state[p:p + n]
    p += n
    u = state[p:p + k]
    p += k
    y = state[p:p + k]
    return dt_disc, phi, gam, x, u_prev, tmp, u, y


@kernel
def wrap_pi(a: float) -> float:
    """An angle in [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def unwrap_to(reference: float, angle: float) -> float:
    """``angle`` shifted by a multiple of 2π to lie within π of ``reference`` (continuous angles for filtering)."""
    return reference + wrap_pi(angle - reference)
