"""How every estimator kernel is compiled: one decorator for the whole package.

Compiled, cached on disk, numpy error model (no exceptions from a division in the hot path), GIL released.
FAST: LLVM may fuse multiply-adds, use reciprocals and reassociate sums; not the flags that assume no NaN or
infinity (``nnan``, ``ninf``: the bad-input checks rely on them) nor ``nsz`` (signed zeros reach atan2).
The plain numpy references in ``estimators.reference`` are the guard on what these flags may change: the test
(tests/estimators/test_reference.py) holds every kernel to its reference within 1e-12.
"""
from __future__ import annotations

import numba

FAST = {"contract", "arcp", "reassoc"}
kernel = numba.njit(cache=True, error_model="numpy", nogil=True, fastmath=FAST)
#: The same, inlined into its callers by numba (not left to LLVM) — for the few large per-sample blocks that
#: take the state arrays: a real call makes numba count references to each array argument, two atomic
#: operations per array per call, measured at about a tenth of the ACF's step. Costs compile time.
inline_kernel = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always", fastmath=FAST)
