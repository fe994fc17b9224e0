"""XBus framing: ``PRE BID MID LEN DATA CS`` (MT0101P, "message structure"; ../shared/docs/xbus.md).

``encode`` builds one frame; ``FrameParser`` turns a byte stream fed in arbitrary chunks back into frames.
The parser never trusts a length before the checksum has passed: a candidate whose checksum fails costs
one byte (the preamble it started on) and the scan resumes right after it, so a frame hidden behind a lying
length, a truncated frame or garbage is still found.

The checksum is one byte, so a cut frame's header followed by the next frames' bytes passes it once in 256
and would swallow them. Frames on the wire are back to back, so a candidate that passes but is not followed
by a preamble, and that contains a complete valid frame, is taken for that accident and skipped (the cost:
a real frame followed by garbage *and* containing a valid frame in its data would be lost; neither happens
in an MTi stream).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

PREAMBLE = 0xFA
BID_MASTER = 0xFF  # the bus id every MTi uses on a point-to-point link
EXTENDED_LENGTH = 0xFF  # LEN value announcing a 2-byte length
MAX_DATA_LENGTH = 2048  # MT0101P: extended messages carry at most 2048 data bytes
_PREAMBLE_BYTE = b"\xfa"
_SUM_MAX = 48  # frames shorter than this are summed directly; longer ones use a running sum of the buffer


class Frame(NamedTuple):
    """One XBus message: its message id and its data bytes (checksum verified or freshly computed).
    A tuple: cheap to make, which matters at 100,000 frames/s."""

    mid: int
    data: bytes = b""
    bid: int = BID_MASTER


def checksum(bid: int, mid: int, data: bytes) -> int:
    """The CS byte that makes BID + MID + LEN bytes + DATA + CS sum to 0 modulo 256."""
    n = len(data)
    length_sum = n if n < EXTENDED_LENGTH else EXTENDED_LENGTH + (n >> 8) + (n & 0xFF)
    return (-(bid + mid + length_sum + sum(data))) & 0xFF


def encode(mid: int, data: bytes = b"", bid: int = BID_MASTER) -> bytes:
    """One complete frame: preamble, bus id, message id, (extended) length, data, checksum."""
    data = bytes(data)
    n = len(data)
    if n > MAX_DATA_LENGTH:
        raise ValueError(f"XBus data of {n} bytes is too long: a message carries at most {MAX_DATA_LENGTH}")
    if not 0 <= mid <= 0xFF or not 0 <= bid <= 0xFF:
        raise ValueError(f"XBus bid 0x{bid:X} / mid 0x{mid:X} must each fit in one byte")
    if n < EXTENDED_LENGTH:
        head = bytes((PREAMBLE, bid, mid, n))
    else:
        head = bytes((PREAMBLE, bid, mid, EXTENDED_LENGTH, n >> 8, n & 0xFF))
    return head + data + bytes((checksum(bid, mid, data),))


def encode_frame(frame: Frame) -> bytes:
    return encode(frame.mid, frame.data, frame.bid)


class FrameParser:
    """Incremental XBus parser: ``feed(chunk) -> list[Frame]``, any chunk size, resynchronising by itself.

    Only frames whose checksum holds are returned. ``bid`` restricts accepted bus ids (default: 0xFF, what
    an MTi sends; ``None`` accepts any), which makes a false start in garbage 256 times less likely.
    Counters (``frames``, ``bad_checksums``, ``bytes_dropped``, ``frame_bytes``) tell how clean the stream was.
    """

    __slots__ = ("_buf", "_bid", "max_length", "frames", "bad_checksums", "frame_bytes", "bytes_fed")

    def __init__(self, bid: int | None = BID_MASTER, max_length: int = MAX_DATA_LENGTH):
        self._buf = bytearray()
        self._bid = bid
        self.max_length = max_length
        self.frames = 0
        self.bad_checksums = 0
        self.frame_bytes = 0
        self.bytes_fed = 0

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a candidate frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget pending bytes (after a reopen: they belong to a stream that no longer exists)."""
        self.bytes_fed -= len(self._buf)
        self._buf.clear()

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        self.bytes_fed += len(chunk)
        buf = self._buf
        buf += chunk
        out: list[Frame] = []
        append = out.append
        find = buf.find
        n = len(buf)
        want_bid = self._bid
        max_length = self.max_length
        pos = 0
        bad = 0
        consumed = 0
        cs = None
        while True:
            i = find(_PREAMBLE_BYTE, pos)
            if i < 0:
                pos = n
                break
            if i + 4 > n:
                pos = i
                break
            bid = buf[i + 1]
            if want_bid is not None and bid != want_bid:
                pos = i + 1
                continue
            length = buf[i + 3]
            start = i + 4
            if length == EXTENDED_LENGTH:
                if i + 6 > n:
                    pos = i
                    break
                length = (buf[i + 4] << 8) | buf[i + 5]
                start = i + 6
                if length > max_length or length < EXTENDED_LENGTH:  # an extended length is only used above 254
                    pos = i + 1
                    continue
            end = start + length  # index of the checksum byte
            if end >= n:
                pos = i  # incomplete: wait for more bytes (the checksum decides later, never the length)
                break
            if end - i < _SUM_MAX:
                bad_sum = sum(buf[i + 1 : end + 1]) & 0xFF
            else:
                if cs is None:
                    # running sum modulo 256 of the whole buffer, once per feed: any frame's checksum is
                    # then a comparison of two bytes (numpy wraps uint8 for us)
                    cs = np.cumsum(np.frombuffer(buf, dtype=np.uint8), dtype=np.uint8).tobytes()
                bad_sum = cs[end] != cs[i]
            if bad_sum:
                bad += 1
                pos = i + 1
                continue
            if end + 1 < n and buf[end + 1] != PREAMBLE and self._hides_a_frame(buf, i + 1, end + 1, n):
                # A checksum is one byte: a truncated frame's header followed by the next frames' bytes
                # passes it once in 256. Frames are back to back on the wire, so a "frame" that is not
                # followed by a preamble and contains a complete valid frame is that accident: skip it.
                bad += 1
                pos = i + 1
                continue
            append(Frame(buf[i + 2], bytes(buf[start:end]), bid))
            consumed += end + 1 - i
            pos = end + 1
        if out:
            self.frames += len(out)
            self.frame_bytes += consumed
        if bad:
            self.bad_checksums += bad
        if pos:
            del buf[:pos]
        return out

    def flush(self) -> list[Frame]:
        """At the end of the input: give up on the pending candidate (its length lied, or it was cut) and
        return the frames hidden behind it. Only for finite inputs; a live stream just keeps feeding."""
        out: list[Frame] = []
        while self._buf:
            out += self.feed(b"")
            if self._buf:
                del self._buf[0]  # still counted in bytes_fed, so bytes_dropped counts it
        return out

    def _hides_a_frame(self, buf: bytearray, lo: int, hi: int, n: int) -> bool:
        """Whether a valid frame starts at a preamble in ``buf[lo:hi]``."""
        find = buf.find
        want_bid = self._bid
        j = find(_PREAMBLE_BYTE, lo, hi)
        while j >= 0:
            if j + 4 <= n and (want_bid is None or buf[j + 1] == want_bid):
                length = buf[j + 3]
                start = j + 4
                if length == EXTENDED_LENGTH and j + 6 <= n:
                    length = (buf[j + 4] << 8) | buf[j + 5]
                    start = j + 6
                end = start + length
                if (length <= self.max_length and (start == j + 4 or length >= EXTENDED_LENGTH) and end < n
                        and not sum(buf[j + 1 : end + 1]) & 0xFF):
                    return True
            j = find(_PREAMBLE_BYTE, j + 1, hi)
        return False

    @property
    def bytes_dropped(self) -> int:
        """Bytes discarded as garbage so far (neither part of an accepted frame nor still pending)."""
        return self.bytes_fed - len(self._buf) - self.frame_bytes
