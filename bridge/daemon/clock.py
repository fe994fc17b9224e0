"""Each sample's time on the bridge's boot clock, from the MTi's own clock (issue 11 item 2).

The MTi stamps every sample (SampleTimeFine, 10 kHz ticks, unwrapped into ``ImuSample.t_s``), but its
clock has its own origin and rate. The daemon reads samples later than they were taken, by a varying
delay (UART transfer, USB latency timer, the kernel, the loop), and several in one burst. A sample's stamp is
its device time mapped onto the boot clock (``time.monotonic()`` − the daemon's start):

    stamp_s = t_device_s + offset_s,   offset_s = the lower envelope of (read_s − t_device_s)

The lower envelope is the least delay seen: every read can only be late, never early, so the smallest
``read − device`` is the closest to the true offset. It is taken once per read, from the newest sample of
the burst (``observe``), before any sample of the burst is stamped: the older ones were read later than
they were taken, not earlier. It may rise by at most ``MAX_DRIFT`` (100 ppm: two
quartz clocks of ±50 ppm apart) per second of device time, so it follows a device clock
that runs slower than the host's, and drops at once when a shorter delay is seen. Hence:

- samples read in one burst keep their device spacing (each its own stamp);
- stamps never lie in the future (``stamp ≤ read time``) and strictly increase;
- the spacing of stamps equals the spacing of device times except while the envelope moves (at most
  100 µs per second), so a receiver can match a message to its sample by stamp alone.

Without a device time (``t_s`` NaN: a legacy MTi configured without SampleTimeFine) the read time is
the stamp. After a reconnect (the device clock may restart) the envelope starts again.
"""
from __future__ import annotations

MAX_DRIFT = 100e-6  # s of envelope rise per s of device time
MIN_STEP_S = 1e-6  # stamps strictly increase by at least this


class SampleClock:
    """Device time → boot-clock stamp (seconds since the daemon started)."""

    def __init__(self) -> None:
        self.offset_s: float | None = None
        self._last_device_s: float | None = None
        self._last_stamp_s = -1.0

    def restart(self) -> None:
        """The device (re)connected: its clock may have restarted."""
        self.offset_s = None
        self._last_device_s = None

    def observe(self, t_device_s: float, read_s: float) -> None:
        """A read at ``read_s`` whose newest sample has device time ``t_device_s``: the envelope's new point."""
        if t_device_s != t_device_s:
            return
        raw = read_s - t_device_s
        offset = self.offset_s
        last = self._last_device_s
        if offset is None or last is None or t_device_s < last:
            offset = raw  # first read, or the device clock went back: start again
        else:
            offset += MAX_DRIFT * (t_device_s - last)
            if raw < offset:
                offset = raw
        self.offset_s = offset
        self._last_device_s = t_device_s

    def stamp(self, t_device_s: float, read_s: float) -> float:
        """The stamp of a sample with device time ``t_device_s`` read at boot-clock time ``read_s`` (after
        ``observe`` for its burst; without it, the sample is its own burst)."""
        if t_device_s != t_device_s:  # NaN: no device clock
            stamp = read_s
        else:
            last = self._last_device_s
            if self.offset_s is None or last is None or t_device_s > last or t_device_s < last - 1.0:
                self.observe(t_device_s, read_s)
            stamp = t_device_s + self.offset_s
        if stamp <= self._last_stamp_s:
            stamp = self._last_stamp_s + MIN_STEP_S
        self._last_stamp_s = stamp
        return stamp
