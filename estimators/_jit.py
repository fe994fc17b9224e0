"""How every estimator kernel is compiled: one decorator for the whole package, numba imported at first use.

Compiled, cached on disk, numpy error model (no exceptions from a division in the hot path), GIL released.
FAST: LLVM may fuse multiply-adds, use reciprocals and reassociate sums; not the flags that assume no NaN or
infinity (``nnan``, ``ninf``: the bad-input checks rely on them) nor ``nsz`` (signed zeros reach atan2).
The plain numpy references in ``estimators.reference`` are the guard on what these flags may change: the test
(tests/estimators/test_reference.py) holds every kernel to its reference within 1e-12. ``OPTIONS`` is the one
place these choices are written: the ahead-of-time build (``estimators._aot``) compiles with the same.

Lazy: ``@kernel`` keeps the Python function and returns a ``Kernel``; numba is imported, and every kernel of the
package becomes a numba dispatcher, the first time any of them is called (or its dispatcher asked for). Until
then importing an estimator costs no numba: ``import numba`` alone is 0.45–0.55 s of CPU here, and
``acf-bridge replay`` with an ahead-of-time kernel never needs it. At that moment each ``Kernel`` is replaced
by its dispatcher in the namespace of every ``estimators`` module that holds it, and in their classes'
static methods, so that numba, compiling a kernel, finds dispatchers in its globals (it types calls to them,
and inlines the ``inline_kernel`` ones), and so that callers pay no forwarding. A kernel decorated after that
moment is a dispatcher at once.

Start-up: the first call of any kernel (compiled or loaded from the cache) makes numba import its array-maths
module, which probes for a BLAS by importing ``scipy.linalg`` — half a second to a second of CPU and tens of MB
(numpy's f2py and testing come with it), measured with ``python -X importtime`` on ``acf-bridge replay``. The probe
only decides whether ``np.dot`` and friends inside a kernel call BLAS; no kernel here calls them. So that module
is imported with numba, once, with ``scipy.linalg`` held out of reach for the duration of that import: numba then
takes its own loop for ``np.dot`` (unused), and nothing else changes. Where ``scipy.linalg`` is loaded already
(the evaluation, the design at warm-up) there is nothing to save and the probe runs as numba wrote it.
"""
from __future__ import annotations

import sys
import threading
from typing import Any, Callable

FAST = frozenset({"contract", "arcp", "reassoc"})
#: numba's options for every kernel; ``inline_kernel`` adds ``inline="always"``.
OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy", "nogil": True, "fastmath": set(FAST)}

_PACKAGE = __name__.rpartition(".")[0]  # "estimators"
_lock = threading.RLock()
_kernels: list["Kernel"] = []  # every Kernel made before numba was imported, in the order they were declared
_numba = None  # the numba module once imported


class Kernel:
    """A kernel's Python function and its numba options; the numba dispatcher once numba is imported."""

    __slots__ = ("py_func", "options", "_dispatcher", "__name__", "__qualname__", "__dict__")

    def __init__(self, py_func: Callable, options: dict[str, Any]) -> None:
        self.py_func = py_func
        self.options = options
        self._dispatcher = None
        self.__name__ = py_func.__name__
        self.__qualname__ = py_func.__qualname__
        self.__module__ = py_func.__module__
        self.__doc__ = py_func.__doc__
        self.__wrapped__ = py_func

    def dispatcher(self):
        """The numba dispatcher of this kernel (numba imported, and every kernel made a dispatcher, now)."""
        if self._dispatcher is None:
            _compile_all()
        return self._dispatcher

    def __call__(self, *args):
        return self.dispatcher()(*args)

    def __getattr__(self, name: str):  # the dispatcher's own attributes (signatures, stats, …)
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.dispatcher(), name)

    def __repr__(self) -> str:
        return f"<kernel {self.__module__}.{self.__qualname__}{'' if self._dispatcher is None else ' (numba)'}>"


def _declare(options: dict[str, Any]) -> Callable:
    def decorate(py_func: Callable):
        with _lock:
            if _numba is not None:
                return _numba.njit(**options)(py_func)
            k = Kernel(py_func, options)
            _kernels.append(k)
            return k
    return decorate


kernel = _declare(OPTIONS)
#: The same, inlined into its callers by numba (not left to LLVM) — for the few large per-sample blocks that
#: take the state arrays: a real call makes numba count references to each array argument, two atomic
#: operations per array per call, measured at about a tenth of the ACF's step. Costs compile time.
inline_kernel = _declare({**OPTIONS, "inline": "always"})
#: The same without numba's reference counting (its runtime, NRT), for a per-sample loop over state arrays that
#: makes no array of its own: numba counts references to every array an ``inline_kernel`` takes, and its pass
#: that removes redundant counts gives up across branches (numba issue #2350), so that acf-plus's loop kept
#: four atomic counter updates per sample (a tenth of the replay's samples in ``perf``: ``NRT_incref``,
#: ``NRT_decref``). ``_nrt`` is numba's own option (numba/core/options.py), not documented: the kernels
#: declared so must not allocate (numba refuses to compile ``np.empty`` in them, it does not miscompile it).
uncounted_kernel = _declare({**OPTIONS, "_nrt": False})


def dispatcher(k):
    """``k``'s numba dispatcher (``k`` a ``Kernel`` or already a dispatcher)."""
    return k.dispatcher() if isinstance(k, Kernel) else k


def numba_loaded() -> bool:
    """True once the kernels are numba dispatchers (numba imported by them)."""
    return _numba is not None


def _compile_all() -> None:
    """numba imported, every ``Kernel`` given its dispatcher and replaced by it wherever the package holds it."""
    global _numba
    with _lock:
        if _numba is not None:
            return
        import numba

        _import_numba_array_maths_without_scipy()
        for k in _kernels:
            k._dispatcher = numba.njit(**k.options)(k.py_func)
        _numba = numba
        _replace_in_package()


def _replace_in_package() -> None:
    prefix = _PACKAGE + "."
    for name, module in list(sys.modules.items()):
        if module is None or not (name == _PACKAGE or name.startswith(prefix)):
            continue
        space = vars(module)
        for attr, value in list(space.items()):
            if isinstance(value, Kernel):
                space[attr] = value._dispatcher
            elif isinstance(value, type) and value.__module__ == name:
                for cattr, cvalue in list(vars(value).items()):
                    if isinstance(cvalue, staticmethod) and isinstance(cvalue.__func__, Kernel):
                        setattr(value, cattr, staticmethod(cvalue.__func__._dispatcher))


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
