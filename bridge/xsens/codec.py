"""XBus framing: ``PRE BID MID LEN DATA CS`` (MT0101P, "message structure"; ../shared/docs/xbus.md).

``encode`` builds one frame, ``decode`` reads one; ``FrameParser`` turns a byte stream fed in arbitrary
chunks back into frames (``parse_stream`` for a finite one).

The resynchronisation rule (what the parser returns is a function of the bytes alone, never of how they
were cut into reads):

1. Scan for a preamble with the expected bus id and a plausible length (an extended length is 255–2048).
   Never trust the length before the checksum has passed: a candidate whose checksum fails costs one byte
   (the preamble it started on) and the scan resumes right after it, so a frame hidden behind a lying
   length, a truncated frame or garbage is still found.
2. A candidate whose checksum holds is a frame unless it is *contested*: a plausible header starting
   inside it claims bytes past its end (a *straddler*), or a frame lying inside it starts a *run* (it and
   the next two frames back to back, checksums holding). A frame's data may look like anything, frames
   included, so one frame inside another alone never rejects it.
3. A contested candidate is decided by a bounded look-ahead. It is a frame if a frame starts right after
   it (or a finite stream ends there). Otherwise it loses to a run inside it, and to a straddler whose checksum holds and after which the
   stream resynchronises sooner: fewer bytes to the next two frames back to back (looked for up to one
   longest frame away; a frame that ends a finite stream counts as a pair). Otherwise (ties included) it is a
   frame. The look-ahead is at most five longest frames (≤ 10,300 bytes): the parser waits for it and
   holds no more than that.

Why: the checksum is one byte, so garbage (a cut frame's header, a lying length, a 0xFA/0xFF flood)
passes it once in 256 and would swallow the frames that follow. Frames on the wire are back to back, so
the real frames such a candidate overlaps are followed by frames and win. Every decision needs only bytes
up to a bound fixed by the bytes already seen, and the parser waits for them, so the frames recovered do
not depend on read sizes. The costs: a clean frame with a plausible header inside it (about one MTData2
frame in 1,300, plus one in 256 whose checksum byte is 0xFA) is held until the next frame's first bytes
arrive; and where bytes alone cannot tell, the rule can err: garbage passing its checksum beats a real
frame alone in noise (no frame after either), and a real frame not followed by a frame loses to a run of
three frames inside its data.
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
_CUMSUM_MIN_BUFFER = 2048  # ... unless the buffer is this short (a read of one frame: numpy costs more)
_NO_FRAME = -1  # FrameParser._extent: no plausible header here
_SHORT = -2  # FrameParser._extent: the header runs past the bytes looked at
_RUN = 3  # frames back to back inside a candidate that outweigh it (rule 3)
_LOOKAHEAD = MAX_DATA_LENGTH + 7  # how far a contested candidate's resynchronisation distance is measured
# A live reader calls flush() once the line has been silent this long with bytes pending: a frame held for
# its look-ahead is then released (in config mode no bytes follow an answer; within a frame bytes never
# pause this long). Timing, not read sizes, decides only there.
IDLE_RELEASE_S = 0.03
# the most a parser holds back: a candidate and its look-ahead (rule 3), five longest frames
MAX_LOOKAHEAD_BYTES = 5 * (MAX_DATA_LENGTH + 7)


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


def parse_stream(data: bytes | bytearray, bid: int | None = BID_MASTER) -> list[Frame]:
    """Every frame of a finite byte stream (a recording, a file): fed at once, then flushed."""
    parser = FrameParser(bid=bid)
    return parser.feed(data) + parser.flush()


def decode(wire: bytes | bytearray) -> Frame:
    """The frame that ``wire`` is, exactly (one complete frame, checksum holding); ValueError otherwise."""
    n = len(wire)
    if n < 5 or wire[0] != PREAMBLE:
        raise ValueError(f"not an XBus frame: {bytes(wire[:8]).hex(' ')}… ({n} bytes)")
    length, start = wire[3], 4
    if length == EXTENDED_LENGTH and n >= 7:
        length, start = (wire[4] << 8) | wire[5], 6
    if start + length + 1 != n or sum(wire[1:]) & 0xFF:
        raise ValueError(f"not one XBus frame with a valid checksum: {n} bytes, length field {length}")
    return Frame(wire[2], bytes(wire[start : start + length]), wire[1])


class FrameParser:
    """Incremental XBus parser: ``feed(chunk) -> list[Frame]``, any chunk size, resynchronising by itself.

    Only frames whose checksum holds are returned, and which frames come out depends on the bytes alone,
    never on how they were cut into chunks (see the module docstring for the rule). ``bid`` restricts
    accepted bus ids (default: 0xFF, what an MTi sends; ``None`` accepts any), which makes a false start in
    garbage 256 times less likely. Counters tell how clean the stream was: ``frames``, ``bad_checksums``
    (candidates whose checksum failed), ``overlapped`` (candidates whose checksum held but that lost to a
    confirmed frame overlapping them), ``frame_bytes`` and ``bytes_dropped``.
    """

    __slots__ = ("_buf", "_bid", "max_length", "frames", "bad_checksums", "overlapped", "frame_bytes",
                 "bytes_fed", "_sums", "_need")

    def __init__(self, bid: int | None = BID_MASTER, max_length: int = MAX_DATA_LENGTH):
        self._buf = bytearray()
        self._bid = bid
        self.max_length = max_length
        self.frames = 0
        self.bad_checksums = 0
        self.overlapped = 0
        self.frame_bytes = 0
        self.bytes_fed = 0
        self._sums: bytes | None = None  # running sum mod 256 of the buffer, for one parse
        self._need = 0  # bytes the buffer must hold before parsing again can decide anything new

    @property
    def pending(self) -> int:
        """Bytes held back: a candidate frame waiting for its rest, or for the look-ahead that decides it."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget pending bytes (after a reopen: they belong to a stream that no longer exists)."""
        self.bytes_fed -= len(self._buf)
        self._buf.clear()
        self._need = 0

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Frame]:
        self.bytes_fed += len(chunk)
        buf = self._buf
        buf += chunk
        if len(buf) < self._need:
            return []  # still waiting for the bytes of the last candidate or its look-ahead
        return self._parse(False)

    def feed_known(self, chunk: bytes | bytearray | memoryview, layout) -> tuple[list, list[Frame]]:
        """``feed`` for a stream whose frames share one layout (``layout.FrameLayout``): the frames of that
        layout at the head of the buffer come back read by it (``layout.read`` results), then the frames
        ``feed`` gives for the rest. The same frames, in the same order, as ``feed``: a candidate whose
        checksum holds and that holds no plausible header (a preamble followed by the bus id, or a preamble as
        its checksum byte) is a frame whatever follows it (rule 2), and that is all this path takes."""
        self.bytes_fed += len(chunk)
        buf = self._buf
        buf += chunk
        n = len(buf)
        if n < self._need:
            return [], []  # still waiting for the bytes of the last candidate or its look-ahead
        size = layout.size
        read = layout.read
        find = buf.find
        inner = _PREAMBLE_BYTE + bytes((self._bid,)) if self._bid is not None else _PREAMBLE_BYTE
        known = []
        pos = 0
        while pos + size <= n:
            end = pos + size - 1  # the checksum byte
            if buf[end] == PREAMBLE or find(inner, pos + 1, end + 1) >= 0 or sum(buf[pos + 1 : end + 1]) & 0xFF:
                break  # contested or damaged: the general rule decides from here
            values = read(buf, pos)
            if values is None:
                break  # another layout or message
            known.append(values)
            pos = end + 1
        if pos:
            self.frames += len(known)
            self.frame_bytes += pos
            del buf[:pos]
            self._need = 0  # what was awaited at the head of the buffer has been taken
            if not buf:
                return known, []
        return known, self._parse(False)

    def flush(self) -> list[Frame]:
        """At the end of the input: decide what still waits as if no more bytes will come (a candidate cut
        short is dropped and the frames behind it returned). Only for finite inputs; a live stream just
        keeps feeding."""
        return self._parse(True)

    def _parse(self, final: bool) -> list[Frame]:
        buf = self._buf
        out: list[Frame] = []
        append = out.append
        find = buf.find
        n = len(buf)
        want_bid = self._bid
        max_length = self.max_length
        pos = 0
        bad = 0
        consumed = 0
        need = 0  # while waiting: the buffer length that can decide the candidate at pos
        sums = self._sums = None
        while True:
            i = find(_PREAMBLE_BYTE, pos)
            if i < 0:
                pos = n
                break
            if i + 4 > n:
                if final:
                    pos = i + 1
                    continue
                pos, need = i, i + 4
                break
            bid = buf[i + 1]
            if want_bid is not None and bid != want_bid:
                pos = i + 1
                continue
            length = buf[i + 3]
            start = i + 4
            if length == EXTENDED_LENGTH:
                if i + 6 > n:
                    if final:
                        pos = i + 1
                        continue
                    pos, need = i, i + 6
                    break
                length = (buf[i + 4] << 8) | buf[i + 5]
                start = i + 6
                if length > max_length or length < EXTENDED_LENGTH:  # an extended length is only used above 254
                    pos = i + 1
                    continue
            end = start + length  # index of the checksum byte
            if end >= n:
                if final:  # cut short: the frames hidden behind its preamble are still found
                    pos = i + 1
                    continue
                # incomplete: wait for more bytes (the checksum decides later, never the length)
                pos, need = i, end + 1
                break
            if end - i < _SUM_MAX or n < _CUMSUM_MIN_BUFFER:
                bad_sum = sum(buf[i + 1 : end + 1]) & 0xFF
            else:
                if sums is None:
                    sums = self._running_sums()
                bad_sum = sums[end] != sums[i]
            if bad_sum:
                bad += 1
                pos = i + 1
                continue
            j = find(_PREAMBLE_BYTE, i + 1, end + 1)
            while 0 <= j < end and want_bid is not None and buf[j + 1] != want_bid:
                j = find(_PREAMBLE_BYTE, j + 1, end + 1)  # a preamble without the bus id starts nothing
            if j >= 0:  # a preamble inside the candidate: it may be contested
                verdict = self._verdict(buf, i, end, j, n, final)
                if verdict is None:  # the look-ahead that decides has not arrived yet
                    pos, need = i, self._need
                    break
                if not verdict:
                    self.overlapped += 1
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
        self._need = need - pos if need else 0
        self._sums = None
        return out

    def _running_sums(self) -> bytes:
        # running sum modulo 256 of the whole buffer, once per parse: any frame's checksum is then a
        # comparison of two bytes (numpy wraps uint8 for us)
        self._sums = np.cumsum(np.frombuffer(self._buf, dtype=np.uint8), dtype=np.uint8).tobytes()
        return self._sums

    def _checksum_holds(self, buf: bytearray, i: int, end: int) -> bool:
        if end - i < _SUM_MAX or len(buf) < _CUMSUM_MIN_BUFFER:
            return not sum(buf[i + 1 : end + 1]) & 0xFF
        sums = self._sums or self._running_sums()
        return sums[end] == sums[i]

    def _extent(self, buf: bytearray, j: int, limit: int) -> int:
        """Index of the checksum byte of the frame whose header starts at ``j``, the header read from
        ``buf[:limit]`` only; ``_NO_FRAME`` when no plausible header is there, ``_SHORT`` when the header
        runs past ``limit``."""
        if buf[j] != PREAMBLE:
            return _NO_FRAME
        if self._bid is not None and j + 1 < limit and buf[j + 1] != self._bid:
            return _NO_FRAME  # decided by the byte after the preamble: no need to wait for the rest
        if j + 4 > limit:
            return _SHORT
        length = buf[j + 3]
        if length != EXTENDED_LENGTH:
            return j + 4 + length
        if j + 6 > limit:
            return _SHORT
        length = (buf[j + 4] << 8) | buf[j + 5]
        if length > self.max_length or length < EXTENDED_LENGTH:
            return _NO_FRAME
        return j + 6 + length

    def _short_need(self, j: int, n: int) -> int:
        """The buffer length that completes what ``_extent`` needs of the header at ``j`` (n bytes now)."""
        if self._bid is not None and j + 1 >= n:
            return j + 2  # the bus id alone may rule it out
        return j + 4 if j + 4 > n else j + 6

    def _resync_distance(self, buf: bytearray, s: int, n: int, final: bool) -> int | None:
        """Bytes from ``s`` to the first pair of frames back to back (checksums holding, plain scan) at or
        after it, capped at ``_LOOKAHEAD``; a frame that ends a finite stream counts as a pair. None
        while the bytes to tell have not all arrived (``self._need`` then says up to where)."""
        limit = s + _LOOKAHEAD
        find = buf.find
        pos = s
        while True:
            j = find(_PREAMBLE_BYTE, pos, limit)
            if j < 0:
                if n >= limit or final:
                    return _LOOKAHEAD
                self._need = limit
                return None
            e2 = self._frame_end_at(buf, j, n, final)
            if e2 is None:
                return None
            if e2 != _NO_FRAME:
                if final and e2 + 1 == n:
                    return j - s
                after = self._frame_end_at(buf, e2 + 1, n, final)
                if after is None:
                    return None
                if after != _NO_FRAME:
                    return j - s
            pos = j + 1

    def _frame_end_at(self, buf: bytearray, j: int, n: int, final: bool) -> int | None:
        """The checksum byte's index of a frame (checksum holding) starting at ``j``, ``_NO_FRAME`` when
        none does, None while the bytes to tell have not all arrived (``self._need`` says up to where)."""
        if j >= n:
            if final:
                return _NO_FRAME
            self._need = j + 1
            return None
        e2 = self._extent(buf, j, n)
        if e2 == _NO_FRAME:
            return _NO_FRAME
        if e2 == _SHORT or e2 >= n:
            if final:
                return _NO_FRAME
            self._need = self._short_need(j, n) if e2 == _SHORT else e2 + 1
            return None
        return e2 if self._checksum_holds(buf, j, e2) else _NO_FRAME

    def _starts_a_run(self, buf: bytearray, j: int, e2: int, n: int, final: bool) -> bool | None:
        """Whether the frame ``buf[j:e2 + 1]`` is followed by two more frames, back to back."""
        for _ in range(_RUN - 1):
            e2 = self._frame_end_at(buf, e2 + 1, n, final)
            if e2 is None:
                return None
            if e2 == _NO_FRAME:
                return False
        return True

    def _verdict(self, buf: bytearray, i: int, end: int, j: int, n: int, final: bool) -> bool | None:
        """Whether the candidate ``buf[i:end + 1]`` (checksum holds, a preamble at ``j`` inside it) is a
        frame (rule 3 of the module docstring); None while undecided (``self._need`` then says how many
        bytes the decision needs)."""
        straddlers = []  # plausible headers starting inside the candidate that claim bytes past its end
        runs = False  # a frame lying inside it starts a run of frames
        find = buf.find
        while j >= 0:
            e2 = self._extent(buf, j, n)
            if e2 == _SHORT:
                if not final:
                    self._need = self._short_need(j, n)
                    return None
            elif e2 > end:
                straddlers.append((j, e2))
            elif e2 >= 0 and not runs and self._checksum_holds(buf, j, e2):
                runs = self._starts_a_run(buf, j, e2, n, final)
                if runs is None:
                    return None
            j = find(_PREAMBLE_BYTE, j + 1, end + 1)
        if not straddlers and not runs:
            return True  # what lies inside a frame is its data, whatever it looks like
        follower = self._frame_end_at(buf, end + 1, n, final)
        if follower is None:
            return None
        if follower != _NO_FRAME or (final and end + 1 == n):
            return True  # followed by a frame (or ending the stream): confirmed
        if not final and n < i + MAX_LOOKAHEAD_BYTES:
            # not followed by a frame: something is damaged here; decide once the whole look-ahead is in
            # (waiting for it step by step would re-run this for every byte the scans below ask for)
            self._need = i + MAX_LOOKAHEAD_BYTES
            return None
        mine = self._resync_distance(buf, end + 1, n, final)
        if mine is None:
            return None
        if runs:
            return False  # a run of frames inside, and none after it: the candidate is what is garbage
        for j, e2 in straddlers:
            if e2 >= n:
                continue  # only at the end of a finite stream: the look-ahead is all in otherwise
            if not self._checksum_holds(buf, j, e2):
                continue
            theirs = self._resync_distance(buf, e2 + 1, n, final)
            if theirs is None:
                return None
            if theirs < mine:
                return False
        return True

    @property
    def bytes_dropped(self) -> int:
        """Bytes discarded as garbage so far (neither part of an accepted frame nor still pending)."""
        return self.bytes_fed - len(self._buf) - self.frame_bytes
