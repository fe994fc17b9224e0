"""MAVLink 2 on the wire: safe field values and a fast frame packer for the per-sample messages.

Safe values (issue 13: no value from a sensor may end the process). ``struct.pack('<f', 1e39)`` raises
``OverflowError``, an integer outside its field's range raises ``struct.error``: a value computed from a
hostile sensor sample must not reach ``struct`` like that. ``f32`` clamps a finite float to ±FLT_MAX (NaN and
±inf pack as they are: NaN is MAVLink's "unknown"), ``clamp_int`` an integer to its field's range, and
``sanitize`` does both to every field of a pymavlink message, from the dialect's own field types. The links
call ``sanitize`` on a message whose packing failed and send it again, so no message, present or future, can
raise out of the send path.

Fast packing (issue 12 item 6). pymavlink builds a message object, a header object and several bytearrays per
message; the daemon sends the same three messages at up to the sensor rate. ``FramePacker`` packs one message
id straight from a tuple of values in wire order (the dialect's ``ordered_fieldnames``, checked at start)
with the dialect's own ``struct`` layout and CRC extra, MAVLink 2 framing (payload truncation of trailing
zeros, CRC-16/MCRF4XX, the optional 13-byte signature) as the MAVLink guide's "Serialization" and "Message
signing" pages describe it, using the sequence number and signing state of the pymavlink ``MAVLink`` object
of the source it sends as (so both paths share one sequence per source and one signing timestamp). A test
checks its frames are byte-identical to pymavlink's.
"""
from __future__ import annotations

import hashlib
import logging
import math
import struct

import numpy as np

from estimators.angles import wrap_pi

from . import fastpath
from .fastpath import CRC_BYTES, HEADER_BYTES, PROTOCOL_MARKER_V2
from .signing import IFLAG_SIGNED, SIGNATURE_LEN

log = logging.getLogger(__name__)

FLT_MAX = 3.4028234663852886e38
PROTOCOL_MARKER_V1 = 0xFE
V1_OVERHEAD_BYTES = 8  # MAVLink 1: a 6-byte header and the 2-byte CRC around the payload
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, msgid lo16, msgid hi8
_CRC = struct.Struct("<H")
_SIGN_TS = struct.Struct("<BQ")  # link id, 48-bit timestamp (the low 6 bytes of a u64)

_INT_RANGES = {
    "int8_t": (-(1 << 7), (1 << 7) - 1), "uint8_t": (0, (1 << 8) - 1),
    "int16_t": (-(1 << 15), (1 << 15) - 1), "uint16_t": (0, (1 << 16) - 1),
    "int32_t": (-(1 << 31), (1 << 31) - 1), "uint32_t": (0, (1 << 32) - 1),
    "int64_t": (-(1 << 63), (1 << 63) - 1), "uint64_t": (0, (1 << 64) - 1),
    "uint8_t_mavlink_version": (0, 255),
}

try:  # pymavlink uses the same native CRC when it is installed (a dependency of this package)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - fastcrc missing: pymavlink's own (slow) implementation
    from pymavlink.generator.mavcrc import x25crc as _X25

    def _mcrf4xx(data: bytes) -> int:
        return _X25(data).crc


def f32(x: float) -> float:
    """``x`` as a float32 field can carry it: finite values clamped to ±FLT_MAX, NaN and ±inf kept."""
    if -FLT_MAX <= x <= FLT_MAX or x != x:
        return x
    if math.isinf(x):
        return x
    return math.copysign(FLT_MAX, x)


def clamp_int(x, lo: int, hi: int) -> int:
    """``x`` as an integer field of range ``lo..hi`` can carry it (NaN: ``lo``)."""
    try:
        v = int(x)
    except (ValueError, OverflowError, TypeError):
        return lo if not (isinstance(x, float) and x > 0) else hi
    return lo if v < lo else hi if v > hi else v


def _safe(value, ftype: str):
    if ftype in ("float", "double"):
        try:
            v = float(value)
        except (TypeError, ValueError):
            return math.nan
        return f32(v) if ftype == "float" else v
    rng = _INT_RANGES.get(ftype)
    if rng is not None:
        return clamp_int(value, *rng)
    return value  # char arrays: text, packed as bytes


def sanitize(msg) -> None:
    """Clamp every numeric field of a pymavlink message into what its wire type can carry."""
    for name, ftype, length in zip(msg.fieldnames, msg.fieldtypes, _lengths_by_name(msg)):
        if ftype == "char":
            continue
        value = getattr(msg, name)
        setattr(msg, name, [_safe(v, ftype) for v in value] if length else _safe(value, ftype))


def _lengths_by_name(msg) -> list[int]:
    # array_lengths is in the order of ordered_fieldnames; fieldtypes in the order of fieldnames
    by_name = dict(zip(msg.ordered_fieldnames, msg.array_lengths))
    return [by_name.get(n, 0) for n in msg.fieldnames]


class FramePacker:
    """Packs one message id from values in wire order (``ordered_fieldnames``, arrays flattened)."""

    def __init__(self, dialect, name: str, wire_order: tuple[str, ...]):
        cls = getattr(dialect, f"MAVLink_{name.lower()}_message")
        if tuple(cls.ordered_fieldnames) != wire_order:
            raise RuntimeError(f"the dialect's {name} has fields {cls.ordered_fieldnames}, the packer expects "
                               f"{wire_order}: update bridge/daemon/telemetry.py to the new definition")
        self.name = name
        self.msg_id = cls.id if hasattr(cls, "id") else getattr(dialect, f"MAVLINK_MSG_ID_{name}")
        self.crc_extra = cls.crc_extra
        self._payload = cls.unpacker
        self._id_lo = self.msg_id & 0xFFFF
        self._id_hi = self.msg_id >> 16
        self._crc_tail = bytes([self.crc_extra])

    def frame(self, mav, values: tuple) -> bytes:
        """One MAVLink 2 frame from ``mav``'s source ids, sequence and signing; advances its sequence."""
        payload = self._payload.pack(*values)
        n = len(payload.rstrip(b"\0")) or 1  # MAVLink 2 payload truncation (of trailing zeros, keeping one byte)
        signing = mav.signing
        signed = signing.sign_outgoing
        header = _HEADER.pack(PROTOCOL_MARKER_V2, n, IFLAG_SIGNED if signed else 0, 0, mav.seq, mav.srcSystem,
                              mav.srcComponent, self._id_lo, self._id_hi)
        body = header + payload[:n]
        buf = body + _CRC.pack(_mcrf4xx(body[1:] + self._crc_tail))
        mav.seq = (mav.seq + 1) & 0xFF
        if signed:
            buf += _SIGN_TS.pack(signing.link_id, signing.timestamp)[:7]
            buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
            signing.timestamp += 1
        return buf


class PairPacker:
    """The monitoring pair, ATTITUDE_QUATERNION then ATTITUDE, of one estimate in one buffer: by one compiled call
    (``fastpath._pack_pair``: the same frames as the two ``FramePacker``'s, tested byte for byte against pymavlink)
    once the daemon's kernels are loaded, unsigned; else (signing on, kernels not loaded, a dialect whose two
    messages differ from the common set's) by the two ``FramePacker``'s. Issue 12: after a sleep every line of
    Python is cold here, and packing the pair in Python cost about 70 µs of an output's latency."""

    PAYLOAD_FORMATS = ("<Ifffffff4f", "<Iffffff")  # the layouts the compiled packer writes (checked at start)

    def __init__(self, att_q: FramePacker, att: FramePacker):
        f = fastpath
        self.att_q, self.att = att_q, att
        self.compiled = ((att_q._payload.format, att._payload.format) == self.PAYLOAD_FORMATS and
                         (att_q.msg_id, att_q.crc_extra, att_q._payload.size) == (
                             f.ATTITUDE_QUATERNION_ID, f.ATTITUDE_QUATERNION_CRC_EXTRA, f.ATTITUDE_QUATERNION_BYTES) and
                         (att.msg_id, att.crc_extra, att._payload.size) == (
                             f.ATTITUDE_ID, f.ATTITUDE_CRC_EXTRA, f.ATTITUDE_BYTES))
        self._work = np.zeros(f.PAIR_WORK_BYTES, dtype=np.uint8)
        self._frames = memoryview(self._work)

    def frame(self, mav, values: tuple) -> bytes:
        """Both frames from ``values`` = (stamp_s, w, x, y, z, roll, pitch, yaw, wx, wy, wz): the boot-clock stamp
        (s), the quaternion on the wire's hemisphere, the Euler angles (any range: wrapped here) and the rates,
        float32-safe; advances ``mav``'s sequence by two."""
        kernel = fastpath._pair_kernel if self.compiled else None
        if kernel is None or mav.signing.sign_outgoing:
            stamp_s, w, x, y, z, roll, pitch, yaw, wx, wy, wz = values
            tb = int(stamp_s * 1000.0) & 0xFFFFFFFF
            return (self.att_q.frame(mav, (tb, w, x, y, z, wx, wy, wz, 0.0, 0.0, 0.0, 0.0)) +
                    self.att.frame(mav, (tb, wrap_pi(roll), wrap_pi(pitch), wrap_pi(yaw), wx, wy, wz)))
        n = kernel(self._work, *values, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 2) & 0xFF
        return bytes(self._frames[:n])


def split_frames(buf) -> list[bytes]:
    """The MAVLink frames one after another in ``buf`` (a datagram of several), each as its own bytes; what does
    not parse as a frame's start ends the list with the rest of ``buf``."""
    out, at, end = [], 0, len(buf)
    while at < end:
        marker = buf[at]
        if marker == PROTOCOL_MARKER_V2 and at + 3 <= end:
            size = HEADER_BYTES + buf[at + 1] + CRC_BYTES + (SIGNATURE_LEN if buf[at + 2] & IFLAG_SIGNED else 0)
        elif marker == PROTOCOL_MARKER_V1 and at + 2 <= end:
            size = V1_OVERHEAD_BYTES + buf[at + 1]
        else:
            size = end - at
        out.append(bytes(buf[at:at + size]))
        at += size
    return out
