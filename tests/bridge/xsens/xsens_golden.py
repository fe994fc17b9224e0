"""Readers for the einride xsens-go golden files (tests/fixtures/xsens/*/output.golden, messages.golden)."""
from __future__ import annotations

import re
from pathlib import Path

# golden packet names -> the names of xbus.md that bridge.xsens uses
GOLDEN_NAMES = {"UTCTime": "UtcTime", "GNSSPVTData": "GnssPvtData", "GNSSSatInfo": "GnssSatInfo",
                "PositionECEF": "PositionEcef"}
GOLDEN_FORMATS = {"Float32": 0, "FP1220": 1, "FP1632": 2, "Float64": 3}
GOLDEN_COORDS = {"EastNorthUp": 0, "NorthEastDown": 4, "NorthWestUp": 8}
_ITEM = re.compile(r"^([A-Za-z]\w*):(.*)$")  # "X:0.5", "Lat:57.6"; a bare value has no key
_HEAD = re.compile(r"^(\w+)(?:\(([^)]*)\))?:$")


def read_output_golden(path: Path) -> list[list[dict]]:
    """Per frame, the list of packets: ``{"name", "format", "coord", "values": [(key or None, text)]}``."""
    frames: list[list[dict]] = []
    packets: list[dict] = []
    for line in path.read_text().splitlines():
        if not line.strip():
            if packets:
                frames.append(packets)
            packets = []
            continue
        if line.startswith("  "):
            item = line.strip()
            m = _ITEM.match(item)
            packets[-1]["values"].append((m.group(1), m.group(2)) if m else (None, item))
            continue
        m = _HEAD.match(line)
        assert m, f"unexpected golden line {line!r}"
        name, extra = m.group(1), m.group(2)
        fmt = coord = None
        for part in (extra.split(",") if extra else []):
            if part in GOLDEN_FORMATS:
                fmt = GOLDEN_FORMATS[part]
            elif part in GOLDEN_COORDS:
                coord = GOLDEN_COORDS[part]
            else:
                raise AssertionError(f"unknown golden qualifier {part!r}")
        packets.append({"name": GOLDEN_NAMES.get(name, name), "format": fmt, "coord": coord, "values": []})
    if packets:
        frames.append(packets)
    return frames


def read_messages_golden(path: Path) -> list[bytes]:
    return [bytes.fromhex(line.strip()) for line in path.read_text().splitlines() if line.strip()]


def recording_dirs(root: Path, *, require: bool = False) -> list[Path]:
    """The recording folders under root; with ``require``, at least one or an error (a parametrized test over
    an empty list is skipped without a word, and a loop over one passes: neither may happen silently)."""
    found = sorted(p for p in root.iterdir() if (p / "output.bin").is_file() and (p / "output.golden").is_file())
    if require and not found:
        raise FileNotFoundError(f"no recording folders (output.bin + output.golden) under {root}")
    return found
