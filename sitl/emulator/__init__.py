"""An Xsens MTi emulated on a pseudo-terminal (``Emulator``), the driver's mirror; ``acf-bridge emulate``."""
from __future__ import annotations

from .core import DeviceProfile, Emulator, Faults, WriteLog

__all__ = ["DeviceProfile", "Emulator", "Faults", "WriteLog"]
