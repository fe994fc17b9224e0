"""The stream's own data frames, framed and built into samples by one compiled call per read (issue 12 item 6).

``FrameParser.feed_known`` + ``SampleBuilder.build_values`` cost 20–30 Python calls per sample; a daemon at
2 kHz makes 60 000 of them a second. ``read_block`` does the common case of both in one numba call over the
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
reads and damaged at random. The builder's state crosses the call in two small arrays (``_BUILDER_INTS``,
``_BUILDER_FLOATS``) and is written back after it, so either path may take any read.

numba is imported at the first ``read_block`` (or ``load_kernel``), after the estimators' kernels (their
cache directory, ``estimators._cache``, holds this one too; numba stamps it with this file).
"""
from __future__ import annotations

import logging
import math
import sys
import threading

import numpy as np

from .codec import BID_MASTER, PREAMBLE
from .samples import CLIPPING_MASK
from .stream import COUNTER_MODULUS, STF_MODULUS, TICKS_PER_S

log = logging.getLogger(__name__)

BLOCK_SAMPLES = 2048  # samples one call builds at most (a full 64 kB read of the smallest IMU frame: ~1400)

# the layout as integers (``spec``): the frame's size, then (first byte, item size) of each field, -1 when absent
_SPEC_FIELDS = ("counter", "ticks", "acc", "gyr", "mag", "status")
# the builder's state across a call (written back after it)
_I_LAST_COUNTER, _I_REF_TICKS, _I_PERIOD_TICKS, _I_CLOCK_LAST, _I_CLOCK_TOTAL = range(5)
_F_REF_ARRIVAL_S, _F_LAST_T_S = range(2)


class SampleBlock:
    """The samples of one read, as arrays (body frame, SI units, as ``ImuSample``'s fields); ``n`` of them."""

    __slots__ = ("n", "t_s", "counter", "gyr_rad_s", "acc_m_s2", "mag", "status_word", "clipping", "_scratch",
                 "_f32", "_f64")

    def __init__(self, capacity: int = BLOCK_SAMPLES):
        self.n = 0
        self.t_s = np.zeros(capacity)
        self.counter = np.zeros(capacity, dtype=np.int64)
        self.gyr_rad_s = np.zeros((capacity, 3))
        self.acc_m_s2 = np.zeros((capacity, 3))
        self.mag = np.zeros((capacity, 3))
        self.status_word = np.zeros(capacity, dtype=np.int64)
        self.clipping = np.zeros(capacity, dtype=np.uint8)
        self._scratch = np.zeros(8, dtype=np.uint8)  # a number's bytes, host order, read back as float
        self._f32 = self._scratch.view(np.float32)
        self._f64 = self._scratch.view(np.float64)


def _spec(layout) -> np.ndarray | None:
    """``layout.FrameLayout`` as the kernel reads it, or None when it lacks what the common case needs."""
    off = layout.offsets
    if off.get("counter") is None or off.get("ticks") is None:
        return None  # continuity and time by other rules: the Python path
    spec = [layout.size]
    for name in _SPEC_FIELDS:
        pos, size = off.get(name) or (-1, 0)
        spec += [pos, size]
    spec.append(CLIPPING_MASK if (off.get("status") or (0, 0))[1] == 4 else 0)  # StatusByte: no clipping flags
    return np.array(spec, dtype=np.int64)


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


def _read_block(buf, n, spec, header_pos, header_val, bid, bi, bf, limits, rows, axes, signs, now_s,
                t_out, counter_out, gyr_out, acc_out, mag_out, status_out, clip_out, scratch, f32, f64):
    size = spec[0]
    c_at, t_at, a_at, a_sz, g_at, g_sz, m_at, m_sz, s_at, s_sz = (spec[1], spec[3], spec[5], spec[6], spec[7],
                                                                  spec[8], spec[9], spec[10], spec[11], spec[12])
    clip_mask = spec[13]
    a_lim, g_lim, m_lim = limits[0], limits[1], limits[2]
    last_counter = bi[0]
    ref_ticks = bi[1]
    period = bi[2]
    clock_last = bi[3]
    total = bi[4]
    half_stf = STF_MODULUS // 2
    cap = t_out.shape[0]
    nan = math.nan
    pos = 0
    k = 0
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
        for h in range(header_pos.shape[0]):
            if buf[pos + header_pos[h]] != header_val[h]:
                same = False
                break
        if not same:
            break  # another layout or message
        # continuity_holds, its common case: the next counter, the clock one or two periods on
        counter = _uint(buf, pos + c_at, 2)
        ticks = _uint(buf, pos + t_at, 4)
        if last_counter < 0 or ref_ticks < 0 or period <= 0 or clock_last < 0:
            break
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
        counter_out[k] = counter
        if axes[0] >= 0:  # a signed permutation: each body axis one sensor axis
            g = (gx, gy, gz)
            a = (ax, ay, az)
            m = (mx, my, mz)
            for r in range(3):
                sign = signs[r]
                gyr_out[k, r] = sign * g[axes[r]]
                acc_out[k, r] = sign * a[axes[r]]
                mag_out[k, r] = sign * m[axes[r]]
        else:
            for r in range(3):
                gyr_out[k, r] = rows[r, 0] * gx + rows[r, 1] * gy + rows[r, 2] * gz
                acc_out[k, r] = rows[r, 0] * ax + rows[r, 1] * ay + rows[r, 2] * az
                mag_out[k, r] = rows[r, 0] * mx + rows[r, 1] * my + rows[r, 2] * mz
        status = _uint(buf, pos + s_at, s_sz) if s_at >= 0 else 0
        status_out[k] = status
        clip_out[k] = 1 if status & clip_mask else 0
        k += 1
        pos = end + 1
    if k:
        bi[0] = last_counter
        bi[1] = ref_ticks
        bi[3] = clock_last
        bi[4] = total
        bf[0] = now_s
        bf[1] = t_out[k - 1]
    return k, pos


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
            # the first call compiles (or loads from the cache) for the types ``FastReader.read`` passes: now
            b = SampleBlock(1)
            i64, f64 = np.zeros(16, dtype=np.int64), np.zeros(3)
            kernel(bytearray(), 0, i64, i64, i64, BID_MASTER, i64, f64, f64, np.eye(3), i64, f64, 0.0, b.t_s,
                   b.counter, b.gyr_rad_s, b.acc_m_s2, b.mag, b.status_word, b.clipping, b._scratch, b._f32, b._f64)
            _kernel = kernel
        return _kernel


class FastReader:
    """One session's compiled reader: the layout's spec and the builder's state across calls."""

    def __init__(self, builder, parser):
        self.builder = builder
        self.parser = parser
        self._layout = None
        self._spec = None
        self._header_pos = self._header_val = None
        self._bi = np.zeros(5, dtype=np.int64)
        self._bf = np.zeros(2)
        self._limits = np.zeros(3)
        self._rows = np.array(builder._r_rows, dtype=np.float64)
        axes = builder._axes
        self._axes = np.array([a for a, _ in axes] if axes is not None else [-1, -1, -1], dtype=np.int64)
        self._signs = np.array([s for _, s in axes] if axes is not None else [0.0, 0.0, 0.0])
        self.usable = sys.byteorder == "little" and parser._bid is not None

    def applies(self, layout) -> bool:
        """Whether this layout is read by the kernel (compiles its spec the first time)."""
        if layout is not self._layout:
            self._layout = layout
            self._spec = _spec(layout)
            if self._spec is not None:
                hb = layout.header_bytes
                self._header_pos = np.array([p for p, _ in hb], dtype=np.int64)
                self._header_val = np.array([v for _, v in hb], dtype=np.int64)
        return self._spec is not None

    def read(self, block: SampleBlock, now_s: float) -> None:
        """The common-case frames at the head of the parser's buffer into ``block`` (``block.n``), consumed
        from the buffer; the builder's state moved on past them. The caller has checked ``applies``."""
        b = self.builder
        clock = b._clock
        if (b._last_counter is None or b._ref_ticks is None or not b._period_ticks or clock._last is None
                or b._pending_gap):
            block.n = 0  # not the common case (the stream's start, a reconnect, a gap to report)
            return
        bi = self._bi
        bi[0] = b._last_counter
        bi[1] = b._ref_ticks
        bi[2] = b._period_ticks
        bi[3] = clock._last
        bi[4] = clock._total
        lim = b.limits
        limits = self._limits
        limits[0] = lim.acc_m_s2
        limits[1] = lim.gyr_rad_s
        limits[2] = lim.mag
        parser = self.parser
        buf = parser._buf
        k, pos = (_kernel or load_kernel())(
            buf, len(buf), self._spec, self._header_pos, self._header_val, parser._bid, bi, self._bf, limits,
            self._rows, self._axes, self._signs, now_s, block.t_s, block.counter, block.gyr_rad_s, block.acc_m_s2, block.mag,
            block.status_word, block.clipping, block._scratch, block._f32, block._f64)
        block.n = k
        if k:
            b._last_counter = int(bi[0])
            b._ref_ticks = int(bi[1])
            clock._last = int(bi[3])
            clock._total = int(bi[4])
            b._ref_arrival_s = now_s
            b._rejected_in_a_row = 0
            b._last_t_s = float(self._bf[1])
            b.samples += k
            del buf[:pos]
            parser.frames += k
            parser.frame_bytes += pos
            parser._need = 0
