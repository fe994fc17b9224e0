"""The time synchronisation microservice (MAVLink guide, "Time Synchronization Protocol v2"): TIMESYNC (111).

Both halves of the two-way exchange:

- **answering**: a TIMESYNC with ``tc1 == 0`` is a request; the answer mirrors its ``ts1``, carries this
  bridge's clock in ``tc1`` (ns) and targets the requester;
- **asking**: while an autopilot is on the link, the bridge sends requests to it (``ts1`` = the boot clock in
  ns, 10 Hz until converged, then 4 Hz). An answer from it (only from it: a ground station answers too) (``tc1 ≠ 0``, ``ts1`` our own request's stamp,
  targeted at us) gives one offset sample, the autopilot's clock minus ours at the middle of the round trip:

      offset_ns = tc1 − (ts1 + now_ns) / 2,       rtt = now_ns − ts1

  A late read of the answer (the loop busy, the scheduler) makes the round trip longer and shifts the middle,
  so the estimate is the sample with the shortest round trip among the last ``WINDOW`` (2.5 s at 4 Hz: two
  quartz clocks drift apart by less than 0.2 ms in that time); samples with a round trip above
  ``MAX_RTT_NS`` are dropped; a sample more than ``RESET_NS`` away from the estimate five times in a row (the
  autopilot rebooted) starts again. Converged after ``CONVERGED_AFTER`` samples.

The bridge's MAVLink clock (``now_ns``: ODOMETRY ``time_usec``, and ``tc1`` in answers) is the autopilot's
clock once converged, and the boot clock before. Answering in the same clock as the stamps matters: PX4 maps
every ODOMETRY ``time_usec`` through its own TIMESYNC estimate of the sender's clock
(``MavlinkReceiver::handle_message_odometry`` → ``sync_stamp``), so an answer in the autopilot's clock makes
PX4's estimate ≈ 0 and its mapping the identity, consistent with the stamps it receives; ArduPilot maps
ODOMETRY stamps by its own jitter correction (any monotonic clock works).

The time base changes, and ODOMETRY's ``time_usec`` jumps by the two clocks' offset (backwards when the
autopilot's clock is behind the bridge's boot clock), each time ``converged`` flips: on convergence (boot →
autopilot), when the autopilot's clock jumps (autopilot → boot until synchronised again) and when the
autopilot falls silent (``reset``). ``time_base_epoch`` counts these changes; telemetry adds it to
ODOMETRY's ``reset_counter``, which both autopilots read as a discontinuity: PX4's EKF2 treats a changed
counter as an external-vision reset (``ev_control``: ``ev_reset``), ArduPilot's ``AP_VisualOdom`` backend
ignores the stream for a second after a change (``VISUALODOM_RESET_IGNORE_DURATION_MS``) rather than fuse
across the jump.
"""
from __future__ import annotations

import logging
from collections import deque
from typing import Callable

log = logging.getLogger(__name__)

MAX_RTT_NS = 50_000_000  # a longer round trip says nothing useful about the offset
WINDOW = 10
RESET_NS = 10_000_000  # 10 ms away from the estimate ...
RESET_AFTER = 5  # ... this many times in a row: the other clock jumped
CONVERGED_AFTER = 5
REQUEST_INTERVAL_FAST_S = 0.1
REQUEST_INTERVAL_S = 0.25


class TimeSync:
    """Offset of the autopilot's clock from the boot clock, and the TIMESYNC messages."""

    def __init__(self, dialect, boot_ns: Callable[[], int]):
        self.dialect = dialect
        self.boot_ns = boot_ns
        self.offset_ns: float | None = None
        self.good_samples = 0
        self.last_rtt_ns: int | None = None
        self._window: deque[tuple[int, float]] = deque(maxlen=WINDOW)  # (round trip, offset) samples
        self._far_in_a_row = 0
        self._next_request_s = 0.0
        self.peer: tuple[int, int] | None = None  # whose clock: the autopilot's (system, component)
        self.time_base_epoch = 0  # changes of the MAVLink clock's base (boot ↔ autopilot) so far

    @property
    def converged(self) -> bool:
        return self.offset_ns is not None and self.good_samples >= CONVERGED_AFTER

    def now_ns(self) -> int:
        """The bridge's MAVLink clock: the autopilot's once converged, else the boot clock."""
        return self.to_mavlink_ns(self.boot_ns())

    def to_mavlink_ns(self, boot_ns: int) -> int:
        if self.converged:
            return int(boot_ns + self.offset_ns)
        return boot_ns

    def reset(self) -> None:
        if self.converged:
            self.time_base_epoch += 1  # back on the boot clock
        self.offset_ns = None
        self.good_samples = 0
        self._window.clear()
        self._far_in_a_row = 0

    # --- the exchange ---
    def request_due(self, now_s: float) -> bool:
        if now_s < self._next_request_s:
            return False
        self._next_request_s = now_s + (REQUEST_INTERVAL_S if self.converged else REQUEST_INTERVAL_FAST_S)
        return True

    def next_request_s(self) -> float:
        return self._next_request_s

    def request(self, target_system: int, target_component: int):
        self.peer = (target_system, target_component)
        return self.dialect.MAVLink_timesync_message(0, self.boot_ns(), target_system, target_component)

    def handle(self, msg, own_system: int, own_component: int):
        """A received TIMESYNC: the answer to send back for a request, None otherwise (an answer to our own
        request updates the offset)."""
        if msg.tc1 == 0:
            return self.dialect.MAVLink_timesync_message(self.now_ns(), msg.ts1, msg.get_srcSystem(),
                                                         msg.get_srcComponent())
        target = (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0))
        if target not in ((own_system, own_component), (0, 0)):  # (0, 0): a peer older than the targets
            return None  # an answer to someone else's request
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.peer:
            return None  # another peer's clock (a ground station answering a broadcast request)
        self._sample(msg.tc1, msg.ts1, self.boot_ns())
        return None

    def _sample(self, tc1: int, ts1: int, now_ns: int) -> None:
        rtt = now_ns - ts1
        if not 0 <= rtt <= MAX_RTT_NS:
            return  # not our stamp (an old request from before a restart) or a useless round trip
        was = self.converged
        self._add_sample(tc1 - (ts1 + now_ns) / 2.0, rtt)
        if self.converged != was:
            self.time_base_epoch += 1

    def _add_sample(self, sample: float, rtt: int) -> None:
        self.last_rtt_ns = rtt
        if self.offset_ns is not None and abs(sample - self.offset_ns) > RESET_NS:
            self._far_in_a_row += 1
            if self._far_in_a_row < RESET_AFTER:
                return
            log.info("TIMESYNC: the autopilot's clock jumped by %.1f ms: synchronising again",
                     (sample - self.offset_ns) / 1e6)
            self._window.clear()
            self.good_samples = 0
        self._far_in_a_row = 0
        was = self.converged
        self._window.append((rtt, sample))
        self.good_samples += 1
        self.offset_ns = min(self._window)[1]
        if self.converged and not was:
            log.info("TIMESYNC: synchronised with the autopilot (offset %.3f s, round trip %.2f ms)",
                     self.offset_ns / 1e9, min(self._window)[0] / 1e6)
