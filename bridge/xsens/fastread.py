"""The stream's own data frames, framed and built into samples by one compiled call per read (issue 12 item 6).

``FrameParser.feed_known`` + ``SampleBuilder.build_values`` cost 20–30 Python calls per sample; a daemon at
2 kHz makes 60 000 of them a second. ``FastReader.read`` does the common case of both in one numba call over the
parser's buffer (its carried-over tail and the new bytes): for each frame at the head of the buffer it applies
feed_known's framing rule (the whole frame in the buffer, no preamble as its checksum byte, no preamble and bus
id inside it, its checksum holding), checks every header byte of the stream's ``layout.FrameLayout``, decodes
the packets the builder uses (big-endian integers, float32 / float64 vectors) and builds the sample as
``build_values`` does in its common case: the next packet counter with the clock one or two periods on
(``continuity_holds``' first branch), every axis within the sensor's limits and the field all there or all NaN,
SampleTimeFine unwrapped by one forward step (``stream.forward_ticks`` without a restart), then the mounting
rotation (a signed permutation, or the matrix, in the builder's order of operations).

It stops at the first frame that is anything else (another layout, a damaged or contested frame, a counter
jump, an implausible value, a clock going back, the block full) and leaves that frame and every byte after it
in the buffer: ``FrameParser.feed_known`` and the builder then go on from there in Python, exactly as they
would have for the whole read. The Python path stays the reference: tests/bridge/xsens/test_xsens_fastread.py
holds the two to the same samples, field by field and bit for bit, on recorded MTi streams cut into random
reads and damaged at random. The builder's state crosses the call as arguments and comes back as its result, so
either path may take any read.

numba is imported at the first ``FastReader.read`` (or ``load_kernel``), after the estimators' kernels (their
cache directory, ``estimators._cache``, holds this one too; numba stamps it with this file).
"""
from __future__ import annotations

import math
import sys
import threading

import numpy as np

from .codec import PREAMBLE
from .samples import CLIPPING_MASK
from .stream import COUNTER_MODULUS, STF_MODULUS, TICKS_PER_S

BLOCK_SAMPLES = 2048  # samples one call builds at most (a full 64 kB read of the smallest IMU frame: ~1400)

_SPEC_FIELDS = ("counter", "ticks", "acc", "gyr", "mag", "status")  # in the layout's ints, in this order


class SampleBlock:
    """The samples of one read, as arrays (body frame, SI units, as ``ImuSample``'s fields); ``n`` of them."""

    __slots__ = ("n", "t_s", "vectors", "ints", "gyr_rad_s", "acc_m_s2", "mag", "counter", "status_word", "clipping")

    def __init__(self, capacity: int = BLOCK_SAMPLES):
        self.n = 0
        self.t_s = np.zeros(capacity)
        self.vectors = np.zeros((3, capacity, 3))  # gyr, acc, mag: each (capacity, 3) and C-contiguous
        self.ints = np.zeros((capacity, 3), dtype=np.int64)  # counter, status word, clipping (0/1)
        self.gyr_rad_s, self.acc_m_s2, self.mag = self.vectors
        self.counter, self.status_word, self.clipping = self.ints.T


def _layout_ints(layout, bid: int, axes) -> np.ndarray | None:
    """``layout.FrameLayout`` as the kernel reads it (``_L_*`` below), or None when it lacks what the common case
    needs; ``axes``: the builder's signed permutation (None: its matrix)."""
    off = layout.offsets
    if off.get("counter") is None or off.get("ticks") is None:
        return None  # continuity and time by other rules: the Python path
    ints = [layout.size]
    for name in _SPEC_FIELDS:
        pos, size = off.get(name) or (-1, 0)
        ints += [pos, size]
    ints.append(CLIPPING_MASK if (off.get("status") or (0, 0))[1] == 4 else 0)  # StatusByte: no clipping flags
    ints.append(bid)
    ints += [a for a, _ in axes] if axes is not None else [-1, -1, -1]
    hb = layout.header_bytes
    ints.append(len(hb))
    ints += [p for p, _ in hb] + [v for _, v in hb]
    return np.array(ints, dtype=np.int64)


# layout ints: the frame's size, (first byte, item size) of counter, ticks, acc, gyr, mag, status (-1: absent), the
# clipping mask, the bus id, the permutation's axes (-1: the matrix), the count of header bytes, their positions,
# their values; layout floats: the limits (acc, gyr, mag), the rotation's rows, the permutation's signs
_L_CLIP, _L_BID, _L_AXES, _L_HEADERS = 13, 14, 15, 18


# --- the kernel (compiled by numba at first use) ------------------------------------------------------------
def _number(buf, at, size, scratch, f32, f64):
    """The big-endian float32 (size 4) or float64 (size 8) at ``buf[at]``, as float64."""
    for i in range(size):
        scratch[i] = buf[at + size - 1 - i]  # (host order: little-endian, checked before the fast path is used)
    if size == 4:
        return np.float64(f32[0])
    return f64[0]


def _vector(buf, at, size, scratch, f32, f64):
    return (_number(buf, at, size, scratch, f32, f64), _number(buf, at + size, size, scratch, f32, f64),
            _number(buf, at + 2 * size, size, scratch, f32, f64))


def _uint(buf, at, size):
    v = 0
    for i in range(size):
        v = (v << 8) | np.int64(buf[at + i])
    return v


def _read_block(buf, n, li, lf, last_counter, ref_ticks, period, clock_last, total, t_out, v_out, i_out):
    scratch = np.empty(8, dtype=np.uint8)
    f32 = scratch.view(np.float32)
    f64 = scratch.view(np.float64)
    size = li[0]
    c_at, t_at, a_at, a_sz, g_at, g_sz, m_at, m_sz, s_at, s_sz = (li[1], li[3], li[5], li[6], li[7], li[8], li[9],
                                                                  li[10], li[11], li[12])
    clip_mask = li[_L_CLIP]
    bid = li[_L_BID]
    permuted = li[_L_AXES] >= 0
    n_headers = li[_L_HEADERS]
    a_lim, g_lim, m_lim = lf[0], lf[1], lf[2]
    half_stf = STF_MODULUS // 2
    cap = t_out.shape[0]
    nan = math.nan
    pos = 0
    k = 0
    if last_counter < 0 or ref_ticks < 0 or period <= 0 or clock_last < 0:
        return k, pos, last_counter, ref_ticks, clock_last, total
    while pos + size <= n and k < cap:
        end = pos + size - 1  # the checksum byte
        if buf[end] == PREAMBLE:
            break  # contested: the general rule decides
        total_sum = 0
        inner = False
        for j in range(pos + 1, end + 1):
            b = buf[j]
            total_sum += b
            if b == PREAMBLE and j < end and buf[j + 1] == bid:
                inner = True  # a preamble and the bus id inside: the general rule decides
        if inner or total_sum & 0xFF:
            break
        same = True
        for h in range(n_headers):
            if buf[pos + li[_L_HEADERS + 1 + h]] != li[_L_HEADERS + 1 + n_headers + h]:
                same = False
                break
        if not same:
            break  # another layout or message
        # continuity_holds, its common case: the next counter, the clock one or two periods on
        counter = _uint(buf, pos + c_at, 2)
        ticks = _uint(buf, pos + t_at, 4)
        if (counter - last_counter) % COUNTER_MODULUS != 1:
            break
        d_ticks = (ticks - ref_ticks) % STF_MODULUS
        if not (0 < d_ticks <= 2 * period):
            break
        ax, ay, az = _vector(buf, pos + a_at, a_sz, scratch, f32, f64)
        gx, gy, gz = _vector(buf, pos + g_at, g_sz, scratch, f32, f64)
        if m_at >= 0:
            mx, my, mz = _vector(buf, pos + m_at, m_sz, scratch, f32, f64)
        else:
            mx, my, mz = nan, nan, nan
        if not (-a_lim <= ax <= a_lim and -a_lim <= ay <= a_lim and -a_lim <= az <= a_lim
                and -g_lim <= gx <= g_lim and -g_lim <= gy <= g_lim and -g_lim <= gz <= g_lim
                and ((-m_lim <= mx <= m_lim and -m_lim <= my <= m_lim and -m_lim <= mz <= m_lim)
                     or (mx != mx and my != my and mz != mz))):
            break  # implausible: counted and reported by the builder
        step = (ticks - clock_last) % STF_MODULUS
        if step > half_stf:
            break  # the clock went back: a restart, bridged by the builder
        # the frame is a sample: commit
        last_counter = counter
        ref_ticks = ticks
        clock_last = ticks
        total += step
        t_out[k] = total / TICKS_PER_S
        if permuted:  # a signed permutation: each body axis one sensor axis
            g = (gx, gy, gz)
            a = (ax, ay, az)
            m = (mx, my, mz)
            for r in range(3):
                axis = li[_L_AXES + r]
                sign = lf[12 + r]
                v_out[0, k, r] = sign * g[axis]
                v_out[1, k, r] = sign * a[axis]
                v_out[2, k, r] = sign * m[axis]
        else:
            for r in range(3):
                r0, r1, r2 = lf[3 + 3 * r], lf[4 + 3 * r], lf[5 + 3 * r]
                v_out[0, k, r] = r0 * gx + r1 * gy + r2 * gz
                v_out[1, k, r] = r0 * ax + r1 * ay + r2 * az
                v_out[2, k, r] = r0 * mx + r1 * my + r2 * mz
        status = _uint(buf, pos + s_at, s_sz) if s_at >= 0 else 0
        i_out[k, 0] = counter
        i_out[k, 1] = status
        i_out[k, 2] = 1 if status & clip_mask else 0
        k += 1
        pos = end + 1
    return k, pos, last_counter, ref_ticks, clock_last, total


_lock = threading.Lock()
_kernel = None


def load_kernel():
    """The compiled reader (numba; compiled, or loaded from the kernel cache, now)."""
    global _kernel
    with _lock:
        if _kernel is None:
            from estimators import _jit

            _jit._compile_all()  # numba imported the estimators' way (their cache directory, no BLAS probe)
            import numba

            opts = {"cache": True, "nogil": True, "error_model": "numpy"}  # no fastmath: the builder's arithmetic
            g = globals()
            for name in ("_number", "_vector", "_uint"):
                g[name] = numba.njit(inline="always", **opts)(g[name])
            kernel = numba.njit(**opts)(_read_block)
            # the first call compiles (or loads from the cache) for the types ``FastReader.read`` passes: now;
            # then its compiled entry for them, called without numba's dispatch (2–4 µs a call here)
            b = SampleBlock(1)
            args = (bytearray(), 0, np.zeros(32, dtype=np.int64), np.zeros(15), 0, 0, 1, 0, 0, b.t_s, b.vectors,
                    b.ints)
            kernel(*args)
            kernel = kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))
            _kernel = kernel
        return _kernel


class FastReader:
    """One session's compiled reader: the layout as arrays, and the builder's state across calls."""

    def __init__(self, builder, parser):
        self.builder = builder
        self.parser = parser
        self._layout = None
        self._ints = None
        self._limits_of = None
        axes = builder._axes
        self._axes = axes
        self._floats = np.zeros(15)
        self._floats[3:12] = np.array(builder._r_rows, dtype=np.float64).ravel()
        if axes is not None:
            self._floats[12:15] = [s for _, s in axes]
        self.usable = sys.byteorder == "little" and parser._bid is not None

    def applies(self, layout) -> bool:
        """Whether this layout is read by the kernel (made into arrays the first time)."""
        if layout is not self._layout:
            self._layout = layout
            self._ints = _layout_ints(layout, self.parser._bid, self._axes)
        return self._ints is not None

    def read(self, block: SampleBlock, now_s: float) -> None:
        """The common-case frames at the head of the parser's buffer into ``block`` (``block.n``), consumed
        from the buffer; the builder's state moved on past them. The caller has checked ``applies``."""
        b = self.builder
        clock = b._clock
        last_counter, ref_ticks, clock_last = b._last_counter, b._ref_ticks, clock._last
        if last_counter is None or ref_ticks is None or clock_last is None or not b._period_ticks or b._pending_gap:
            block.n = 0  # not the common case (the stream's start, a reconnect, a gap to report)
            return
        lim = b.limits
        if lim is not self._limits_of:  # (set per product at each connect)
            self._limits_of = lim
            self._floats[0:3] = (lim.acc_m_s2, lim.gyr_rad_s, lim.mag)
        parser = self.parser
        buf = parser._buf
        k, pos, b._last_counter, b._ref_ticks, clock._last, total = (_kernel or load_kernel())(
            buf, len(buf), self._ints, self._floats, last_counter, ref_ticks, b._period_ticks, clock_last,
            clock._total, block.t_s, block.vectors, block.ints)
        block.n = k
        if k:
            clock._total = total
            b._ref_arrival_s = now_s
            b._rejected_in_a_row = 0
            b._last_t_s = total / TICKS_PER_S  # (the last sample's t_s, the same division)
            b.samples += k
            del buf[:pos]
            parser.frames += k
            parser.frame_bytes += pos
            parser._need = 0
