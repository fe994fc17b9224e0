"""An Xsens MTi emulated on a pseudo-terminal (``Emulator``), the driver's mirror; ``acf-bridge emulate``.

``core`` (the emulator and its thread), ``device`` (identity, state machine), ``playback`` (what plays
when), ``encoder`` (samples to frames), ``faults`` (the one ``Faults``), ``pty`` (the line)."""
from __future__ import annotations

from .core import DeviceProfile, Emulator, Faults, WriteLog
from .faults import parse_axis

__all__ = ["DeviceProfile", "Emulator", "Faults", "WriteLog", "parse_axis"]
