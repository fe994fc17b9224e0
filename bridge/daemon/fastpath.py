"""The daemon's rules per sample for a block of samples (``bridge.xsens.fastread``), in one compiled call.

A read's common-case samples come from the session as arrays (``fastread.SampleBlock``). For each the daemon
needs the interval to integrate (``Daemon._sample_dt``: the device clock's step, 0 when unknown or 1 s or more,
the nominal period following it) and whether it goes out (``telemetry.Telemetry.due``: the monitoring pair's and
ODOMETRY's phase accumulators, ``Decimator.due``) and, for those that go out, their stamps (``clock.SampleClock``:
the read's point observed first, as ``Daemon._poll_device`` does, then each stamp in order). ``plan`` runs these
rules over the block in one numba call and lists the samples that go out with their stamps; the daemon then runs
the estimator over the stretches between them (one ``Estimator.batch`` each) and packs only those, each
monitoring pair by one more compiled call (``_pack_pair``, for ``wire.PairPacker``). One call for the plan rather
than three: after a sleep every call is cold here, about 20 µs each even for a compiled one (issue 12). The rules
are the Python ones, written again for the compiler: tests/bridge/daemon/test_daemon_fastpath.py holds ``plan``
to ``_sample_dt``, ``Telemetry.due`` and the clock's reference sample by sample, and the daemon's block path to
its per-sample path on the same bytes; tests/bridge/daemon/test_messages.py holds ``_pack_pair`` to pymavlink.
"""
from __future__ import annotations

import math
import sys
import threading

import numpy as np

from estimators._layout import O_EUL, O_Q, O_RATES, O_SIZE  # an estimator's output row (the batch kernel's)
from estimators.angles import wrap_pi as _wrap_pi  # the code base's one angle wrap (compiled here without fastmath)

from . import clock

_observe, _stamp = clock._observe, clock._stamp  # the clock's rules (its dispatchers once load_kernels ran)

OUT_QUAT, OUT_EULER, OUT_RATES = slice(O_Q, O_Q + 4), slice(O_EUL, O_EUL + 3), slice(O_RATES, O_RATES + 3)
SENT_MONITOR, SENT_ODOMETRY = 1, 2  # what a listed sample sends (``Plan.sent``'s second column)

DT_MAX_S = 1.0  # (as Daemon._sample_dt: an interval of a second or more is not integrated)
NOMINAL_GAIN = 0.02  # (as Daemon._sample_dt: the nominal period's smoothing)
DUE_SLACK = 1e-6  # (as Decimator.due)


def _due(phase: float, step: float) -> tuple[float, bool]:
    """``Decimator.due``: the phase after a step (rate · dt), and whether a whole interval has passed."""
    phase += step
    if phase < 1.0 - DUE_SLACK:
        return phase, False
    return (phase - 1.0 if phase < 2.0 else 0.0), True


def _plan(t_s, n, prev, nominal, att_phase, att_rate, odom_phase, odom_rate, odom_on, dts, sent, clock_state,
          clock_hull, observe_t_s, read_s, stamps):
    _observe(clock_state, clock_hull, observe_t_s, read_s)  # (NaN: observed already, or no device time)
    m = 0
    for i in range(n):
        t = t_s[i]
        # Daemon._sample_dt (a prev of NaN stands for None: both give 0)
        dt = 0.0
        if prev == prev and math.isfinite(t):
            d = t - prev
            if 0.0 < d < DT_MAX_S:
                nominal += NOMINAL_GAIN * (d - nominal)
                dt = d
        prev = t
        dts[i] = dt
        # Telemetry.due (a sample without a device time counts at the nominal rate)
        step = dt if t == t else nominal
        att_phase, monitor = _due(att_phase, att_rate * step)
        odom_phase, odom = _due(odom_phase, odom_rate * step)
        odom = odom and odom_on
        if monitor or odom:
            sent[m, 0] = i
            sent[m, 1] = (SENT_MONITOR if monitor else 0) | (SENT_ODOMETRY if odom else 0)
            stamps[m] = _stamp(clock_state, clock_hull, t, read_s)
            m += 1
    return m, prev, nominal, att_phase, odom_phase


# --- the monitoring pair, packed (``wire.PairPacker``) ---
PROTOCOL_MARKER_V2 = 0xFD  # MAVLink 2's first byte (``wire`` takes it, and the frame's sizes, from here)
HEADER_BYTES, CRC_BYTES = 10, 2  # a MAVLink 2 frame's header (the marker included) and checksum
# the two messages as the MAVLink common set defines them (``wire.PairPacker`` checks the dialect's against these):
# message id, CRC extra, payload bytes untruncated
ATTITUDE_QUATERNION_ID, ATTITUDE_QUATERNION_CRC_EXTRA, ATTITUDE_QUATERNION_BYTES = 31, 246, 48
ATTITUDE_ID, ATTITUDE_CRC_EXTRA, ATTITUDE_BYTES = 30, 39, 28
PAIR_BYTES_MAX = 2 * (HEADER_BYTES + CRC_BYTES) + ATTITUDE_QUATERNION_BYTES + ATTITUDE_BYTES  # both untruncated
PAIR_WORK_BYTES = 128 + ATTITUDE_QUATERNION_BYTES  # ``_pack_pair``'s array: the frames, then a payload's scratch at 128


def _frame(buf, at, payload, length, seq, system_id, component_id, msg_id, crc_extra):
    """One unsigned MAVLink 2 frame at ``buf[at:]`` from ``payload[:length]`` (its trailing zeros truncated,
    one byte kept; CRC-16/MCRF4XX over the header after the marker, the payload and the CRC extra); the next
    free index."""
    n = length
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    buf[at] = PROTOCOL_MARKER_V2
    buf[at + 1] = n
    buf[at + 2] = 0  # incompat flags: unsigned
    buf[at + 3] = 0
    buf[at + 4] = seq & 0xFF
    buf[at + 5] = system_id
    buf[at + 6] = component_id
    buf[at + 7] = msg_id & 0xFF
    buf[at + 8] = (msg_id >> 8) & 0xFF
    buf[at + 9] = (msg_id >> 16) & 0xFF
    for k in range(n):
        buf[at + HEADER_BYTES + k] = payload[k]
    end = at + HEADER_BYTES + n
    crc = 0xFFFF
    for k in range(at + 1, end + 1):
        byte = buf[k] if k < end else crc_extra
        tmp = (byte ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + CRC_BYTES


def _pack_pair(work, stamp_s, w, x, y, z, roll, pitch, yaw, wx, wy, wz, seq, system_id, component_id):
    """ATTITUDE_QUATERNION then ATTITUDE of one estimate into ``work[:PAIR_BYTES_MAX]`` (``Telemetry.send_values``'s
    values after its checks: the quaternion on the wire's hemisphere, the rates float32-safe); the bytes written.
    One array in (a compiled call's cost after a sleep grows with what it takes), its payload scratch at 128, seen
    as float32 and uint32 (little-endian: the wire's order)."""
    payload = work[128:128 + ATTITUDE_QUATERNION_BYTES]
    payload_u32, payload_f32 = payload.view(np.uint32), payload.view(np.float32)
    tb = int(stamp_s * 1000.0) & 0xFFFFFFFF
    payload_u32[0] = tb
    payload_f32[1], payload_f32[2], payload_f32[3], payload_f32[4] = w, x, y, z
    payload_f32[5], payload_f32[6], payload_f32[7] = wx, wy, wz
    for k in range(8, 12):
        payload_f32[k] = 0.0  # repr_offset_q: unused
    at = _frame(work, 0, payload, ATTITUDE_QUATERNION_BYTES, seq, system_id, component_id, ATTITUDE_QUATERNION_ID,
                ATTITUDE_QUATERNION_CRC_EXTRA)
    payload_u32[0] = tb
    payload_f32[1], payload_f32[2], payload_f32[3] = _wrap_pi(roll), _wrap_pi(pitch), _wrap_pi(yaw)
    payload_f32[4], payload_f32[5], payload_f32[6] = wx, wy, wz
    return _frame(work, at, payload, ATTITUDE_BYTES, seq + 1, system_id, component_id, ATTITUDE_ID, ATTITUDE_CRC_EXTRA)


_lock = threading.Lock()
_kernel = None
_pair_kernel = None


def load_kernels():
    """``plan``'s kernel, the session's reader (``fastread``), the sample clock's (``clock.load_kernels``) and the
    monitoring pair's packer (``load_pair_kernel``), compiled or loaded from the cache now; ``plan``'s."""
    global _kernel
    from bridge.xsens import fastread

    fastread.load_kernel()  # (numba imported the estimators' way first)
    clock.load_kernels()
    with _lock:
        if _kernel is None:
            import numba

            opts = {"cache": True, "nogil": True, "error_model": "numpy"}  # no fastmath: the Python rules' arithmetic
            g = globals()
            g["_due"] = numba.njit(inline="always", **opts)(g["_due"])
            g["_observe"], g["_stamp"] = clock._observe, clock._stamp  # (their dispatchers now)
            kernel = numba.njit(**opts)(_plan)
            # the first call compiles (or loads from the cache) for the types ``Plan.run`` passes: now; then its
            # compiled entry for them, called without numba's dispatch
            plan, sample_clock = Plan(1), clock.SampleClock()
            args = (np.zeros(1), 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, plan.dts, plan.sent, sample_clock.state,
                    sample_clock.hull, math.nan, 0.0, plan.stamps)
            kernel(*args)
            kernel = kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))
            _kernel = kernel
    load_pair_kernel()
    return _kernel


def load_pair_kernel():
    """``_pack_pair``'s compiled entry (numba; compiled, or loaded from the kernel cache, now); None on a big-endian
    machine (its float views would not be the wire's bytes: ``wire.PairPacker`` then packs in Python)."""
    global _pair_kernel
    if sys.byteorder != "little":
        return None
    with _lock:
        if _pair_kernel is None:
            from estimators import _jit

            _jit._compile_all()  # numba imported the estimators' way (their cache directory, no BLAS probe)
            import numba

            opts = {"cache": True, "nogil": True, "error_model": "numpy"}  # no fastmath: the wire's values exactly
            g = globals()
            g["_wrap_pi"] = numba.njit(inline="always", **opts)(_wrap_pi)
            g["_frame"] = numba.njit(inline="always", **opts)(g["_frame"])
            kernel = numba.njit(**opts)(_pack_pair)
            args = (np.zeros(PAIR_WORK_BYTES, dtype=np.uint8), 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0,
                    1, 1)
            kernel(*args)
            _pair_kernel = kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))
        return _pair_kernel


class Plan:
    """Preallocated arrays for ``plan`` over one block: the intervals, and the samples that go out."""

    def __init__(self, capacity: int):
        self.dts = np.zeros(capacity)
        self.sent = np.zeros((capacity, 2), dtype=np.int64)  # (index in the block, SENT_* bits)
        self.stamps = np.zeros(capacity)  # the boot-clock stamps of those samples, s
        self.out = np.zeros((capacity, O_SIZE))  # the estimator's rows for a stretch

    def run(self, t_s: np.ndarray, n: int, prev_t_s: float, dt_nominal_s: float, att_phase: float,
            att_rate_hz: float, odom_phase: float, odom_rate_hz: float, odom_on: bool, sample_clock,
            observe_t_s: float, read_s: float) -> tuple:
        """Intervals (``dts``) and the samples that go out (``sent[:m]``, their stamps ``stamps[:m]``) of ``t_s[:n]``
        from the daemon's state (``prev_t_s`` NaN for none) and its ``clock.SampleClock``, which first observes
        ``(observe_t_s, read_s)`` (NaN: not) and stamps them as read at ``read_s``; (m, prev_t_s, dt_nominal_s,
        att_phase, odom_phase) after them."""
        return (_kernel or load_kernels())(t_s, n, prev_t_s, dt_nominal_s, att_phase, att_rate_hz, odom_phase,
                                           odom_rate_hz, odom_on, self.dts, self.sent, sample_clock.state,
                                           sample_clock.hull, observe_t_s, read_s, self.stamps)
