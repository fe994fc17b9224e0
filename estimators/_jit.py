"""How every estimator kernel is compiled: one decorator for the whole package.

Compiled, cached on disk, numpy error model (no exceptions from a division in the hot path), GIL released.
FAST: LLVM may fuse multiply-adds, use reciprocals and reassociate sums; not the flags that assume no NaN or
infinity (``nnan``, ``ninf``: the bad-input checks rely on them) nor ``nsz`` (signed zeros reach atan2).
The plain numpy references in ``estimators.reference`` are the guard on what these flags may change: the test
(tests/estimators/test_reference.py) holds every kernel to its reference within 1e-12.

Start-up: the first call of any kernel (compiled or loaded from the cache) makes numba import its array-maths
module, which probes for a BLAS by importing ``scipy.linalg`` — half a second to a second of CPU and tens of MB
(numpy's f2py and testing come with it), measured with ``python -X importtime`` on ``acf-bridge replay``. The probe
only decides whether ``np.dot`` and friends inside a kernel call BLAS; no kernel here calls them. So that module
is imported here, once, with ``scipy.linalg`` held out of reach for the duration of that import: numba then
takes its own loop for ``np.dot`` (unused), and nothing else changes. Where ``scipy.linalg`` is loaded already
(the evaluation, the design at warm-up) there is nothing to save and the probe runs as numba wrote it.
"""
from __future__ import annotations

import sys

import numba


def _import_numba_array_maths_without_scipy() -> None:
    """``numba.np.arraymath`` imported now, its BLAS probe (``import scipy.linalg.cython_blas``) failing fast."""
    held = "scipy.linalg"
    if "numba.np.arraymath" in sys.modules or held in sys.modules:
        return
    sys.modules[held] = None  # an import of it (or of anything below it) raises ImportError
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if held in sys.modules and sys.modules[held] is None:
            del sys.modules[held]  # a later ``import scipy.linalg`` works as ever


_import_numba_array_maths_without_scipy()

FAST = {"contract", "arcp", "reassoc"}
kernel = numba.njit(cache=True, error_model="numpy", nogil=True, fastmath=FAST)
#: The same, inlined into its callers by numba (not left to LLVM) — for the few large per-sample blocks that
#: take the state arrays: a real call makes numba count references to each array argument, two atomic
#: operations per array per call, measured at about a tenth of the ACF's step. Costs compile time.
inline_kernel = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always", fastmath=FAST)
