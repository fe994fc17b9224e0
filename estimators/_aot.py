"""Ahead-of-time batch kernels: an estimator's batch kernel compiled once into a C extension module.

Why: ``acf-bridge replay`` of a long recording runs one kernel once, and with numba that costs a fixed start-up
before the first sample — ``import numba`` (0.45–0.55 s of CPU here), its registries (0.15 s) and the cached
kernel's load and typing (0.3–0.45 s) — about as long as the kernel takes for a million samples. A module built
ahead of time loads in milliseconds and needs no numba at run time.

One implementation: the module is the estimator's own ``batch_kernel`` — the same Python function numba
compiles at run time (``Kernel.py_func``) — compiled by ``numba.pycc`` with the same options as the JIT
(``estimators._jit.OPTIONS``: the numpy error model, the fastmath flags, the GIL released; no reference counting
for an ``uncounted_kernel``), which ``numba.pycc``
does not take as arguments, so they are set on its compiler's flags for the duration of the build. For the host
CPU (``target_cpu = "host"``), like the JIT. tests/estimators/test_reference.py holds the module to the numpy
reference within 1e-12, as it holds the JIT.

Where: ``<kernel cache>/aot/`` (``estimators._cache``: a directory per digest of the estimator sources, outside
the install, writable by the user running it), one module per estimator and a stamp beside it naming the sources'
digest and the platform it was built for (machine, CPU model and flags, Python, numpy). ``acf-bridge warm-up``
builds it; it needs a C compiler (numba.pycc compiles its module glue with the platform's compiler) — without
one warm-up says so and everything works as before, on the JIT. ``load`` returns None, with one log line saying
why (none built for these sources, built for another platform, unloadable), and the caller falls back to the JIT.

``numba.pycc`` is pending deprecation since numba 0.57 (still shipped in 0.68.1; its replacement is not yet
released): its warning is silenced here, where the choice is made and written down. The day it is gone, ``build``
says so and replay runs the JIT kernel.

Calling convention: the module's ``batch`` does not check its arguments' types (numba's AOT wrapper trusts
them): ``Estimator.batch`` hands it C-contiguous float64 arrays of the shapes the signature names, as it does
the JIT kernel.
"""
from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import logging
import os
import platform
import shutil
import sys
import sysconfig
import tempfile
import threading
import time
import warnings
from pathlib import Path

from . import _cache, _jit

log = logging.getLogger(__name__)

__all__ = ["AheadOfTimeError", "build", "load", "module_path", "platform_tag"]

#: ``batch(state, coeffs, gyr, acc, mag, dt, out)`` of every estimator (estimators/base.py); an estimator with an
#: ``attitude_kernel`` also gets ``batch_attitude`` (the same signature) and ``euler_rows(out)``.
BATCH_SIGNATURE = "void(f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[:, ::1])"
EULER_ROWS_SIGNATURE = "void(f8[:, ::1])"


def exports(estimator_cls) -> dict:
    """The module's functions for ``estimator_cls``: name → (kernel, signature)."""
    from . import _kernels as K

    out = {"batch": (estimator_cls.batch_kernel, BATCH_SIGNATURE)}
    if estimator_cls.attitude_kernel is not None:
        out["batch_attitude"] = (estimator_cls.attitude_kernel, BATCH_SIGNATURE)
        out["euler_rows"] = (K.euler_rows, EULER_ROWS_SIGNATURE)
    return out


SUBDIR = "aot"
_build_lock = threading.Lock()


class AheadOfTimeError(RuntimeError):
    """The ahead-of-time module could not be built; the message says why and what to do."""


def module_name(estimator_name: str) -> str:
    """The extension module's name for an estimator (``acf-plus`` → ``acf_bridge_batch_acf_plus``)."""
    return "acf_bridge_batch_" + "".join(c if c.isalnum() else "_" for c in estimator_name)


def module_path(estimator_name: str, base: Path | None = None) -> Path | None:
    """Where the module of ``estimator_name`` is (or would be) for the current sources; None without a cache."""
    base = _cache.directory() if base is None else base
    if base is None:
        return None
    return base / SUBDIR / (module_name(estimator_name) + (sysconfig.get_config_var("EXT_SUFFIX") or ".so"))


def _stamp_path(module: Path) -> Path:
    return module.with_name(module.name.split(".", 1)[0] + ".json")


def _cpu_text() -> str:
    """The CPU's model and feature flags as the OS reports them (Linux: /proc/cpuinfo's first processor)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            head = f.read(16384).split("\n\n", 1)[0]
        keep = [ln for ln in head.splitlines() if ln.split(":", 1)[0].strip() in
                ("vendor_id", "model name", "flags", "Features", "CPU implementer", "CPU part", "isa")]
        if keep:
            return "\n".join(keep)
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _numpy_version() -> str:
    import numpy as np

    return ".".join(np.__version__.split(".")[:2])


def platform_tag() -> str:
    """What a module built here is bound to: machine, CPU model and features, Python ABI, numpy's version."""
    cpu = hashlib.sha256(_cpu_text().encode()).hexdigest()[:16]
    return f"{platform.machine()}-{sys.implementation.cache_tag}-numpy{_numpy_version()}-cpu{cpu}"


def _stamp(estimator_cls) -> dict:
    return {"estimator": estimator_cls.name, "sources": _cache.digest(), "platform": platform_tag(),
            "signature": BATCH_SIGNATURE, "exports": sorted(exports(estimator_cls))}


def load(estimator_cls, why_level: int = logging.INFO):
    """The ahead-of-time module of ``estimator_cls`` built from the current sources for this platform (its
    ``batch``, and the other ``exports``), or None (one log line at ``why_level`` saying why: the caller runs the
    JIT kernels instead)."""
    name = estimator_cls.name

    def say(*args) -> None:
        log.log(why_level, *args)

    path = module_path(name)
    if path is None:
        say("ahead-of-time kernel of %s: no kernel cache directory; numba compiles it", name)
        return None
    stamp_file = _stamp_path(path)
    try:
        stamp = json.loads(stamp_file.read_text())
    except FileNotFoundError:
        say("ahead-of-time kernel of %s: none built for these sources (%s); numba loads it instead — "
            "'acf-bridge warm-up --estimator %s' builds it (needs a C compiler)", name, path.parent, name)
        return None
    except (OSError, ValueError) as exc:
        say("ahead-of-time kernel of %s: stamp %s unreadable (%s); numba loads the kernel instead", name,
            stamp_file, exc)
        return None
    want = _stamp(estimator_cls)
    if stamp.get("platform") != want["platform"]:
        say("ahead-of-time kernel of %s was built for another platform (%s, here %s); numba loads the kernel "
            "instead — 'acf-bridge warm-up --estimator %s' builds it here", name, stamp.get("platform"),
            want["platform"], name)
        return None
    if stamp != want:
        say("ahead-of-time kernel of %s is stale (built from other sources or for another signature); numba "
            "loads the kernel instead — 'acf-bridge warm-up --estimator %s' builds it again", name, name)
        return None
    try:
        loader = importlib.machinery.ExtensionFileLoader(module_name(name), str(path))
        spec = importlib.util.spec_from_file_location(module_name(name), path, loader=loader)
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
        for export in exports(estimator_cls):
            getattr(module, export)
    except (ImportError, OSError, AttributeError) as exc:
        say("ahead-of-time kernel of %s: cannot load %s (%s); numba loads the kernel instead", name, path, exc)
        return None
    log.debug("ahead-of-time kernel of %s loaded from %s", name, path)
    return module


def build(estimator_cls, base: Path | None = None) -> Path:
    """Build ``estimator_cls``'s batch kernel ahead of time into the kernel cache (``base``: another directory);
    the module's path. AheadOfTimeError says why it could not (no compiler, no writable cache, numba's refusal)."""
    name = estimator_cls.name
    path = module_path(name, base)
    if path is None:
        raise AheadOfTimeError(f"ahead-of-time kernel of {name}: no writable kernel cache directory — set "
                               "NUMBA_CACHE_DIR to a writable directory")
    functions = {export: (_jit.dispatcher(k), signature)  # numba imported: pycc needs its registries
                 for export, (k, signature) in exports(estimator_cls).items()}
    # an ``uncounted_kernel`` is built so too (every export of a module alike: pycc takes one set of flags)
    counted = {bool(d.targetoptions.get("_nrt", True)) for d, _ in functions.values()}
    if len(counted) != 1:
        raise AheadOfTimeError(f"ahead-of-time kernel of {name}: its exports mix counted and uncounted kernels; "
                               "declare them alike (estimators._jit)")
    counted = counted.pop()
    try:
        from numba.core import cpu
        from numba.core.errors import NumbaPendingDeprecationWarning

        with warnings.catch_warnings():  # the pending deprecation of numba.pycc (module docstring)
            warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
            from numba.pycc import CC
            import numba.pycc.compiler as pycc_compiler
    except ImportError as exc:
        raise AheadOfTimeError(f"ahead-of-time kernel of {name}: numba.pycc is not available ({exc}); numba "
                               "compiles the kernel at run time instead") from exc
    path.parent.mkdir(parents=True, exist_ok=True)
    build_dir = Path(tempfile.mkdtemp(prefix=f".build-{module_name(name)}-", dir=path.parent))
    t0 = time.monotonic()
    real_compile = pycc_compiler.compile_extra

    def compile_with_our_options(typingctx, targetctx, func, args, return_type, flags, locals, **kw):
        # numba.pycc compiles with default flags; the kernel's own (estimators._jit.OPTIONS) instead
        flags.error_model = _jit.OPTIONS["error_model"]
        flags.fastmath = cpu.FastMathOptions(set(_jit.OPTIONS["fastmath"]))
        flags.release_gil = bool(_jit.OPTIONS["nogil"])
        flags.nrt = counted
        return real_compile(typingctx, targetctx, func, args, return_type, flags, locals, **kw)

    try:
        with _build_lock:
            cc = CC(module_name(name), source_module=estimator_cls.__module__)
            cc.output_dir = str(build_dir)
            cc.target_cpu = "host"
            for export, (d, signature) in functions.items():
                cc.export(export, signature)(d.py_func)
            pycc_compiler.compile_extra = compile_with_our_options
            try:
                cc.compile()
            finally:
                pycc_compiler.compile_extra = real_compile
        built = build_dir / path.name
        if not built.is_file():
            raise AheadOfTimeError(f"ahead-of-time kernel of {name}: numba.pycc wrote no {built.name}")
        os.replace(built, path)  # whole: a replay never loads a half-written module
        fd, partial = tempfile.mkstemp(dir=path.parent, suffix=".partial")
        with os.fdopen(fd, "w") as f:
            json.dump(_stamp(estimator_cls), f)
        os.replace(partial, _stamp_path(path))
    except AheadOfTimeError:
        raise
    except Exception as exc:  # distutils' CompileError / LinkError, a missing compiler, numba's own errors
        text = " ".join(str(exc).split())[:400]
        raise AheadOfTimeError(
            f"ahead-of-time kernel of {name}: build failed ({type(exc).__name__}: {text}); a C compiler (gcc or "
            "clang, with the Python headers: python3-dev) is needed to build it — without it numba compiles the "
            "kernel at run time, as before") from exc
    finally:
        shutil.rmtree(build_dir, ignore_errors=True)
    log.info("ahead-of-time kernel of %s built in %.1f s: %s", name, time.monotonic() - t0, path)
    return path
