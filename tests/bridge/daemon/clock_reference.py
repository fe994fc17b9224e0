"""The sample clock's rules in plain Python (lists, tuples, ``None``): the reference the compiled clock
(bridge/daemon/clock.py, whose docstring describes the rules) is held to, stamp for stamp. This is the clock the
daemon ran before it was compiled (issue 12 item 6); keep it as it is unless the rules change, and change both.
"""
from __future__ import annotations

# the rules' constants are the compiled clock's (what is compared here is the rules, not their values)
from bridge.daemon.clock import (ARRIVAL_BASELINE_S, JUMP_AHEAD_S, MAX_RISE, MIN_BASELINE_S, MIN_STEP_S, NEAR_ONE,
                                 QUARTZ_TOLERANCE, RATE_MAX, RATE_MIN, SETTLED_S, WINDOW_S)

RATE_BOUNDS = (RATE_MIN, RATE_MAX)


class ReferenceSampleClock:
    """Device time → boot-clock stamp (seconds since the daemon started), as bridge/daemon/clock.py describes."""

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
        """The fitted line's time of ``t_device_s`` once the hull spans ``ARRIVAL_BASELINE_S`` (else None): see
        ``SampleClock.arrival_s`` in bridge/daemon/clock.py."""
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
