"""Keep the daemon's memory to what it uses (issue 12: ≤ 150 MB resident while streaming).

``pymavlink.mavutil`` imports pymavlink's whole MAVLink 1 "all" dialect when it is first imported (for
pyinstaller's sake) and makes it its default: about 28 MB resident, for messages the daemon never builds or
parses (it packs and parses with the project's dialect, ``mavlink_defs``: common.xml + ACF_STATUS). Before
mavutil is first imported, ``lean_pymavlink(dialect)`` puts the project's dialect in that module's place, so
mavutil's own default parser (unused by the daemon) is ours too. Where mavutil is already loaded (tests that
run the daemon in-process), nothing changes.
"""
from __future__ import annotations

import importlib
import logging
import sys

log = logging.getLogger(__name__)

_ALL_V1 = "pymavlink.dialects.v10.all"


def lean_pymavlink(dialect) -> bool:
    """Stand the project's dialect in for pymavlink's "all" dialect; True if done (mavutil not loaded yet)."""
    if "pymavlink.mavutil" in sys.modules or _ALL_V1 in sys.modules:
        return False
    package = importlib.import_module("pymavlink.dialects.v10")
    sys.modules[_ALL_V1] = dialect
    setattr(package, "all", dialect)
    log.debug("pymavlink: %s replaced by the project's dialect %s", _ALL_V1, dialect.__name__)
    return True
