"""The daemon's rules per sample for a block of samples (``bridge.xsens.fastread``), in one compiled call.

A read's common-case samples come from the session as arrays (``fastread.SampleBlock``). For each the daemon
needs the interval to integrate (``Daemon._sample_dt``: the device clock's step, 0 when unknown or 1 s or more,
the nominal period following it) and whether it goes out (``telemetry.Telemetry.due``: the monitoring pair's and
ODOMETRY's phase accumulators, ``Decimator.due``). ``plan`` runs both rules over the block in one numba call and
lists the samples that go out; the daemon then runs the estimator over the stretches between them (one
``Estimator.batch`` each) and packs only those. The rules are the Python ones, written again for the compiler:
tests/bridge/daemon/test_daemon_fastpath.py holds ``plan`` to ``_sample_dt`` + ``Telemetry.due`` sample by
sample, and the daemon's block path to its per-sample path on the same bytes.
"""
from __future__ import annotations

import math
import threading

import numpy as np

from estimators._layout import O_EUL, O_Q, O_RATES, O_SIZE  # an estimator's output row (the batch kernel's)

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


def _plan(t_s, n, prev, nominal, att_phase, att_rate, odom_phase, odom_rate, odom_on, dts, sent):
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
            m += 1
    return m, prev, nominal, att_phase, odom_phase


_lock = threading.Lock()
_kernel = None


def load_kernels():
    """``plan``'s kernel and the session's reader (``fastread``), compiled or loaded from the cache now."""
    global _kernel
    from bridge.xsens import fastread

    fastread.load_kernel()  # (numba imported the estimators' way first)
    with _lock:
        if _kernel is None:
            import numba

            opts = {"cache": True, "nogil": True, "error_model": "numpy"}  # no fastmath: the Python rules' arithmetic
            g = globals()
            g["_due"] = numba.njit(inline="always", **opts)(g["_due"])
            kernel = numba.njit(**opts)(_plan)
            # the first call compiles (or loads from the cache) for the types ``Plan.run`` passes: now; then its
            # compiled entry for them, called without numba's dispatch
            plan = Plan(1)
            args = (np.zeros(1), 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, plan.dts, plan.sent)
            kernel(*args)
            kernel = kernel.compile(tuple(kernel.typeof_pyval(a) for a in args))
            _kernel = kernel
        return _kernel


class Plan:
    """Preallocated arrays for ``plan`` over one block: the intervals, and the samples that go out."""

    def __init__(self, capacity: int):
        self.dts = np.zeros(capacity)
        self.sent = np.zeros((capacity, 2), dtype=np.int64)  # (index in the block, SENT_* bits)
        self.out = np.zeros((capacity, O_SIZE))  # the estimator's rows for a stretch

    def run(self, t_s: np.ndarray, n: int, prev_t_s: float, dt_nominal_s: float, att_phase: float,
            att_rate_hz: float, odom_phase: float, odom_rate_hz: float, odom_on: bool) -> tuple:
        """Intervals (``dts``) and the samples that go out (``sent[:m]``) of ``t_s[:n]`` from the daemon's state
        (``prev_t_s`` NaN for none); (m, prev_t_s, dt_nominal_s, att_phase, odom_phase) after them."""
        return (_kernel or load_kernels())(t_s, n, prev_t_s, dt_nominal_s, att_phase, att_rate_hz, odom_phase,
                                           odom_rate_hz, odom_on, self.dts, self.sent)
