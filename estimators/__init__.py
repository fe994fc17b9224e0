"""acf-bridge's estimators: pure math, no I/O (docs/architecture.md).

``make(name, **params)`` builds an estimator by name; ``NAMES`` lists them, the default first. Each module
is imported only when its estimator is asked for, so that ``import estimators`` stays cheap.
"""
from __future__ import annotations

import importlib
import logging

from . import _cache

__all__ = ["NAMES", "DEFAULT", "make", "estimator_class"]

log = logging.getLogger(__name__)

# numba's kernel cache: a directory named by these sources' digest, outside the install (estimators/_cache.py).
# Chosen here, before any kernel module imports numba.
_cache.configure()

# name -> module that defines the Estimator subclass whose ``name`` attribute is that name
_MODULES = {
    "acf": "estimators.acf",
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
