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
"""
from __future__ import annotations

WINDOW_S = 30.0  # s of read time: hull vertices older than this drop out
MIN_BASELINE_S = 0.01  # s of read time the hull must span before its slope replaces the prior rate
MAX_RISE = 0.01  # the emitted line rises by at most this many s per s of read time ...
SETTLED_S = 1.0  # ... once the hull spans this much read time (before: at once, by the correction needed)
ARRIVAL_BASELINE_S = 0.25  # s of read time the hull must span before arrival_s predicts (see there)
JUMP_AHEAD_S = 0.5  # a point this far below the fitted line is another clock (no read is that early)
RATE_BOUNDS = (0.01, 100.0)  # host s per device s: a fit outside is noise (a stall between two reads)
NEAR_ONE = 0.2  # a fitted rate this close to 1 is a quartz's ...
QUARTZ_TOLERANCE = 2e-4  # ... and held within this of 1 (two ±50 ppm quartz apart, twice)
MIN_STEP_S = 1e-6  # stamps strictly increase by at least this


class SampleClock:
    """Device time → boot-clock stamp (seconds since the daemon started), see the module docstring."""

    def __init__(self) -> None:
        self.rate = 1.0  # host s per device s of the fitted line
        self.offset_s: float | None = None  # the fitted line's offset: read_s at t_device_s = 0, minus delay
        self._emit_offset_s: float | None = None  # the emitted line's offset ...
        self._emitted_slope = 1.0  # ... and slope (the fitted one's as of the last read)
        self._hull: list[tuple[float, float]] = []  # lower hull vertices (t_device_s, read_s), oldest first
        self._last_device_s: float | None = None
        self._last_read_s: float | None = None
        self._last_stamp_s = -1.0
        self.restarts = 0  # device clock restarts seen (reconnects and clocks going back), for diagnostics

    def restart(self) -> None:
        """The device (re)connected: its clock may have restarted. The rate and the last stamp are kept."""
        self._hull.clear()
        self.offset_s = None
        self._emit_offset_s = None
        self._last_device_s = None
        self._last_read_s = None

    def observe(self, t_device_s: float, read_s: float) -> None:
        """A read at ``read_s`` whose newest sample has device time ``t_device_s``: the envelope's new point."""
        if t_device_s != t_device_s:
            return
        last = self._last_device_s
        if last is not None and t_device_s <= last:
            if t_device_s == last:
                return  # the same newest sample again: nothing new
            self.restarts += 1
            self.restart()  # the device clock went back
        elif self.offset_s is not None and read_s - (self.rate * t_device_s + self.offset_s) < -JUMP_AHEAD_S:
            self.restarts += 1
            self.restart()  # the device clock jumped ahead: another clock
        self._add_vertex(t_device_s, read_s)
        self._fit(t_device_s, read_s)
        self._emit(t_device_s, read_s)
        self._last_device_s = t_device_s
        self._last_read_s = read_s

    def stamp(self, t_device_s: float, read_s: float) -> float:
        """The stamp of a sample with device time ``t_device_s`` read at boot-clock time ``read_s`` (after
        ``observe`` for its burst; without it, the sample is its own burst)."""
        if t_device_s != t_device_s:  # NaN: no device clock
            stamp = read_s
        else:
            last = self._last_device_s
            if self._emit_offset_s is None or last is None or t_device_s > last:
                self.observe(t_device_s, read_s)
            stamp = min(self.rate * t_device_s + self._emit_offset_s, read_s)
        last_stamp = self._last_stamp_s
        if stamp <= last_stamp:
            # strictly increasing, and never in the future: within what is left up to the read time (a
            # device without a clock stamps a burst at one read time: it goes MIN_STEP_S past it)
            stamp = last_stamp + MIN_STEP_S
            if stamp > read_s and last_stamp < 0.5 * (last_stamp + read_s) < read_s:
                stamp = 0.5 * (last_stamp + read_s)
        self._last_stamp_s = stamp
        return stamp

    def arrival_s(self, t_device_s: float) -> float | None:
        """The earliest boot-clock time a sample of device time ``t_device_s`` can be read at: the fitted line,
        the least delay seen. Only once the hull spans ``ARRIVAL_BASELINE_S`` of read time (else None: at the
        start, after a restart, without a device clock), for the daemon to sleep until shortly before a sample
        it needs. A prediction looks one output interval ahead (20 ms at 50 Hz out), so a quarter second of
        baseline is enough: a rate off by the reads' jitter over it (0.1 ms / 0.25 s, 400 ppm) moves it by
        8 µs; a least delay not seen yet makes a wake late, and the daemon's margin grows after a late wake.
        Until then every frame wakes the loop: 2000 wake-ups in the first second at 2 kHz with ``SETTLED_S``."""
        hull = self._hull
        if self.offset_s is None or len(hull) < 2 or hull[-1][1] - hull[0][1] < ARRIVAL_BASELINE_S:
            return None
        return self.rate * t_device_s + self.offset_s

    # --- the lower envelope ---
    def _add_vertex(self, x: float, y: float) -> None:
        hull = self._hull
        # Andrew's monotone chain, lower half: drop vertices that the new point makes non-convex
        while len(hull) >= 2:
            (x0, y0), (x1, y1) = hull[-2], hull[-1]
            if (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) > 0:
                break
            hull.pop()
        hull.append((x, y))
        # old vertices drop out (the newest two stay: a slope needs them)
        drop = 0
        while len(hull) - drop > 2 and y - hull[drop][1] > WINDOW_S:
            drop += 1
        if drop:
            del hull[:drop]

    def _fit(self, x_now: float, y_now: float) -> None:
        hull = self._hull
        rate = self.rate
        if len(hull) >= 2 and hull[-1][1] - hull[0][1] >= MIN_BASELINE_S:
            mid = 0.5 * (hull[0][0] + x_now)
            k = 1
            while k < len(hull) - 1 and hull[k][0] < mid:
                k += 1
            (x0, y0), (x1, y1) = hull[k - 1], hull[k]
            slope = (y1 - y0) / (x1 - x0)
            if abs(slope - 1.0) <= NEAR_ONE:
                # a quartz, seen through the reads' jitter or a source that lags the wall clock for a while
                # (a busy simulation): the rate within the quartz's tolerance, under every vertex
                rate = min(max(slope, 1.0 - QUARTZ_TOLERANCE), 1.0 + QUARTZ_TOLERANCE)
            elif RATE_BOUNDS[0] <= slope <= RATE_BOUNDS[1]:
                self.rate = slope
                self.offset_s = y0 - slope * x0
                return
        # the line of that rate below every vertex
        self.rate = rate
        self.offset_s = min(y - rate * x for x, y in hull)

    def _emit(self, x_now: float, y_now: float) -> None:
        fitted = self.rate * x_now + self.offset_s
        if self._emit_offset_s is None:
            emitted = fitted
        else:
            # the emitted line at the new point, as it was (slope changes turn it about this point)
            was = self._emitted_slope * x_now + self._emit_offset_s
            settled = self._hull[-1][1] - self._hull[0][1] >= SETTLED_S
            rise = MAX_RISE * max(0.0, y_now - self._last_read_s) if settled else fitted - was
            emitted = min(fitted, was + rise)  # down at once, up at a bounded rate once settled
        emitted = min(emitted, y_now)  # never in the future
        self._emitted_slope = self.rate
        self._emit_offset_s = emitted - self.rate * x_now
