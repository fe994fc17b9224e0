"""Keep the daemon's memory to what it uses (issue 12: ≤ 150 MB resident while streaming).

``pymavlink.mavutil`` imports pymavlink's whole MAVLink 1 "all" dialect when it is first imported (for
pyinstaller's sake) and makes it its default: about 28 MB resident, for messages the daemon never builds or
parses (it packs and parses with the project's dialect, ``mavlink_defs``: common.xml + ACF_STATUS). Before
mavutil is first imported, ``lean_pymavlink(dialect)`` puts the project's dialect in that module's place, so
mavutil's own default parser (unused by the daemon) is ours too. Where mavutil is already loaded (tests that
run the daemon in-process), nothing changes.

``release_compiler_pages()``: numba compiles and links its kernels with LLVM (llvmlite's
``libllvmlite.so``, 179 MB on disk), and loading even a cached kernel touches about 90 MB of that library's
pages; once the kernels are loaded, a call goes from numba's C dispatcher straight to the machine code and
LLVM is not run again. Those pages are clean file-backed memory the kernel could reclaim anyway under
pressure, but they count in VmRSS (and on a small board they push out pages that are used); after the
kernels are ready the daemon asks the kernel to reclaim them now (``madvise(MADV_PAGEOUT)``, Linux ≥ 5.4).
Should LLVM run again (a kernel compiled later), its pages are read back from the file: slower, never wrong.
"""
from __future__ import annotations

import ctypes
import importlib
import logging
import sys

log = logging.getLogger(__name__)

_ALL_V1 = "pymavlink.dialects.v10.all"
MADV_PAGEOUT = 21  # linux/mman.h, since Linux 5.4
COMPILER_LIBRARIES = ("libllvmlite",)  # file names of libraries that only compiling and linking kernels uses


def lean_pymavlink(dialect) -> bool:
    """Stand the project's dialect in for pymavlink's "all" dialect; True if done (mavutil not loaded yet)."""
    if "pymavlink.mavutil" in sys.modules or _ALL_V1 in sys.modules:
        return False
    package = importlib.import_module("pymavlink.dialects.v10")
    sys.modules[_ALL_V1] = dialect
    setattr(package, "all", dialect)
    log.debug("pymavlink: %s replaced by the project's dialect %s", _ALL_V1, dialect.__name__)
    return True


def release_compiler_pages(libraries: tuple[str, ...] = COMPILER_LIBRARIES) -> int:
    """Ask the kernel to reclaim the resident pages of the libraries named (file-backed mappings whose path
    contains one of the names); the bytes of the mappings advised. 0 where the platform cannot (not Linux,
    a kernel before 5.4, a sandbox without madvise): nothing else changes."""
    try:
        with open("/proc/self/maps") as f:
            maps = f.read().splitlines()
        madvise = ctypes.CDLL(None, use_errno=True).madvise
    except (OSError, AttributeError) as exc:
        log.debug("cannot release compiler pages here: %s", exc)
        return 0
    madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    madvise.restype = ctypes.c_int
    advised = 0
    for line in maps:
        fields = line.split(maxsplit=5)
        if len(fields) < 6 or not any(name in fields[5] for name in libraries):
            continue
        start, end = (int(x, 16) for x in fields[0].split("-"))
        if madvise(start, end - start, MADV_PAGEOUT) != 0:
            log.debug("madvise(MADV_PAGEOUT) on %s: errno %d; its pages stay resident", fields[5],
                      ctypes.get_errno())
            return advised
        advised += end - start
    log.debug("asked the kernel to reclaim %d MB of compiler library mappings", advised >> 20)
    return advised
