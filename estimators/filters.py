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

Layout. An estimator keeps one flat float64 coefficient array and one flat state array (estimators.base), so a
bank lives in them as two blocks, addressed by offsets ``co`` and ``so`` with plain index arithmetic (no array
views in the hot path):

- coefficients at ``co``: ``[K, N, A (K·N·N), B (K·N), C (K·N), D (K), −A⁻¹B (K·N), order (K), row band lo
  (K·N), hi (K·N)]`` (:meth:`FilterBank.coeff_block`; a filter's states beyond its own order are padding and never
  touched by a step). Each filter is realised in real modal form (block-diagonal A, so Φ is block-diagonal too and a
  step costs O(N)), and each row of Φ is only multiplied over its block, the band ``[lo, hi)``;
- state at ``so``: ``[dt in use, u (K), y (K), u_prev (K), x (K·N), Γ (K·N), Φ (K·N·N), scratch (N)]``
  (:meth:`FilterBank.state_size`). A caller writes the inputs at ``so + 1 + i`` and reads the outputs at
  ``so + 1 + K + i``.

Angles must be filtered unwrapped (a linear filter across the ±180° seam is wrong): :func:`unwrap_to` keeps
an angle continuous with the previous one.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ._jit import inline_kernel, kernel
from ._vecquat import wrap_pi
from .design import TF, realise

DT_REL_TOL = 1e-3  # relative change of dt that triggers a rediscretisation


class FilterBank:
    """K SISO filters padded to a common state size N: their continuous realisations, packed for the kernels.

    ``tfs`` may contain ``None`` for "the zero filter" (output 0), kept so that channel indices stay fixed.
    """

    def __init__(self, tfs: Sequence[TF | None]):
        real = [_modal(*realise(tf)) if tf is not None else (np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0)
                for tf in tfs]
        k = len(real)
        n = max(1, max(r[0].shape[0] for r in real))
        self.a = np.zeros((k, n, n))
        self.b = np.zeros((k, n))
        self.c = np.zeros((k, n))
        self.d = np.zeros(k)
        self.xss = np.zeros((k, n))     # steady state per unit constant input: −A⁻¹B
        self.dcgain = np.zeros(k)
        self.orders = np.array([r[0].shape[0] for r in real], dtype=np.float64)
        # Per row, the columns [lo, hi) where A (and so Φ, which keeps A's block structure) can be non-zero.
        self.row_lo = np.zeros((k, n))
        self.row_hi = np.zeros((k, n))
        for i, (a, b, c, d) in enumerate(real):
            m = a.shape[0]
            self.a[i, :m, :m], self.b[i, :m], self.c[i, :m], self.d[i] = a, b, c, d
            for r in range(m):
                nz = np.flatnonzero(a[r])
                self.row_lo[i, r], self.row_hi[i, r] = (nz[0], nz[-1] + 1) if nz.size else (r, r + 1)
            lo, hi = self.row_lo[i, :m].copy(), self.row_hi[i, :m].copy()
            for r in range(m):  # a band must also cover what Φ = (I − hA)⁻¹(I + hA) fills in: whole blocks
                self.row_lo[i, r] = min(lo[j] for j in range(m) if lo[j] <= r < hi[j] or j == r)
                self.row_hi[i, r] = max(hi[j] for j in range(m) if lo[j] <= r < hi[j] or j == r)
            r = 0
            while r < m:  # bank_step walks the rows block by block: each band must be a diagonal block
                lo_r, hi_r = int(self.row_lo[i, r]), int(self.row_hi[i, r])
                if lo_r != r or not all(self.row_lo[i, j] == r and self.row_hi[i, j] == hi_r
                                        for j in range(r, hi_r)):
                    self.row_lo[i, :m], self.row_hi[i, :m] = 0, m  # not block-diagonal: one dense block
                    break
                r = hi_r
            if m:
                self.xss[i, :m] = -np.linalg.solve(a, b)
            self.dcgain[i] = self.c[i] @ self.xss[i] + d
        self.n_filters, self.n_states = k, n

    def coeff_block(self) -> np.ndarray:
        """``[K, N, A, B, C, D, −A⁻¹B, orders, row bands]`` flattened (see the module docstring)."""
        return np.concatenate([[self.n_filters, self.n_states], self.a.ravel(), self.b.ravel(), self.c.ravel(),
                               self.d, self.xss.ravel(), self.orders, self.row_lo.ravel(), self.row_hi.ravel()])

    def state_size(self) -> int:
        """Floats of state the bank needs (see the module docstring)."""
        k, n = self.n_filters, self.n_states
        return 1 + 3 * k + 2 * k * n + k * n * n + n

    # Python-side conveniences (tests, tools): the same kernels on a private state.
    def run(self, u: np.ndarray, dt_s: float | np.ndarray, u0: np.ndarray | None = None) -> np.ndarray:
        """Outputs (T, K) for inputs ``u`` (T, K), started at the steady state of ``u0`` (default ``u[0]``);
        ``y[0]`` is the output at that steady state, then one kernel step per further sample."""
        u = np.ascontiguousarray(u, dtype=np.float64).reshape(-1, self.n_filters)
        dts = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (u.shape[0],))
        coeffs = self.coeff_block()
        state = np.zeros(self.state_size())
        k = self.n_filters
        state[1:1 + k] = u[0] if u0 is None else u0
        bank_reset(state, 0, coeffs, 0)
        y = np.empty_like(u)
        y[0] = self.dcgain * state[1:1 + k]
        for i in range(1, u.shape[0]):
            bank_ensure_dt(state, 0, coeffs, 0, dts[i], DT_REL_TOL)
            state[1:1 + k] = u[i]
            bank_step(state, 0, coeffs, 0)
            y[i] = state[1 + k:1 + 2 * k]
        return y

    def discretised(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``Φ (K, N, N), Γ (K, N)`` as the kernel computes them for the interval ``dt_s``."""
        coeffs = self.coeff_block()
        state = np.zeros(self.state_size())
        bank_set_dt(state, 0, coeffs, 0, dt_s)
        k, n = self.n_filters, self.n_states
        p = _off_gam(0, k, n)
        gam = state[p:p + k * n].reshape(k, n).copy()
        p = _off_phi(0, k, n)
        phi = state[p:p + k * n * n].reshape(k, n, n).copy()
        return phi, gam


def _modal(a, b, c, d):
    """The same filter in real modal form (block-diagonal A: 1×1 real poles, 2×2 [[σ, ω], [−ω, σ]] pairs), so that
    a step costs O(N) instead of O(N²); the dense controllable form is kept when the poles are repeated or the
    eigenvectors ill-conditioned."""
    n = a.shape[0]
    if n < 2:
        return a, b, c, d
    lam, v = np.linalg.eig(a)
    cols, done = [], np.zeros(n, bool)
    for i in np.argsort(-lam.real, kind="stable"):
        if done[i]:
            continue
        done[i] = True
        if abs(lam[i].imag) > 1e-12 * max(1.0, abs(lam[i])):
            j = min((j for j in range(n) if not done[j]), key=lambda j: abs(lam[j] - np.conj(lam[i])), default=None)
            if j is None:
                return a, b, c, d
            done[j] = True
            vi = v[:, i] if lam[i].imag > 0 else v[:, j]
            cols += [vi.real, vi.imag]
        else:
            cols.append(v[:, i].real)
    t = np.column_stack(cols)
    if not np.isfinite(np.linalg.cond(t)) or np.linalg.cond(t) > 1e8 or np.min(np.abs(np.diff(np.sort_complex(lam)))) < 1e-6:
        return a, b, c, d
    ti = np.linalg.inv(t)
    am = ti @ a @ t
    mask = np.zeros((n, n), bool)
    r = 0
    while r < n:  # keep only the diagonal blocks (the rest is rounding noise)
        w = 2 if r + 1 < n and abs(am[r, r + 1]) > 1e-9 * np.max(np.abs(am)) else 1
        mask[r:r + w, r:r + w] = True
        r += w
    am = np.where(mask, am, 0.0)
    return am, ti @ b, c @ t, d


# --- offsets (state block at so, coefficient block at co) -------------------------------------------------

@kernel
def _off_uprev(so, k, n):
    return so + 1 + 2 * k


@kernel
def _off_x(so, k, n):
    return so + 1 + 3 * k


@kernel
def _off_gam(so, k, n):
    return so + 1 + 3 * k + k * n


@kernel
def _off_phi(so, k, n):
    return so + 1 + 3 * k + 2 * k * n


@kernel
def _off_tmp(so, k, n):
    return so + 1 + 3 * k + 2 * k * n + k * n * n


@kernel
def bank_size(coeffs, co):
    """``(K, N)`` of the bank whose coefficients start at ``co``."""
    return int(coeffs[co]), int(coeffs[co + 1])


@kernel
def _solve_inplace(m, r):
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
                t = m[col, j]
                m[col, j] = m[piv, j]
                m[piv, j] = t
            for j in range(ncol):
                t = r[col, j]
                r[col, j] = r[piv, j]
                r[piv, j] = t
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
def bank_set_dt(state, so, coeffs, co, dt):
    """Trapezoidal Φ = (I − ½TA)⁻¹(I + ½TA), Γ = (I − ½TA)⁻¹·½TB of every filter, for the interval ``dt``."""
    k, n = bank_size(coeffs, co)
    pa = co + 2
    pb = pa + k * n * n
    h = 0.5 * dt
    m = np.empty((n, n))
    r = np.empty((n, n + 1))
    pg = _off_gam(so, k, n)
    pp = _off_phi(so, k, n)
    for f in range(k):
        for i in range(n):
            for j in range(n):
                eye = 1.0 if i == j else 0.0
                aij = coeffs[pa + (f * n + i) * n + j]
                m[i, j] = eye - h * aij
                r[i, j] = eye + h * aij
            r[i, n] = h * coeffs[pb + f * n + i]
        _solve_inplace(m, r)
        for i in range(n):
            for j in range(n):
                state[pp + (f * n + i) * n + j] = r[i, j]
            state[pg + f * n + i] = r[i, n]
    state[so] = dt


@inline_kernel
def bank_ensure_dt(state, so, coeffs, co, dt, rel_tol):
    """Rediscretise when ``dt`` differs from the interval in use by more than ``rel_tol`` (relative)."""
    if abs(dt - state[so]) > rel_tol * state[so]:
        bank_set_dt(state, so, coeffs, co, dt)


@kernel
def bank_reset(state, so, coeffs, co):
    """Start every filter at the steady state of the constant input now in the bank's ``u``."""
    k, n = bank_size(coeffs, co)
    pxss = co + 2 + k * n * n + 2 * k * n + k
    px = _off_x(so, k, n)
    pu = _off_uprev(so, k, n)
    for f in range(k):
        u = state[so + 1 + f]
        for i in range(n):
            state[px + f * n + i] = coeffs[pxss + f * n + i] * u
        state[pu + f] = u


@inline_kernel
def bank_shift(state, so, coeffs, co):
    """Add the constant now in the bank's ``u`` to each filter's entire input history: the output shifts
    by DC-gain·u, exactly (superposition)."""
    k, n = bank_size(coeffs, co)
    pxss = co + 2 + k * n * n + 2 * k * n + k
    px = _off_x(so, k, n)
    pu = _off_uprev(so, k, n)
    po = pxss + k * n  # orders: the padding beyond a filter's order is never read, so left alone
    for f in range(k):
        du = state[so + 1 + f]
        for i in range(int(coeffs[po + f])):
            state[px + f * n + i] += coeffs[pxss + f * n + i] * du
        state[pu + f] += du


@inline_kernel
def bank_step(state, so, coeffs, co):
    """One trapezoidal step of every filter, ``x⁺ = Φx + Γ(u_prev + u)``, ``y = Cx⁺ + Du``: inputs from the
    bank's ``u``, outputs into its ``y``. Each filter runs over its own order only (the rest is padding), block
    by block of Φ (the row bands partition the rows into diagonal blocks, see ``FilterBank``): the 1×1 and 2×2
    blocks of the modal form written out (no inner loops, no scratch: a third of the looped step's time),
    larger blocks (the dense fallback) looped through the scratch."""
    k, n = bank_size(coeffs, co)
    pc = co + 2 + k * n * n + k * n
    pd = pc + k * n
    po = pd + k + k * n
    plo = po + k
    phi_ = plo + k * n
    px = _off_x(so, k, n)
    pu = _off_uprev(so, k, n)
    pg = _off_gam(so, k, n)
    pp = _off_phi(so, k, n)
    pt = _off_tmp(so, k, n)
    for f in range(k):
        m = int(coeffs[po + f])
        u = state[so + 1 + f]
        us = state[pu + f] + u
        xf = px + f * n
        gf = pg + f * n
        cf = pc + f * n
        out = coeffs[pd + f] * u
        i = 0
        while i < m:
            hi = int(coeffs[phi_ + f * n + i])
            row = pp + (f * n + i) * n
            if hi == i + 1:                                   # 1×1 block (a real pole)
                v = state[gf + i] * us + state[row + i] * state[xf + i]
                state[xf + i] = v
                out += coeffs[cf + i] * v
            elif hi == i + 2:                                 # 2×2 block (a complex pair)
                x0 = state[xf + i]
                x1 = state[xf + i + 1]
                v0 = state[gf + i] * us + state[row + i] * x0 + state[row + i + 1] * x1
                v1 = state[gf + i + 1] * us + state[row + n + i] * x0 + state[row + n + i + 1] * x1
                state[xf + i] = v0
                state[xf + i + 1] = v1
                out += coeffs[cf + i] * v0
                out += coeffs[cf + i + 1] * v1
            else:                                             # a dense block [i, hi)
                for r in range(i, hi):
                    acc = state[gf + r] * us
                    rr = pp + (f * n + r) * n
                    for j in range(i, hi):
                        acc += state[rr + j] * state[xf + j]
                    state[pt + r - i] = acc
                for r in range(i, hi):
                    v = state[pt + r - i]
                    state[xf + r] = v
                    out += coeffs[cf + r] * v
            i = hi
        state[so + 1 + k + f] = out
        state[pu + f] = u


@kernel
def unwrap_to(reference: float, angle: float) -> float:
    """``angle`` shifted by a multiple of 2π to lie within π of ``reference`` (continuous angles for filtering)."""
    return reference + wrap_pi(angle - reference)
