"""``acf-bridge warm-up``: compile what the daemon needs before it is needed, then exit.

A first start otherwise spends tens of seconds (minutes on a Pi-class core) compiling the estimator's
numba kernel and generating the MAVLink dialect. ``warm-up`` does both for the configuration it is given
(the same ``--config`` and flags as ``run``), into the caches the daemon will read: the kernel cache
(``estimators/_cache.py``: ``$CACHE_DIRECTORY`` under systemd) and the dialect's module with its bytecode
(written even where ``PYTHONDONTWRITEBYTECODE`` is set: compiling 1.8 MB of generated source at every start
costs the daemon about 60 MB of memory). ``install-service`` runs it as the service's user, so the first
boot starts warm. It also builds the estimator's batch kernel ahead of time into the kernel cache
(``estimators._aot``), so that ``acf-bridge replay`` starts without numba: that needs a C compiler, and without
one warm-up says so in a warning and replay loads numba's kernel as before. ``--replay`` is kept for scripts.

A daemon that finds no warm-up for its estimator in the kernel cache (a ``warm/<name>.done`` marker beside the
kernels, written by warm-up and by every start that compiled; the directory is per source version, so an
upgrade starts cold) compiles in a child process (``compile_in_child``) and then loads the cached kernels
itself: LLVM's compile heap (about 330 MB here, never given back to the system within the process) goes with
the child, and the daemon streams at its warm resident size from its first start (issue 12 item 5).
"""
from __future__ import annotations

import importlib.util
import json
import logging
import py_compile
import subprocess
import sys
import time
from pathlib import Path

from . import config as config_mod

log = logging.getLogger(__name__)


def add_arguments(parser) -> None:
    config_mod.add_arguments(parser)
    parser.add_argument("--replay", action="store_true",
                        help="kept for scripts: the batch kernel `acf-bridge replay` uses is always compiled now (the "
                             "daemon runs a backlog of samples through it)")


def compile_estimator(estimator, batch: bool = False) -> float:
    """Run the estimator's kernels once (compiled, or loaded from the cache), then reset it; the seconds taken."""
    import numpy as np

    t0 = time.monotonic()
    estimator.update(np.zeros(3), np.array([0.0, 0.0, -9.81]), np.full(3, np.nan), 0.01)
    if batch:
        estimator.batch(np.zeros((2, 3)), np.tile([0.0, 0.0, -9.81], (2, 1)), None, 0.01)
    estimator.reset()
    return time.monotonic() - t0


def compile_daemon_kernels(estimator, per_read: bool = True) -> float:
    """What the daemon runs, compiled (or loaded from the cache) now: the estimator's step and batch kernels (a
    read's backlog goes through the batch one; replay runs it too), the sample clock's (bridge/daemon/clock.py),
    the monitoring pair's packer (``fastpath.load_pair_kernel``) and, with ``per_read``, the per-read path's
    (bridge/daemon/fastpath.py, bridge/xsens/fastread.py); the seconds taken."""
    from . import fastpath
    from .clock import load_kernels as load_clock_kernels

    t0 = time.monotonic()
    compile_estimator(estimator, batch=True)
    if per_read:
        fastpath.load_kernels()  # (the clock's and the pair's among them)
    else:
        load_clock_kernels()
        fastpath.load_pair_kernel()
    return time.monotonic() - t0


def dialect_bytecode():
    """The generated MAVLink dialect, loaded (generated if needed), with its ``.pyc`` written beside it if missing."""
    import os

    import mavlink_defs

    module = mavlink_defs.load()
    source = getattr(module, "__file__", None)
    if source and not os.path.exists(importlib.util.cache_from_source(source)):
        try:
            py_compile.compile(source, cfile=importlib.util.cache_from_source(source), doraise=True)
        except (OSError, py_compile.PyCompileError) as exc:
            log.warning("cannot write the bytecode of %s (%s): each start compiles it again (slower, more memory)",
                        source, exc)
    return module


def run(args) -> int:
    import estimators
    from estimators import _cache

    try:
        cfg = config_mod.load(args)
        t0 = time.monotonic()
        estimator = estimators.make(cfg.estimator, **cfg.estimator_params)
    except (config_mod.ConfigError, ValueError, TypeError) as exc:
        log.error("configuration error: %s", exc)
        return 2
    compile_daemon_kernels(estimator)
    aot = build_ahead_of_time(estimator)
    module = dialect_bytecode()
    mark_warm(cfg.estimator)
    cache_dir, origin = _cache.configure()
    log.info("warm: estimator %s (%s) ready in %.1f s, kernel cache %s (from %s); MAVLink dialect %s",
             cfg.estimator, "step and batch kernels" + (", batch ahead of time" if aot else ""),
             time.monotonic() - t0, cache_dir, origin, getattr(module, "__file__", "?"))
    return 0


def build_ahead_of_time(estimator) -> bool:
    """The estimator's batch kernel built ahead of time (``estimators._aot``: ``acf-bridge replay`` then starts
    without numba), unless built already for these sources and this platform; False, said in a warning, when it
    cannot be (no C compiler): replay then loads numba's kernel, as before."""
    import logging

    from estimators import _aot

    if _aot.load(type(estimator), why_level=logging.DEBUG) is not None:
        log.info("ahead-of-time kernel of %s: already built for these sources", estimator.name)
        return True
    try:
        _aot.build(type(estimator))
    except _aot.AheadOfTimeError as exc:
        log.warning("%s", exc)
        return False
    return True


def warm_marker(estimator_name: str) -> Path | None:
    """Where the marker of a finished warm-up of ``estimator_name`` lives (None: numba's default cache)."""
    from estimators import _cache

    directory = _cache.directory()
    return None if directory is None else directory / "warm" / f"{estimator_name}.done"


def is_warm(estimator_name: str) -> bool:
    marker = warm_marker(estimator_name)
    return marker is not None and marker.is_file()


def mark_warm(estimator_name: str) -> None:
    """Record that the kernels of ``estimator_name`` (and the daemon's per-read path) are in the cache."""
    marker = warm_marker(estimator_name)
    if marker is None:
        return
    try:
        marker.parent.mkdir(exist_ok=True)
        marker.touch()
    except OSError as exc:  # a cache we can read but not write: the next start compiles in a child again
        log.debug("cannot write the warm-up marker %s: %s", marker, exc)


def compile_in_child(estimator_name: str, params: dict) -> bool:
    """Compile the daemon's kernels into the cache in a child process (its output goes to our stderr: the
    journal); True when it succeeded. The child inherits the cache directory (``NUMBA_CACHE_DIR``)."""
    from estimators import _cache

    _cache.configure()
    command = [sys.executable, "-c", "from bridge.daemon.warmup import child_main; raise SystemExit(child_main())",
               estimator_name, json.dumps(params)]
    t0 = time.monotonic()
    try:
        done = subprocess.run(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    except OSError as exc:
        log.warning("cannot start a child to compile the kernels (%s): compiling in the daemon (more memory "
                    "until its next restart; `acf-bridge warm-up` avoids it)", exc)
        return False
    if done.returncode != 0:
        log.warning("compiling the kernels in a child failed (exit status %d, its error above): compiling in the "
                    "daemon (more memory until its next restart)", done.returncode)
        return False
    log.info("kernels of %s compiled in a child process in %.1f s", estimator_name, time.monotonic() - t0)
    return True


def child_main(argv: list[str] | None = None) -> int:
    """``compile_in_child``'s process: build the estimator, run its step and batch kernels and the per-read
    path's once (compiled into the cache), mark the cache warm."""
    import estimators

    name, params_json = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.WARNING, format="acf-bridge warm-up child: %(message)s")
    compile_daemon_kernels(estimators.make(name, **json.loads(params_json)))
    mark_warm(name)
    return 0
