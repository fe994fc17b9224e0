"""MTData2 (MID 0x36): packets ``data id u16, size u8, payload`` (MT0101P, "MTData2"; ../shared/docs/xbus.md).

The data id's low nibble carries the number format (bits 0–1: float32, fixed 12.20, fixed 16.32, float64)
and the coordinate system (bits 2–3: ENU, NED, NWU); ``id & 0xFFF0`` names the packet. Decoded values are
plain Python: an ``int`` or ``float`` for one number, a tuple of floats for a vector, a ``dict`` for a
composite (``UtcTime``, ``LatLon``, the GNSS packets) and ``bytes`` for a packet this module does not know,
keyed by ``"0xID"`` (its full data id). Values keep the wire's precision: a float32 decodes to the exact
float64 of that float32, a 16.32 fixed-point value to the exact float64 of its 48 bits.

The encoders are the device side, for the emulator (``sitl.emulator``) and the round-trip tests.
"""
from __future__ import annotations

import logging
import struct
from typing import Any, Iterable, NamedTuple

from . import codec
from .messages import MTDATA2

log = logging.getLogger(__name__)

# number formats (bits 0–1) and coordinate systems (bits 2–3) of a data id
FLOAT32, FP1220, FP1632, FLOAT64 = 0, 1, 2, 3
ENU, NED, NWU = 0x0, 0x4, 0x8
FORMAT_NAMES = {FLOAT32: "Float32", FP1220: "FP1220", FP1632: "FP1632", FLOAT64: "Float64"}
COORD_NAMES = {ENU: "ENU", NED: "NED", NWU: "NWU"}
_FORMAT_BY_NAME = {"float32": FLOAT32, "fp1220": FP1220, "fp1632": FP1632, "float64": FLOAT64}
_COORD_BY_NAME = {"enu": ENU, "ned": NED, "nwu": NWU}
_NUMBER_SIZE = {FLOAT32: 4, FP1220: 4, FP1632: 6, FLOAT64: 8}
_2P20 = float(1 << 20)
_2P32 = float(1 << 32)

# kind of payload: "num" (N numbers in the id's format), "u8"/"u16"/"u32" integers, or a composite
# group id -> (name, kind, count of numbers)
PACKETS: dict[int, tuple[str, str, int]] = {
    0x0810: ("Temperature", "num", 1),
    0x1010: ("UtcTime", "utc", 0),
    0x1020: ("PacketCounter", "u16", 0),
    0x1030: ("Itow", "u32", 0),  # GNSS time of week, ms
    0x1040: ("GnssAge", "u8", 0),
    0x1050: ("PressureAge", "u8", 0),
    0x1060: ("SampleTimeFine", "u32", 0),
    0x1070: ("SampleTimeCoarse", "u32", 0),
    0x1090: ("PacketCounter8", "u8", 0),
    0x10A0: ("SampleTime64", "u64", 0),
    0x2010: ("Quaternion", "num", 4),
    0x2020: ("RotationMatrix", "num", 9),
    0x2030: ("EulerAngles", "num", 3),
    0x3010: ("BaroPressure", "u32", 0),
    0x4010: ("DeltaV", "num", 3),
    0x4020: ("Acceleration", "num", 3),
    0x4030: ("FreeAcceleration", "num", 3),
    0x4040: ("AccelerationHR", "num", 3),
    0x5010: ("AltitudeMsl", "num", 1),
    0x5020: ("AltitudeEllipsoid", "num", 1),
    0x5030: ("PositionEcef", "num", 3),
    0x5040: ("LatLon", "latlon", 2),
    0x7010: ("GnssPvtData", "pvt", 0),
    0x7020: ("GnssSatInfo", "satinfo", 0),
    0x8020: ("RateOfTurn", "num", 3),
    0x8030: ("DeltaQ", "num", 4),
    0x8040: ("RateOfTurnHR", "num", 3),
    0xA010: ("RawAccGyrMagTemp", "raw10", 0),  # id bit 0: signed values
    0xA020: ("RawGyroTemp", "u16x3", 0),
    0xB010: ("AnalogIn1", "u16", 0),
    0xB020: ("AnalogIn2", "u16", 0),
    0xC020: ("MagneticField", "num", 3),
    0xC030: ("MagneticFieldCorrected", "num", 3),
    0xD010: ("VelocityXYZ", "num", 3),
    0xE010: ("StatusByte", "u8", 0),
    0xE020: ("StatusWord", "u32", 0),
    0xE080: ("DeviceId", "u32", 0),
    0xE090: ("LocationId", "u16", 0),
}
GROUP_BY_NAME: dict[str, int] = {name: gid for gid, (name, _, _) in PACKETS.items()}
# the group ids the driver and the emulator name in code (``data_id & 0xFFF0``)
TEMPERATURE = GROUP_BY_NAME["Temperature"]
UTC_TIME = GROUP_BY_NAME["UtcTime"]
PACKET_COUNTER = GROUP_BY_NAME["PacketCounter"]
SAMPLE_TIME_FINE = GROUP_BY_NAME["SampleTimeFine"]
SAMPLE_TIME_COARSE = GROUP_BY_NAME["SampleTimeCoarse"]
QUATERNION = GROUP_BY_NAME["Quaternion"]
ACCELERATION = GROUP_BY_NAME["Acceleration"]
ACCELERATION_HR = GROUP_BY_NAME["AccelerationHR"]
RATE_OF_TURN = GROUP_BY_NAME["RateOfTurn"]
RATE_OF_TURN_HR = GROUP_BY_NAME["RateOfTurnHR"]
MAGNETIC_FIELD = GROUP_BY_NAME["MagneticField"]
STATUS_BYTE = GROUP_BY_NAME["StatusByte"]
STATUS_WORD = GROUP_BY_NAME["StatusWord"]
EVERY_SAMPLE = 0xFFFF  # SetOutputConfiguration rate: output with every sample
GROUP_MASK = 0xFFF0  # data id & GROUP_MASK: the packet, without format and coordinate bits
STATUS_SELFTEST_OK_FILTER_VALID = 0x3  # StatusWord / StatusByte bits 0 and 1


def group(did: int) -> int:
    """The packet a data id names, without its format and coordinate bits."""
    return did & GROUP_MASK

# u-blox NAV-PVT as the MTi forwards it (MT0101P, "GnssPvtData"): field name, struct code
_PVT_FIELDS = (
    ("itow", "I"), ("year", "H"), ("month", "B"), ("day", "B"), ("hour", "B"), ("min", "B"), ("sec", "B"),
    ("valid", "B"), ("tAcc", "I"), ("nano", "i"), ("fixType", "B"), ("flags", "B"), ("numSV", "B"),
    ("reserved1", "B"), ("lon", "i"), ("lat", "i"), ("height", "i"), ("hMSL", "i"), ("hAcc", "I"),
    ("vAcc", "I"), ("velN", "i"), ("velE", "i"), ("velD", "i"), ("gSpeed", "i"), ("headMot", "i"),
    ("sAcc", "I"), ("headAcc", "I"), ("headVeh", "i"), ("gdop", "H"), ("pdop", "H"), ("tdop", "H"),
    ("vdop", "H"), ("hdop", "H"), ("ndop", "H"), ("edop", "H"),
)
_PVT = struct.Struct(">" + "".join(code for _, code in _PVT_FIELDS))
_PVT_NAMES = tuple(name for name, _ in _PVT_FIELDS)
_SAT_HEAD = struct.Struct(">IBBBB")  # itow, numSvs, res1, res2, res3
_SAT = struct.Struct(">BBBB")  # gnssId, svId, cno, flags
_UTC = struct.Struct(">IHBBBBBB")
_UTC_NAMES = ("ns", "year", "month", "day", "hour", "minute", "second", "flags")
_U8, _U16, _U32, _U64 = struct.Struct(">B"), struct.Struct(">H"), struct.Struct(">I"), struct.Struct(">Q")
_RAW10 = {0: struct.Struct(">10H"), 1: struct.Struct(">10h")}
_U16X3 = struct.Struct(">3H")
_HEADER = struct.Struct(">HB")


class Packet(NamedTuple):
    """One MTData2 packet: its full data id (format and coordinate bits included), name, decoded value."""

    data_id: int
    name: str
    value: Any


def data_id(name: str, fmt: str | int = FLOAT32, coord: str | int = ENU) -> int:
    """The full data id of a packet name, e.g. ``data_id("Quaternion", "float64", "NED") == 0x2017``."""
    try:
        group = GROUP_BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown MTData2 packet {name!r}: known are {sorted(GROUP_BY_NAME)}") from None
    if PACKETS[group][1] not in ("num", "latlon"):
        return group
    f = _FORMAT_BY_NAME[fmt.lower()] if isinstance(fmt, str) else int(fmt)
    c = _COORD_BY_NAME[coord.lower()] if isinstance(coord, str) else int(coord)
    return group | f | c


def number_format(did: int) -> int:
    return did & 0x3


def coordinate_system(did: int) -> int:
    return did & 0xC


def packet_name(did: int) -> str:
    spec = PACKETS.get(did & 0xFFF0)
    return spec[0] if spec is not None else f"0x{did:04X}"


# ---------------------------------------------------------------------------------------------- decode
def _number_decoder(fmt: int, count: int, size: int):
    if _NUMBER_SIZE[fmt] * count != size:
        return None
    if fmt == FLOAT32:
        s = struct.Struct(f">{count}f")
        unpack = s.unpack_from
        if count == 1:
            return lambda buf, off: unpack(buf, off)[0]
        return unpack
    if fmt == FLOAT64:
        s = struct.Struct(f">{count}d")
        unpack = s.unpack_from
        if count == 1:
            return lambda buf, off: unpack(buf, off)[0]
        return unpack
    if fmt == FP1220:
        unpack = struct.Struct(f">{count}i").unpack_from
        if count == 1:
            return lambda buf, off: unpack(buf, off)[0] / _2P20
        return lambda buf, off: tuple(v / _2P20 for v in unpack(buf, off))
    # FP1632: per number 4 bytes of fraction (u32) then 2 bytes of signed integer part
    unpack = struct.Struct(">" + "Ih" * count).unpack_from

    def fp1632(buf, off):
        raw = unpack(buf, off)
        vals = tuple(raw[k + 1] + raw[k] / _2P32 for k in range(0, 2 * count, 2))
        return vals[0] if count == 1 else vals

    return fp1632


def _raw10_dict(v):
    return {"acc": v[0:3], "gyr": v[3:6], "mag": v[6:9], "temp": v[9]}


def _decode_utc(buf, off):
    return dict(zip(_UTC_NAMES, _UTC.unpack_from(buf, off)))


def _decode_pvt(buf, off):
    return dict(zip(_PVT_NAMES, _PVT.unpack_from(buf, off)))


def _satinfo_decoder(size: int):
    if size < _SAT_HEAD.size or (size - _SAT_HEAD.size) % _SAT.size:
        return None
    n = (size - _SAT_HEAD.size) // _SAT.size

    def decode(buf, off):
        itow, num, r1, r2, r3 = _SAT_HEAD.unpack_from(buf, off)
        sats = [
            dict(zip(("gnssId", "svId", "cno", "flags"), _SAT.unpack_from(buf, off + _SAT_HEAD.size + 4 * k)))
            for k in range(n)
        ]
        return {"itow": itow, "numSvs": num, "res1": r1, "res2": r2, "res3": r3, "satellites": sats}

    return decode


def _make_decoder(did: int, size: int):
    """(name, decode(buf, offset) -> value) for a data id and payload size, or None if they disagree."""
    spec = PACKETS.get(did & 0xFFF0)
    if spec is None:
        return None
    name, kind, count = spec
    fn = None
    if kind == "num":
        fn = _number_decoder(did & 3, count, size)
    elif kind == "latlon":
        pair = _number_decoder(did & 3, 2, size)
        if pair is not None:
            fn = lambda buf, off: dict(zip(("lat", "lon"), pair(buf, off)))  # noqa: E731
    elif kind == "u8" and size == 1:
        fn = lambda buf, off: buf[off]  # noqa: E731
    elif kind == "u16" and size == 2:
        fn = lambda buf, off: _U16.unpack_from(buf, off)[0]  # noqa: E731
    elif kind == "u32" and size == 4:
        fn = lambda buf, off: _U32.unpack_from(buf, off)[0]  # noqa: E731
    elif kind == "u64" and size == 8:
        fn = lambda buf, off: _U64.unpack_from(buf, off)[0]  # noqa: E731
    elif kind == "raw10" and size == 20:
        unpack10 = _RAW10[did & 1].unpack_from
        fn = lambda buf, off: _raw10_dict(unpack10(buf, off))  # noqa: E731
    elif kind == "u16x3" and size == 6:
        fn = _U16X3.unpack_from
    elif kind == "utc" and size == _UTC.size:
        fn = _decode_utc
    elif kind == "pvt" and size == _PVT.size:
        fn = _decode_pvt
    elif kind == "satinfo":
        fn = _satinfo_decoder(size)
    if fn is None:
        log.debug("MTData2 packet 0x%04X (%s) has %d bytes, not its documented size: kept raw", did, name, size)
        return None
    return name, fn


_DECODERS: dict[int, tuple[str, Any] | None] = {}  # key: data id << 8 | size


def _decoder(did: int, size: int):
    key = did << 8 | size
    try:
        return _DECODERS[key]
    except KeyError:
        dec = _DECODERS[key] = _make_decoder(did, size)
        return dec


def iter_packets(data: bytes):
    """Yield ``Packet``s in wire order. Unknown or odd-sized packets come as raw bytes named ``0xID``;
    a packet that runs past the end of the message ends the iteration with a raw ``Truncated`` packet."""
    n = len(data)
    off = 0
    unpack_header = _HEADER.unpack_from
    while off + 3 <= n:
        did, size = unpack_header(data, off)
        off += 3
        if off + size > n:
            log.debug("MTData2 packet 0x%04X claims %d bytes, %d remain: message truncated", did, size, n - off)
            yield Packet(did, "Truncated", bytes(data[off - 3 :]))
            return
        dec = _DECODERS.get(did << 8 | size, 0)
        if dec == 0:
            dec = _decoder(did, size)
        if dec is None:
            yield Packet(did, f"0x{did:04X}", bytes(data[off : off + size]))
        else:
            yield Packet(did, dec[0], dec[1](data, off))
        off += size
    if off != n:
        yield Packet(0, "Truncated", bytes(data[off:]))


def parse(data: bytes) -> list[Packet]:
    return list(iter_packets(data))


class _Layout(NamedTuple):
    """A whole message of fixed-size packets read by one struct: a device repeats its layout every sample."""

    unpack: Any  # struct.Struct.unpack_from of headers and payloads
    headers: Any  # operator.itemgetter of the header values in the unpacked tuple
    expected: tuple  # those values
    names: tuple  # the packet names, in order
    values: Any  # tuple of the unpacked tuple -> tuple of each packet's value (a scalar, or a tuple slice)


_LAYOUTS: dict[tuple[int, bytes], _Layout | None] = {}
_MAX_LAYOUTS = 64  # garbage that passed a checksum must not grow the cache without bound
_FIXED_CODES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q"}


def _compile_layout(data: bytes) -> _Layout | None:
    import operator

    code, header_idx, expected, fields = [">"], [], [], []
    n, off, k = len(data), 0, 0
    while off < n:
        if off + 3 > n:
            return None
        did, size = _HEADER.unpack_from(data, off)
        spec = PACKETS.get(did & 0xFFF0)
        if spec is None or off + 3 + size > n:
            return None
        name, kind, count = spec
        if kind == "num" and did & 3 in (FLOAT32, FLOAT64) and _NUMBER_SIZE[did & 3] * count == size:
            item, items = ("f" if did & 3 == FLOAT32 else "d"), count
        elif kind in _FIXED_CODES and struct.calcsize(">" + _FIXED_CODES[kind]) == size:
            item, items = _FIXED_CODES[kind], 1
        else:
            return None
        code.append(f"HB{items}{item}")
        header_idx += [k, k + 1]
        expected += [did, size]
        fields.append((name, k + 2, k + 2 + items, items == 1))
        k += 2 + items
        off += 3 + size
    if not fields:
        return None
    # one C call picks every packet's value (itemgetter takes slices too): no per-field Python per message
    picks = [k if scalar else slice(a, b) for _, a, b, scalar in fields for k in (a,)]
    pick = operator.itemgetter(*picks)
    values = pick if len(picks) > 1 else (lambda vals: (pick(vals),))
    return _Layout(struct.Struct("".join(code)).unpack_from, operator.itemgetter(*header_idx), tuple(expected),
                   tuple(name for name, *_ in fields), values)


def decode(data: bytes) -> dict[str, Any]:
    """MTData2 data -> ``{packet name: value}`` (the names of xbus.md; unknown ids as ``"0xID": bytes``)."""
    key = (len(data), bytes(data[:3]))
    layout = _LAYOUTS.get(key, 0)
    if layout == 0 and len(_LAYOUTS) < _MAX_LAYOUTS:
        layout = _LAYOUTS[key] = _compile_layout(data)
    if layout:
        vals = layout.unpack(data)
        if layout.headers(vals) == layout.expected:  # the same layout as the message it was compiled for
            return dict(zip(layout.names, layout.values(vals)))
    return _decode_packets(data)


def _decode_packets(data: bytes) -> dict[str, Any]:
    out: dict[str, Any] = {}
    n = len(data)
    off = 0
    unpack_header = _HEADER.unpack_from
    decoders = _DECODERS
    while off + 3 <= n:
        did, size = unpack_header(data, off)
        off += 3
        if off + size > n:
            out["Truncated"] = bytes(data[off - 3 :])
            return out
        dec = decoders.get(did << 8 | size, 0)
        if dec == 0:
            dec = _decoder(did, size)
        if dec is None:
            out[f"0x{did:04X}"] = bytes(data[off : off + size])
        else:
            out[dec[0]] = dec[1](data, off)
        off += size
    if off != n:
        out["Truncated"] = bytes(data[off:])
    return out


# ---------------------------------------------------------------------------------------------- encode
def _encode_numbers(fmt: int, values, count: int) -> bytes:
    vals = (values,) if count == 1 and not isinstance(values, (tuple, list)) else tuple(values)
    if len(vals) != count:
        raise ValueError(f"expected {count} numbers, got {len(vals)}")
    if fmt == FLOAT32:
        return struct.pack(f">{count}f", *vals)
    if fmt == FLOAT64:
        return struct.pack(f">{count}d", *vals)
    if fmt == FP1220:
        ints = [max(-(1 << 31), min((1 << 31) - 1, round(v * _2P20))) for v in vals]
        return struct.pack(f">{count}i", *ints)
    out = bytearray()
    for v in vals:
        x = max(-(1 << 47), min((1 << 47) - 1, round(v * _2P32)))
        out += struct.pack(">Ih", x & 0xFFFFFFFF, x >> 32)
    return bytes(out)


def encode_value(did: int, value: Any) -> bytes:
    """The payload of one packet (the inverse of its decoder)."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    spec = PACKETS.get(did & 0xFFF0)
    if spec is None:
        raise ValueError(f"MTData2 data id 0x{did:04X} is unknown: pass its payload as bytes")
    name, kind, count = spec
    if kind == "num":
        return _encode_numbers(did & 3, value, count)
    if kind == "latlon":
        pair = (value["lat"], value["lon"]) if isinstance(value, dict) else value
        return _encode_numbers(did & 3, pair, 2)
    if kind == "u8":
        return _U8.pack(value)
    if kind == "u16":
        return _U16.pack(value)
    if kind == "u32":
        return _U32.pack(value)
    if kind == "u64":
        return _U64.pack(value)
    if kind == "raw10":
        return _RAW10[did & 1].pack(*value["acc"], *value["gyr"], *value["mag"], value["temp"])
    if kind == "u16x3":
        return _U16X3.pack(*value)
    if kind == "utc":
        return _UTC.pack(*(value[k] for k in _UTC_NAMES))
    if kind == "pvt":
        return _PVT.pack(*(value[k] for k in _PVT_NAMES))
    if kind == "satinfo":
        sats = value.get("satellites", [])
        head = _SAT_HEAD.pack(value["itow"], value["numSvs"], value.get("res1", 0), value.get("res2", 0),
                              value.get("res3", 0))
        return head + b"".join(_SAT.pack(s["gnssId"], s["svId"], s["cno"], s["flags"]) for s in sats)
    raise AssertionError(kind)


def _fast_encoder(did: int):
    """header + payload in one precompiled struct for float32/float64 vectors and integers, else None."""
    spec = PACKETS.get(did & 0xFFF0)
    if spec is None:
        return None
    _, kind, count = spec
    if kind == "num" and did & 3 in (FLOAT32, FLOAT64):
        code = "f" if did & 3 == FLOAT32 else "d"
        pack = struct.Struct(f">HB{count}{code}").pack
        size = count * (4 if code == "f" else 8)
        if count == 1:
            return lambda v: pack(did, size, v)
        return lambda v: pack(did, size, *v)
    if kind in ("u8", "u16", "u32"):
        code, size = {"u8": ("B", 1), "u16": ("H", 2), "u32": ("I", 4)}[kind]
        pack = struct.Struct(f">HB{code}").pack
        return lambda v: pack(did, size, v)
    return None


_ENCODERS: dict[int, Any] = {}


def encode_packets(packets: Iterable[tuple[int, Any]] | Iterable[Packet]) -> bytes:
    """MTData2 data from ``(data id, value)`` pairs (or ``Packet``s), in the order given."""
    out = bytearray()
    encoders = _ENCODERS
    for item in packets:
        did, value = (item.data_id, item.value) if isinstance(item, Packet) else item
        fast = encoders.get(did, 0)
        if fast == 0:
            fast = encoders[did] = _fast_encoder(did)
        if fast is not None and not isinstance(value, (bytes, bytearray, memoryview)):
            try:
                out += fast(value)
                continue
            except (struct.error, TypeError):
                pass  # wrong count or type: the general path says what is wrong
        payload = encode_value(did, value)
        if len(payload) > 255:
            raise ValueError(f"MTData2 packet 0x{did:04X} payload of {len(payload)} bytes exceeds 255")
        out += _HEADER.pack(did, len(payload))
        out += payload
    return bytes(out)


def encode_frame(packets: Iterable[tuple[int, Any]] | Iterable[Packet]) -> bytes:
    """A complete MTData2 frame (MID 0x36) ready to write to the wire."""
    return codec.encode(MTDATA2, encode_packets(packets))


def to_jsonable(value: Any) -> Any:
    """Values as JSON wants them: tuples as lists, raw bytes as a hex string."""
    if isinstance(value, (bytes, bytearray)):
        return value.hex()
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, dict):
        return {k: to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list):
        return [to_jsonable(v) for v in value]
    return value
