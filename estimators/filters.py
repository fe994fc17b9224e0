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
views in the hot path). Both are declared once, below (``BANK_COEFFS``, ``BANK_STATE``: each slot's size a
multiple of 1, K, K·N, K·N·N or N); the kernels' offsets and ``FilterBank.coeff_layout`` / ``state_layout`` (the
``estimators._layout.Layout`` of a given bank, for ``describe`` and tests) are both generated from them:

- coefficients at ``co``: ``K, N``, the realisation ``A, B, C, D``, the steady state ``−A⁻¹B``, each filter's
  order and the row bands ``[lo, hi)`` of A (a filter's states beyond its own order are padding and never
  touched by a step; each filter is realised in real modal form, block-diagonal A, so Φ is block-diagonal too
  and a step costs O(N), each row of Φ multiplied over its block only); then what is *derived* from them and
  the interval — the interval in use, ``Γ`` and ``Φ`` — a cache the kernel refills when the interval changes
  (a fresh block, 0 as the interval, discretises at its first step);
- state at ``so``: the step's inputs ``u`` (K, written by the caller before ``bank_step``) and outputs ``y`` (K),
  then what carries from sample to sample — the previous inputs and the continuous states ``x`` (K·N). A caller
  writes input ``i`` at ``so + i`` and reads output ``i`` at ``so + K + i``: ``u`` and ``y`` are the step's ports
  (role ``scratch``), kept in the array because K (3 or 6) is known only at run time; a dense block's new
  state (the fallback of ``_modal``) is the step's own local array.

Angles must be filtered unwrapped (a linear filter across the ±180° seam is wrong): :func:`unwrap_to` keeps
an angle continuous with the previous one.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ._jit import inline_kernel, kernel
from ._layout import Layout, Slot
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
        """``BANK_COEFFS`` filled: the realisation, and the derived Φ, Γ not yet computed (interval 0)."""
        k, n = self.n_filters, self.n_states
        block = self.coeff_layout().pack(
            k_n=(k, n), a=self.a.ravel(), b=self.b.ravel(), c=self.c.ravel(), d=self.d, xss=self.xss.ravel(),
            order=self.orders, row_lo=self.row_lo.ravel(), row_hi=self.row_hi.ravel(), dt=0.0, gam=0.0, phi=0.0)
        return block

    def state_size(self) -> int:
        """Floats of state (with its step's inputs, outputs and scratch) the bank needs (``BANK_STATE``)."""
        return self.state_layout().size

    def coeff_layout(self, start: int = 0) -> Layout:
        """``BANK_COEFFS`` for this bank's K and N, from ``start``."""
        return _concrete("filter bank coefficients", BANK_COEFFS, self.n_filters, self.n_states, start, "coefficients")

    def state_layout(self, start: int = 0) -> Layout:
        """``BANK_STATE`` for this bank's K and N, from ``start``."""
        return _concrete("filter bank state", BANK_STATE, self.n_filters, self.n_states, start, "state")

    # Python-side conveniences (tests, tools): the same kernels on a private state.
    def run(self, u: np.ndarray, dt_s: float | np.ndarray, u0: np.ndarray | None = None) -> np.ndarray:
        """Outputs (T, K) for inputs ``u`` (T, K), started at the steady state of ``u0`` (default ``u[0]``);
        ``y[0]`` is the output at that steady state, then one kernel step per further sample."""
        u = np.ascontiguousarray(u, dtype=np.float64).reshape(-1, self.n_filters)
        dts = np.broadcast_to(np.asarray(dt_s, dtype=np.float64), (u.shape[0],))
        coeffs = self.coeff_block()
        state = np.zeros(self.state_size())
        k = self.n_filters
        state[0:k] = u[0] if u0 is None else u0
        bank_reset(state, 0, coeffs, 0)
        y = np.empty_like(u)
        y[0] = self.dcgain * state[0:k]
        for i in range(1, u.shape[0]):
            bank_ensure_dt(state, 0, coeffs, 0, dts[i], DT_REL_TOL)
            state[0:k] = u[i]
            bank_step(state, 0, coeffs, 0)
            y[i] = state[k:2 * k]
        return y

    def discretised(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``Φ (K, N, N), Γ (K, N)`` as the kernel computes them for the interval ``dt_s``."""
        coeffs = self.coeff_block()
        bank_set_dt(coeffs, 0, dt_s)
        k, n = self.n_filters, self.n_states
        layout = self.coeff_layout()
        gam = layout.view(coeffs, "gam").reshape(k, n).copy()
        phi = layout.view(coeffs, "phi").reshape(k, n, n).copy()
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


# --- the two blocks, declared once ------------------------------------------------------------------------
# Each slot: name, size as multiples of (1, K, K·N, K·N·N, N), role (estimators._layout.Slot), one sentence.
_ONE, _K, _KN, _KNN, _N = (1, 0, 0, 0, 0), (0, 1, 0, 0, 0), (0, 0, 1, 0, 0), (0, 0, 0, 1, 0), (0, 0, 0, 0, 1)

BANK_COEFFS = (
    ("k_n", (2, 0, 0, 0, 0), "state", "K (filters) and N (states per filter, the largest order)"),
    ("a", _KNN, "state", "A of each filter's realisation, N×N row-major"),
    ("b", _KN, "state", "B of each filter"),
    ("c", _KN, "state", "C of each filter"),
    ("d", _K, "state", "D of each filter"),
    ("xss", _KN, "state", "−A⁻¹B: each filter's steady state per unit constant input"),
    ("order", _K, "state", "each filter's own order (the states beyond it are padding)"),
    ("row_lo", _KN, "state", "per row of A, the first column of its diagonal block"),
    ("row_hi", _KN, "state", "per row of A, the column after its diagonal block"),
    ("dt", _ONE, "derived", "the interval Φ and Γ are for, s (0: none yet)"),
    ("gam", _KN, "derived", "Γ = (I − ½TA)⁻¹·½TB of each filter"),
    ("phi", _KNN, "derived", "Φ = (I − ½TA)⁻¹(I + ½TA) of each filter, N×N row-major"),
)
BANK_STATE = (
    ("u", _K, "scratch", "this step's input of each filter (the caller writes it)"),
    ("y", _K, "scratch", "this step's output of each filter"),
    ("u_prev", _K, "state", "the previous step's input of each filter"),
    ("x", _KN, "state", "each filter's continuous state, N entries"),
)


def _prefix_offsets(declaration) -> dict[str, tuple[int, ...]]:
    """Each slot's offset as multiples of (1, K, K·N, K·N·N, N); ``"end"``: the block's size."""
    out, at = {}, (0, 0, 0, 0, 0)
    for name, size, _, _ in declaration:
        out[name] = at
        at = tuple(a + b for a, b in zip(at, size))
    out["end"] = at
    return out


def _count(multiples, k: int, n: int) -> int:
    return multiples[0] + multiples[1] * k + multiples[2] * k * n + multiples[3] * k * n * n + multiples[4] * n


def _concrete(title: str, declaration, k: int, n: int, start: int, kind: str) -> Layout:
    return Layout(title, [Slot(name, _count(size, k, n), doc, role=role) for name, size, role, doc in declaration],
                  start=start, kind=kind)


# The kernels' offsets (module-level tuples: numba compiles them as constants).
_C = _prefix_offsets(BANK_COEFFS)
C_A, C_B, C_C, C_D, C_XSS, C_ORDER, C_LO, C_HI = (_C[n] for n in ("a", "b", "c", "d", "xss", "order", "row_lo",
                                                                   "row_hi"))
C_DT, C_GAM, C_PHI = _C["dt"], _C["gam"], _C["phi"]
_S = _prefix_offsets(BANK_STATE)
S_U, S_Y, S_UPREV, S_X = (_S[n] for n in ("u", "y", "u_prev", "x"))


@kernel
def _at(base, multiples, k, n):
    """``base`` plus an offset given as multiples of (1, K, K·N, K·N·N, N)."""
    return (base + multiples[0] + multiples[1] * k + multiples[2] * k * n + multiples[3] * k * n * n
            + multiples[4] * n)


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
def bank_set_dt(coeffs, co, dt):
    """Trapezoidal Φ = (I − ½TA)⁻¹(I + ½TA), Γ = (I − ½TA)⁻¹·½TB of every filter, for the interval ``dt``:
    derived coefficients, written into the bank's coefficient block."""
    k, n = bank_size(coeffs, co)
    pa = _at(co, C_A, k, n)
    pb = _at(co, C_B, k, n)
    h = 0.5 * dt
    m = np.empty((n, n))
    r = np.empty((n, n + 1))
    pg = _at(co, C_GAM, k, n)
    pp = _at(co, C_PHI, k, n)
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
                coeffs[pp + (f * n + i) * n + j] = r[i, j]
            coeffs[pg + f * n + i] = r[i, n]
    coeffs[_at(co, C_DT, k, n)] = dt


@inline_kernel
def bank_ensure_dt(state, so, coeffs, co, dt, rel_tol):
    """Rediscretise when ``dt`` differs from the interval in use by more than ``rel_tol`` (relative)."""
    k, n = bank_size(coeffs, co)
    in_use = coeffs[_at(co, C_DT, k, n)]
    if abs(dt - in_use) > rel_tol * in_use:
        bank_set_dt(coeffs, co, dt)


@kernel
def bank_reset(state, so, coeffs, co):
    """Start every filter at the steady state of the constant input now in the bank's ``u``."""
    k, n = bank_size(coeffs, co)
    pxss = _at(co, C_XSS, k, n)
    px = _at(so, S_X, k, n)
    pu = _at(so, S_UPREV, k, n)
    for f in range(k):
        u = state[so + f]
        for i in range(n):
            state[px + f * n + i] = coeffs[pxss + f * n + i] * u
        state[pu + f] = u


@inline_kernel
def bank_shift(state, so, coeffs, co):
    """Add the constant now in the bank's ``u`` to each filter's entire input history: the output shifts
    by DC-gain·u, exactly (superposition)."""
    k, n = bank_size(coeffs, co)
    pxss = _at(co, C_XSS, k, n)
    px = _at(so, S_X, k, n)
    pu = _at(so, S_UPREV, k, n)
    po = _at(co, C_ORDER, k, n)  # the padding beyond a filter's order is never read, so left alone
    for f in range(k):
        du = state[so + f]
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
    pc = _at(co, C_C, k, n)
    pd = _at(co, C_D, k, n)
    po = _at(co, C_ORDER, k, n)
    phi_ = _at(co, C_HI, k, n)
    pg = _at(co, C_GAM, k, n)
    pp = _at(co, C_PHI, k, n)
    px = _at(so, S_X, k, n)
    pu = _at(so, S_UPREV, k, n)
    py = _at(so, S_Y, k, n)
    for f in range(k):
        m = int(coeffs[po + f])
        u = state[so + f]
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
                v = coeffs[gf + i] * us + coeffs[row + i] * state[xf + i]
                state[xf + i] = v
                out += coeffs[cf + i] * v
            elif hi == i + 2:                                 # 2×2 block (a complex pair)
                x0 = state[xf + i]
                x1 = state[xf + i + 1]
                v0 = coeffs[gf + i] * us + coeffs[row + i] * x0 + coeffs[row + i + 1] * x1
                v1 = coeffs[gf + i + 1] * us + coeffs[row + n + i] * x0 + coeffs[row + n + i + 1] * x1
                state[xf + i] = v0
                state[xf + i + 1] = v1
                out += coeffs[cf + i] * v0
                out += coeffs[cf + i + 1] * v1
            else:                                             # a dense block [i, hi): its own scratch
                tmp = np.empty(hi - i)
                for r in range(i, hi):
                    acc = coeffs[gf + r] * us
                    rr = pp + (f * n + r) * n
                    for j in range(i, hi):
                        acc += coeffs[rr + j] * state[xf + j]
                    tmp[r - i] = acc
                for r in range(i, hi):
                    v = tmp[r - i]
                    state[xf + r] = v
                    out += coeffs[cf + r] * v
            i = hi
        state[py + f] = out
        state[pu + f] = u


@kernel
def unwrap_to(reference: float, angle: float) -> float:
    """``angle`` shifted by a multiple of 2π to lie within π of ``reference`` (continuous angles for filtering)."""
    return reference + wrap_pi(angle - reference)
