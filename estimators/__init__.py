"""acf-bridge's estimators: pure math, no I/O (docs/architecture.md).

``make(name, **params)`` builds an estimator by name; ``NAMES`` lists them, the default first. Each module
is imported only when its estimator is asked for, so that ``import estimators`` stays cheap.
"""
from __future__ import annotations

import hashlib
import importlib
import logging
import os
from pathlib import Path

__all__ = ["NAMES", "DEFAULT", "make", "estimator_class"]

log = logging.getLogger(__name__)


def _drop_stale_kernel_cache() -> None:
    """Delete numba's on-disk kernel cache when any source of this package changed.

    numba keys a cached kernel on its own file only: a kernel that inlines a helper from another module
    (every estimator uses ``_kernels``) would keep running the old helper after that module changed. So the
    cache is tied to a hash of all the package's sources here and dropped (recompiled) when it differs.
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return  # a relocated cache is the user's to manage
    here = Path(__file__).resolve().parent
    cache = here / "__pycache__"
    try:
        h = hashlib.sha256()
        for src in sorted(here.glob("*.py")):
            h.update(src.name.encode())
            h.update(src.read_bytes())
        digest = h.hexdigest()
        stamp = cache / "kernel-sources.sha256"
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(digest + "\n")
        log.debug("estimators: sources changed, numba kernel cache dropped")
    except OSError as exc:  # read-only install: numba then caches elsewhere or not at all
        log.debug("estimators: kernel cache check skipped (%s)", exc)


_drop_stale_kernel_cache()

# name -> module that defines the Estimator subclass whose ``name`` attribute is that name
_MODULES = {
    "acf": "estimators.acf",
    "acf-plus": "estimators.acf_plus",
    "acf-euler": "estimators.acf_euler",
    "pcf": "estimators.pcf",
    "tsekf": "estimators.tsekf",
    "cf": "estimators.cf",
    "accmag": "estimators.accmag",
    "gyro": "estimators.gyro",
}
NAMES: tuple[str, ...] = tuple(_MODULES)
DEFAULT = "acf"


def estimator_class(name: str):
    """The Estimator subclass registered as ``name``."""
    from .base import Estimator

    if name not in _MODULES:
        raise ValueError(f"unknown estimator {name!r}; choose one of {', '.join(NAMES)}")
    module = importlib.import_module(_MODULES[name])
    for obj in vars(module).values():
        if isinstance(obj, type) and issubclass(obj, Estimator) and getattr(obj, "name", None) == name:
            return obj
    raise ValueError(f"estimator {name!r}: module {_MODULES[name]} defines no Estimator with name = {name!r}")


def make(name: str = DEFAULT, **params):
    """A new estimator ``name`` with its default parameters overridden by ``params`` (validated)."""
    return estimator_class(name)(**params)
