"""The optional dependencies of the tooling, imported in one place so that a missing one says what to install.

``pip install acf-bridge`` brings what the daemon and ``replay`` of ``.npz``/``.bin``/``.csv`` recordings need.
Plots (matplotlib), HDF5 files (h5py: BROAD's ``.hdf5`` and MATLAB v7.3 ``.mat``) and PX4 logs (pyulog) are
in the ``sitl`` extra: ``pip install 'acf-bridge[sitl]'``.
"""
from __future__ import annotations

import importlib
from types import ModuleType

# importable module -> (the extra that brings it, what it is for)
EXTRAS: dict[str, tuple[str, str]] = {
    "matplotlib": ("sitl", "plots (PNG reports, Bode plots)"),
    "h5py": ("sitl", "HDF5 recordings (BROAD .hdf5, MATLAB v7.3 .mat)"),
    "pyulog": ("sitl", "PX4 ULog logs (.ulg)"),
}


class MissingExtra(ModuleNotFoundError):
    """An optional dependency is not installed; ``pip_install`` is the command that brings it."""

    def __init__(self, module: str, extra: str, purpose: str):
        self.pip_install = f"pip install 'acf-bridge[{extra}]'"
        super().__init__(f"{purpose} need {module}, which the plain install leaves out: {self.pip_install}",
                         name=module)


def require(module: str) -> ModuleType:
    """``importlib.import_module(module)``, or MissingExtra naming the ``pip install`` that brings it."""
    top = module.split(".")[0]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and exc.name.split(".")[0] == top and top in EXTRAS:
            extra, purpose = EXTRAS[top]
            raise MissingExtra(top, extra, purpose) from exc
        raise
