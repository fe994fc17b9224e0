"""Each sample's time on the bridge's boot clock, from the MTi's own clock (issue 11 item 2).

The MTi stamps every sample (SampleTimeFine, 10 kHz ticks, unwrapped into ``ImuSample.t_s``), but its
clock has its own origin and its own rate: a quartz 1 ± 100 ppm of the host's, or, for the emulated MTi
replaying a recording at ``--speed s``, ``s`` times the host's. The daemon reads samples later than they
were taken, by a varying delay (UART transfer, USB latency timer, the kernel, the loop), and several in one
burst. A sample's stamp is its device time mapped onto the boot clock (``time.monotonic()`` − the daemon's
start) by a straight line, slope and offset both estimated:

    stamp_s = rate · t_device_s + offset_s        (rate: host seconds per device second)

Estimate: the lower envelope
    Each read gives one point ``(t_device_s, read_s)`` from the newest sample of its burst (``observe``),
    taken before any sample of the burst is stamped (the older ones were read later than they were taken,
    not earlier). A read can only be late, never early: every point lies on or above the true line
    ``read = rate · t_device + offset + least delay``. The points with the least delay are the vertices of
    the points' **lower convex hull**, and any hull edge, extended, lies below every point it spans. The
    line used is the edge over the middle of the window (the hull edge that spans the midpoint of the oldest
    kept vertex and the newest point): of the lines below all points it is (nearly) the one closest to them
    on average, the linear-programming estimate of clock skew over one-way delays, which a few late reads
    cannot tilt. The hull is kept incrementally (Andrew's monotone chain: points arrive in device-time order;
    a point above the hull is never needed again, so a read costs O(1) amortised), and vertices older than
    ``WINDOW_S`` of read time drop out (the window then starts at the oldest vertex left), so the rate
    follows a quartz that drifts with temperature. While the hull spans less than ``MIN_BASELINE_S`` (10 ms)
    of read time (the start, and after a restart) the rate is the previous estimate (1 at the first start).
    The first slopes, from a short baseline, carry the reads' jitter (a few % over the first tens of ms),
    and that is the better choice: at the emulator's ``--speed 4`` a prior rate held for longer makes the
    first stamps collapse onto the read times.

    A fitted rate within ``NEAR_ONE`` (20 %) of 1 is taken for a quartz: the rate is held within
    ``QUARTZ_TOLERANCE`` (200 ppm) of 1 and the line is the one of that slope below every vertex (the least
    delay). A real MTi is within 100 ppm; a fit several % off 1 is the reads' jitter over a short baseline or
    a source that lags the wall clock for a while (the closed loop's simulation on a busy machine: 2–8 %
    for a second, measured), and following it would bend the stamps with every lag instead of keeping the
    device's spacing. The emulator's ``--speed`` is followed as fitted from 0.8 down and from 1.25 up
    (0.25…4 in the tests); speeds in between are stamped as real time (device spacing within 200 ppm,
    stamps on the least delay, like a fast quartz).

Stamps: what moves and how fast
    The stamps follow a second line of the fitted slope, the **emitted** line, kept continuous at the newest
    point when the slope is refitted, and moved towards the fitted line:

    - down at once when the fitted line (or the read itself) is below it: a stamp is never in the future
      (``stamp ≤ read time``); the step back is exactly the correction needed (a shorter delay seen);
    - up by at most ``MAX_RISE`` (1 %) of the read time elapsed since the last read once the hull spans
      ``SETTLED_S`` (a second) of read time: a fitted line that rises (a refitted slope, an expired vertex)
      moves the stamps forward smoothly, never by more than the correction needed. In the first second
      (and the first after a restart) the slope is still being learnt from a short baseline and the
      emitted line follows the fitted one at once, up as down: one step forward of the correction needed
      rather than stamps that lag the samples for seconds.

    Samples of one burst get ``rate ·`` their device spacing (each its own stamp, ≤ the read time because
    they are older than the burst's newest sample). Stamps strictly increase (by ``MIN_STEP_S``, or by half
    what is left up to the read time when that is less): a correction back by more than a sample interval
    holds the next stamps just above the previous one until the line has passed it.

Start, backlog, restart
    The first read may hold a backlog (the device streamed before the daemon read): its newest sample is
    the point, the older ones are stamped back from it at the prior rate. A device clock that goes back
    (a reconnect, a device restart: ``restart`` or a device time below the last one) or that jumps ahead of
    the line by more than ``JUMP_AHEAD_S`` (no read is early by that much: another clock) starts the hull
    again from the new point; the rate estimate and the last stamp are kept, so stamps keep increasing.

Predicting an arrival (``arrival_s``)
    A sample can be read no earlier than the fitted line: the daemon sleeps until shortly before the line's
    time of the next sample it sends, once the hull spans ``ARRIVAL_BASELINE_S`` (a quarter second). Reads
    that are late (a backlog read in one go after such a sleep) add points above the hull: they never lower
    the line; the prompt reads of the samples it sends keep the envelope's vertices.

Without a device time (``t_s`` NaN: a legacy MTi configured without SampleTimeFine) the read time is
the stamp (the samples of one burst ``MIN_STEP_S`` apart).
Compiled (issue 12 item 6)
    The daemon observes and stamps at every output wake-up, in the first microseconds after a sleep, when
    every line of Python it runs is cold: this clock in Python cost 60–80 µs of an output's latency there.
    So the rules above are written once more over arrays, compiled by numba (``load_kernels``; the daemon
    and ``warm-up`` load them with its other kernels): the state in one float64 vector (``None`` is NaN),
    the hull's vertices in a preallocated array of ``HULL_CAPACITY`` rows (at the capacity the oldest vertex
    drops out first, a shorter window than ``WINDOW_S``: 4096 vertices are more than a 30 s window of the
    prompt reads ever keeps). No fastmath: the same operations in the same order as the rules in Python,
    which tests/bridge/daemon/clock_reference.py keeps as the reference and
    tests/bridge/daemon/test_clocks_and_signing.py holds this clock to, stamp for stamp.
"""

from __future__ import annotations

import math
import threading

import numpy as np

WINDOW_S = 30.0  # s of read time: hull vertices older than this drop out
MIN_BASELINE_S = 0.01  # s of read time the hull must span before its slope replaces the prior rate
MAX_RISE = 0.01  # the emitted line rises by at most this many s per s of read time ...
SETTLED_S = 1.0  # ... once the hull spans this much read time (before: at once, by the correction needed)
ARRIVAL_BASELINE_S = 0.25  # s of read time the hull must span before arrival_s predicts (see there)
JUMP_AHEAD_S = 0.5  # a point this far below the fitted line is another clock (no read is that early)
RATE_MIN, RATE_MAX = 0.01, 100.0  # host s per device s: a fit outside is noise (a stall between two reads)
NEAR_ONE = 0.2  # a fitted rate this close to 1 is a quartz's ...
QUARTZ_TOLERANCE = 2e-4  # ... and held within this of 1 (two ±50 ppm quartz apart, twice)
MIN_STEP_S = 1e-6  # stamps strictly increase by at least this
HULL_CAPACITY = 4096  # hull vertices kept at most (the oldest drop out first)

# the state vector (NaN: none yet)
RATE = 0  # host s per device s of the fitted line
OFFSET = 1  # the fitted line's offset: read_s at t_device_s = 0, minus the least delay
EMIT_OFFSET = 2  # the emitted line's offset ...
EMIT_SLOPE = 3  # ... and slope (the fitted one's as of the last read)
LAST_DEVICE = 4  # the newest point's device time ...
LAST_READ = 5  # ... and read time
LAST_STAMP = 6
RESTARTS = 7  # device clock restarts seen (reconnects and clocks going back), for diagnostics
HULL_START = 8  # the hull's vertices are rows HULL_START .. HULL_START + HULL_N - 1 of the hull array, oldest first
HULL_N = 9
STATE_SIZE = 10


def _restart(s):
    s[OFFSET] = math.nan
    s[EMIT_OFFSET] = math.nan
    s[LAST_DEVICE] = math.nan
    s[LAST_READ] = math.nan
    s[HULL_START] = 0.0
    s[HULL_N] = 0.0


def _add_vertex(s, hull, x, y):
    a, n = int(s[HULL_START]), int(s[HULL_N])
    # Andrew's monotone chain, lower half: drop vertices that the new point makes non-convex
    while n >= 2:
        x0, y0 = hull[a + n - 2, 0], hull[a + n - 2, 1]
        x1, y1 = hull[a + n - 1, 0], hull[a + n - 1, 1]
        if (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) > 0:
            break
        n -= 1
    if a + n == hull.shape[0]:  # the array's end: the vertices back to its start (the oldest out if full)
        if n == hull.shape[0]:
            a, n = a + 1, n - 1
        for i in range(n):
            hull[i, 0], hull[i, 1] = hull[a + i, 0], hull[a + i, 1]
        a = 0
    hull[a + n, 0], hull[a + n, 1] = x, y
    n += 1
    # old vertices drop out (the newest two stay: a slope needs them)
    while n > 2 and y - hull[a, 1] > WINDOW_S:
        a, n = a + 1, n - 1
    s[HULL_START], s[HULL_N] = a, n


def _fit(s, hull, x_now):
    a, n = int(s[HULL_START]), int(s[HULL_N])
    rate = s[RATE]
    if n >= 2 and hull[a + n - 1, 1] - hull[a, 1] >= MIN_BASELINE_S:
        mid = 0.5 * (hull[a, 0] + x_now)
        k = 1
        while k < n - 1 and hull[a + k, 0] < mid:
            k += 1
        x0, y0 = hull[a + k - 1, 0], hull[a + k - 1, 1]
        x1, y1 = hull[a + k, 0], hull[a + k, 1]
        slope = (y1 - y0) / (x1 - x0)
        if abs(slope - 1.0) <= NEAR_ONE:
            # a quartz, seen through the reads' jitter or a source that lags the wall clock for a while
            # (a busy simulation): the rate within the quartz's tolerance, under every vertex
            rate = min(max(slope, 1.0 - QUARTZ_TOLERANCE), 1.0 + QUARTZ_TOLERANCE)
        elif RATE_MIN <= slope <= RATE_MAX:
            s[RATE] = slope
            s[OFFSET] = y0 - slope * x0
            return
    # the line of that rate below every vertex
    s[RATE] = rate
    offset = math.inf
    for i in range(a, a + n):
        v = hull[i, 1] - rate * hull[i, 0]
        if v < offset:
            offset = v
    s[OFFSET] = offset


def _emit(s, hull, x_now, y_now):
    rate = s[RATE]
    fitted = rate * x_now + s[OFFSET]
    if s[EMIT_OFFSET] != s[EMIT_OFFSET]:
        emitted = fitted
    else:
        # the emitted line at the new point, as it was (slope changes turn it about this point)
        was = s[EMIT_SLOPE] * x_now + s[EMIT_OFFSET]
        a, n = int(s[HULL_START]), int(s[HULL_N])
        if hull[a + n - 1, 1] - hull[a, 1] >= SETTLED_S:
            rise = MAX_RISE * max(0.0, y_now - s[LAST_READ])
        else:
            rise = fitted - was
        emitted = min(fitted, was + rise)  # down at once, up at a bounded rate once settled
    emitted = min(emitted, y_now)  # never in the future
    s[EMIT_SLOPE] = rate
    s[EMIT_OFFSET] = emitted - rate * x_now


def _observe(s, hull, t_device_s, read_s):
    if t_device_s != t_device_s:
        return
    last = s[LAST_DEVICE]
    if last == last and t_device_s <= last:
        if t_device_s == last:
            return  # the same newest sample again: nothing new
        s[RESTARTS] += 1.0
        _restart(s)  # the device clock went back
    elif s[OFFSET] == s[OFFSET] and read_s - (s[RATE] * t_device_s + s[OFFSET]) < -JUMP_AHEAD_S:
        s[RESTARTS] += 1.0
        _restart(s)  # the device clock jumped ahead: another clock
    _add_vertex(s, hull, t_device_s, read_s)
    _fit(s, hull, t_device_s)
    _emit(s, hull, t_device_s, read_s)
    s[LAST_DEVICE] = t_device_s
    s[LAST_READ] = read_s


def _stamp(s, hull, t_device_s, read_s):
    if t_device_s != t_device_s:  # NaN: no device clock
        stamp = read_s
    else:
        last = s[LAST_DEVICE]
        if s[EMIT_OFFSET] != s[EMIT_OFFSET] or last != last or t_device_s > last:
            _observe(s, hull, t_device_s, read_s)
        stamp = min(s[RATE] * t_device_s + s[EMIT_OFFSET], read_s)
    last_stamp = s[LAST_STAMP]
    if stamp <= last_stamp:
        # strictly increasing, and never in the future: within what is left up to the read time (a
        # device without a clock stamps a burst at one read time: it goes MIN_STEP_S past it)
        stamp = last_stamp + MIN_STEP_S
        if stamp > read_s and last_stamp < 0.5 * (last_stamp + read_s) < read_s:
            stamp = 0.5 * (last_stamp + read_s)
    s[LAST_STAMP] = stamp
    return stamp


def _arrival(s, hull, t_device_s):
    a, n = int(s[HULL_START]), int(s[HULL_N])
    if s[OFFSET] != s[OFFSET] or n < 2 or hull[a + n - 1, 1] - hull[a, 1] < ARRIVAL_BASELINE_S:
        return math.nan
    return s[RATE] * t_device_s + s[OFFSET]


_lock = threading.Lock()
_kernels = None  # (observe, stamp, arrival, restart): compiled entries, once loaded


def load_kernels():
    """The clock's kernels, compiled (or loaded from the kernel cache) now: (observe, stamp, arrival, restart)."""
    global _kernels
    with _lock:
        if _kernels is None:
            from estimators import _jit

            _jit._compile_all()  # numba imported the estimators' way (their cache directory, no BLAS probe)
            import numba

            opts = {"cache": True, "nogil": True, "error_model": "numpy"}  # no fastmath: the rules' arithmetic
            g = globals()
            for name in ("_restart", "_add_vertex", "_fit", "_emit", "_observe", "_stamp", "_arrival"):
                g[name] = numba.njit(**opts)(g[name])  # (the later ones call the earlier ones' dispatchers)
            s, hull = _new_state()
            entries = []
            # the first call compiles (or loads from the cache) for the types the clock passes: now; then its
            # compiled entry for them, called without numba's dispatch
            for name, args in (("_observe", (s, hull, 1.0, 1.0)), ("_stamp", (s, hull, 1.0, 1.0)),
                               ("_arrival", (s, hull, 1.0)), ("_restart", (s,))):
                func = g[name]
                func(*args)
                entries.append(func.compile(tuple(func.typeof_pyval(a) for a in args)))
            _kernels = tuple(entries)
        return _kernels


def _new_state() -> tuple[np.ndarray, np.ndarray]:
    s = np.full(STATE_SIZE, math.nan)
    s[RATE] = 1.0
    s[EMIT_SLOPE] = 1.0
    s[LAST_STAMP] = -1.0
    s[RESTARTS] = 0.0
    s[HULL_START] = 0.0
    s[HULL_N] = 0.0
    return s, np.zeros((HULL_CAPACITY, 2))


class SampleClock:
    """Device time → boot-clock stamp (seconds since the daemon started), see the module docstring. The state is
    ``state`` and ``hull`` (arrays a compiled caller may pass to the kernels of ``load_kernels`` itself)."""

    def __init__(self) -> None:
        self.state, self.hull = _new_state()
        self._kernels = _kernels  # (None: loaded at the first use; the daemon loads them at its start)

    def _load(self) -> tuple:
        self._kernels = load_kernels()
        return self._kernels

    @property
    def rate(self) -> float:
        """Host s per device s of the fitted line."""
        return float(self.state[RATE])

    @property
    def offset_s(self) -> float | None:
        """The fitted line's offset: read_s at t_device_s = 0, minus the least delay (None before a point)."""
        v = float(self.state[OFFSET])
        return None if v != v else v

    @property
    def restarts(self) -> int:
        """Device clock restarts seen (reconnects and clocks going back), for diagnostics."""
        return int(self.state[RESTARTS])

    def restart(self) -> None:
        """The device (re)connected: its clock may have restarted. The rate and the last stamp are kept."""
        (self._kernels or self._load())[3](self.state)

    def observe(self, t_device_s: float, read_s: float) -> None:
        """A read at ``read_s`` whose newest sample has device time ``t_device_s``: the envelope's new point."""
        (self._kernels or self._load())[0](self.state, self.hull, t_device_s, read_s)

    def stamp(self, t_device_s: float, read_s: float) -> float:
        """The stamp of a sample with device time ``t_device_s`` read at boot-clock time ``read_s`` (after
        ``observe`` for its burst; without it, the sample is its own burst)."""
        return (self._kernels or self._load())[1](self.state, self.hull, t_device_s, read_s)

    def arrival_s(self, t_device_s: float) -> float | None:
        """The earliest boot-clock time a sample of device time ``t_device_s`` can be read at: the fitted line,
        the least delay seen. Only once the hull spans ``ARRIVAL_BASELINE_S`` of read time (else None: at the
        start, after a restart, without a device clock), for the daemon to sleep until shortly before a sample
        it needs. A prediction looks one output interval ahead (20 ms at 50 Hz out), so a quarter second of
        baseline is enough: a rate off by the reads' jitter over it (0.1 ms / 0.25 s, 400 ppm) moves it by
        8 µs; a least delay not seen yet makes a wake late, and the daemon's margin grows after a late wake.
        Until then every frame wakes the loop: 2000 wake-ups in the first second at 2 kHz with ``SETTLED_S``."""
        v = (self._kernels or self._load())[2](self.state, self.hull, t_device_s)
        return None if v != v else v
