"""One MTi data frame repeated: the same MTData2 packets in the same order every sample, read by one struct.

An MTi in measurement sends the layout of its output configuration with every sample (MT0101P, "MTData2";
../shared/docs/xbus.md). Once the general path (``codec.FrameParser`` → ``mtdata2.decode`` →
``samples.SampleBuilder.build``) has decoded one such frame, ``FrameLayout.compile`` makes a reader for its
whole wire form: ``PRE BID MID LEN``, every packet's ``data id u16, size u8`` and payload, the checksum byte.
``read(buf, pos)`` unpacks a frame in one ``struct.Struct.unpack_from``, checks that every header byte is the
compiled one, and returns what ``SampleBuilder.build_values`` takes, or None for anything else (a frame of
another layout, another message). The checksum and the framing rule stay the parser's
(``FrameParser.feed_known``), so the frames recovered are exactly the general path's.

Fields the builder uses are decoded as ``mtdata2.decode`` decodes them (float32 and float64 vectors, the
integer packets); a frame of this layout that the builder would read differently (a fixed-point vector, an
extended length, a packet the builder uses in a size it does not document) is not compiled: it keeps the
general path. Packets the builder does not use are skipped as pad bytes, their headers still checked.
"""
from __future__ import annotations

import math
import operator
import struct
from typing import Any, Callable

from . import mtdata2
from .codec import EXTENDED_LENGTH, PREAMBLE, Frame
from .messages import MTDATA2
from .samples import CLIPPING_MASK

_NAN3 = (math.nan, math.nan, math.nan)
# what SampleBuilder.build_values takes, in its order, and where build() finds each in decoded packets
_VECTORS = {"Acceleration": "acc", "AccelerationHR": "acc_hr", "RateOfTurn": "gyr", "RateOfTurnHR": "gyr_hr",
            "MagneticField": "mag"}
_SCALARS = {"PacketCounter": ("counter", "H", 2), "SampleTimeFine": ("ticks", "I", 4),
            "StatusWord": ("status_word", "I", 4), "StatusByte": ("status_byte", "B", 1)}


class FrameLayout:
    """Reads frames of one MTData2 layout (see the module docstring). ``size``: a frame's bytes on the wire."""

    __slots__ = ("size", "data_length", "bid", "_unpack", "_headers", "_expected", "_pick", "_constants",
                 "header_bytes", "offsets")

    def __init__(self, size: int, data_length: int, bid: int, unpack: Callable, headers: Callable,
                 expected: tuple, pick: Callable, constants: tuple, header_bytes: tuple = (),
                 offsets: dict | None = None):
        # for the compiled reader (``fastread``): the same layout as byte positions on the wire
        self.header_bytes = header_bytes  # (position, value) of every byte ``read`` checks
        self.offsets = offsets or {}  # builder field -> (position of its first byte, its size in bytes)
        self.size = size
        self.data_length = data_length
        self.bid = bid
        self._unpack = unpack
        self._headers = headers
        self._expected = expected
        self._pick = pick
        self._constants = constants

    @classmethod
    def compile(cls, frame: Frame) -> "FrameLayout | None":
        """The layout of an MTData2 frame that carries an IMU sample, or None when it cannot be read by one
        struct exactly as ``mtdata2.decode`` reads it."""
        data = frame.data
        n = len(data)
        if frame.mid != MTDATA2 or not 0 < n < EXTENDED_LENGTH:
            return None
        code = [">BBBB"]  # PRE BID MID LEN
        expected = [PREAMBLE, frame.bid, MTDATA2, n]
        header_idx = [0, 1, 2, 3]
        where: dict[str, Any] = {}  # builder field -> index (scalar) or slice (vector) in the unpacked tuple
        at: dict[str, tuple[int, int]] = {}  # builder field -> (its first byte in the frame, its item's size)
        header_bytes = [(0, PREAMBLE), (1, frame.bid), (2, MTDATA2), (3, n)]
        k, off = 4, 0
        while off < n:
            if off + 3 > n:
                return None
            did, size = struct.unpack_from(">HB", data, off)
            if off + 3 + size > n:
                return None
            code.append("HB")
            header_bytes += [(4 + off, did >> 8), (5 + off, did & 0xFF), (6 + off, size)]
            header_idx += [k, k + 1]
            expected += [did, size]
            k += 2
            name = mtdata2.packet_name(did)
            fmt = did & 3
            if name in _VECTORS and mtdata2.PACKETS[did & mtdata2.GROUP_MASK][1] == "num":
                if fmt not in (mtdata2.FLOAT32, mtdata2.FLOAT64) or size != 3 * (4 if fmt == mtdata2.FLOAT32 else 8):
                    return None  # decoded otherwise (fixed point) or kept raw: the general path's business
                code.append("3f" if fmt == mtdata2.FLOAT32 else "3d")
                where[_VECTORS[name]] = slice(k, k + 3)  # a later packet of the same name wins, as in a dict
                at[_VECTORS[name]] = (7 + off, size // 3)
                k += 3
            elif name in _SCALARS:
                field, item, item_size = _SCALARS[name]
                if size != item_size:
                    return None
                code.append(item)
                where[field] = k
                at[field] = (7 + off, item_size)
                k += 1
            elif size:
                code.append(f"{size}x")  # not used by the builder: skipped, its header checked
            off += 3 + size
        code.append("x")  # the checksum byte: FrameParser.feed_known checks it
        acc = where.get("acc", where.get("acc_hr"))
        gyr = where.get("gyr", where.get("gyr_hr"))
        if acc is None or gyr is None:
            return None  # no IMU sample in it
        # the builder's arguments: from the unpacked tuple, or constants appended to it
        constants = (None, _NAN3, 0, CLIPPING_MASK, 0)
        base = k
        none_at, nan3_at, zero_at, clip_at, noclip_at = range(base, base + 5)
        if "status_word" in where:
            status, clip = where["status_word"], clip_at
        else:
            status, clip = where.get("status_byte", zero_at), noclip_at  # the status byte has no clipping flags
        picks = (where.get("counter", none_at), where.get("ticks", none_at), acc, gyr, where.get("mag", nan3_at),
                 status, clip)
        offsets = {"counter": at.get("counter"), "ticks": at.get("ticks"), "acc": at.get("acc", at.get("acc_hr")),
                   "gyr": at.get("gyr", at.get("gyr_hr")), "mag": at.get("mag"),
                   "status": at.get("status_word", at.get("status_byte"))}
        return cls(n + 5, n, frame.bid, struct.Struct("".join(code)).unpack_from,
                   operator.itemgetter(*header_idx), tuple(expected), operator.itemgetter(*picks), constants,
                   tuple(header_bytes), offsets)

    def read(self, buf, pos: int) -> tuple | None:
        """The builder's arguments ``(counter, ticks, acc, gyr, mag, status, clipping_mask)`` of the frame of
        this layout at ``buf[pos:pos + size]``, or None when the bytes there are not one (checksum unchecked)."""
        vals = self._unpack(buf, pos)
        if self._headers(vals) != self._expected:
            return None
        return self._pick(vals + self._constants)
