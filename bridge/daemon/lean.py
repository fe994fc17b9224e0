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
kernels are ready the daemon gives them back, in two steps:

1. ``madvise(MADV_PAGEOUT)`` (Linux ≥ 5.4) reclaims them from memory altogether. The kernel does that for
   file pages only when the process owns the file or may write it (mm/madvise.c, ``can_do_pageout``: against
   a page-cache side channel): the service's dynamic user, running a root-owned read-only install, gets
   success and nothing happens (156 MB resident streaming, measured as ``nobody`` on Linux 6.18; 88 MB as
   root).
2. ``madvise(MADV_DONTNEED)`` then unmaps this process's copies of what is left, allowed for any user: the
   pages stay in the page cache (clean and unmapped: the first the kernel reclaims) and no longer count in
   this process's VmRSS. Only on mappings that cannot hold data of their own: not writable, and with no
   anonymous (copied-on-write) page in them, so every page there is the file's own content and reading it
   again gives the same bytes. The data and relocation segments (written by the dynamic linker) are left.

Should LLVM run again (a kernel compiled later), its pages are read back from the file: slower, never wrong.
"""
from __future__ import annotations

import ctypes
import importlib
import logging
import sys

log = logging.getLogger(__name__)

_ALL_V1 = "pymavlink.dialects.v10.all"
MADV_DONTNEED = 4  # linux/mman.h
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


def _mappings(libraries: tuple[str, ...]) -> list[tuple[int, int, str, bool, str]]:
    """(start, end, permissions, holds anonymous pages, path) of each file mapping whose path contains one of
    ``libraries``, from /proc/self/smaps."""
    found: list[list] = []
    current = None
    with open("/proc/self/smaps") as f:
        for line in f:
            fields = line.split()
            if not fields:
                continue
            if not fields[0].endswith(":"):  # a mapping's header: address range, perms, offset, dev, inode, path
                current = None
                if len(fields) >= 6 and any(name in fields[5] for name in libraries):
                    start, end = (int(x, 16) for x in fields[0].split("-"))
                    current = [start, end, fields[1], False, fields[5]]
                    found.append(current)
            elif current is not None and fields[0] == "Anonymous:" and int(fields[1]) > 0:
                current[3] = True
    return [tuple(m) for m in found]


def release_compiler_pages(libraries: tuple[str, ...] = COMPILER_LIBRARIES) -> int:
    """Give back the resident pages of the libraries named (file-backed mappings whose path contains one of
    the names): reclaimed where the kernel allows (MADV_PAGEOUT), else unmapped from this process where that
    is safe (MADV_DONTNEED, see the module's docstring); the bytes of the mappings advised. 0 where the
    platform cannot (not Linux, a sandbox without madvise): nothing else changes."""
    try:
        maps = _mappings(libraries)
        madvise = ctypes.CDLL(None, use_errno=True).madvise
    except (OSError, AttributeError, ValueError) as exc:
        log.debug("cannot release compiler pages here: %s", exc)
        return 0
    madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    madvise.restype = ctypes.c_int
    advised = unmapped = 0
    for start, end, perms, has_anonymous, path in maps:
        if madvise(start, end - start, MADV_PAGEOUT) != 0:
            log.debug("madvise(MADV_PAGEOUT) on %s: errno %d", path, ctypes.get_errno())
        else:
            advised += end - start
        if "w" in perms or has_anonymous:
            continue  # data of its own (the dynamic linker's writes): never dropped
        if madvise(start, end - start, MADV_DONTNEED) != 0:
            log.debug("madvise(MADV_DONTNEED) on %s: errno %d; its pages stay resident", path, ctypes.get_errno())
            continue
        unmapped += end - start
    log.debug("compiler library mappings: %d MB advised to page out, %d MB of read-only file pages unmapped",
              advised >> 20, unmapped >> 20)
    return max(advised, unmapped)
