"""A simulated autopilot on a UDP port: the peer the bridge meets on a vehicle, for tests and the closed loop.

It behaves, on the wire, as a PX4 flight controller does towards a companion component:

- HEARTBEAT at 1 Hz as ``MAV_TYPE_QUADROTOR`` / ``MAV_AUTOPILOT_PX4``, component ``MAV_COMP_ID_AUTOPILOT1``
  (1), on its system id (default 1, the bridge's default too: that is the case the bridge must handle);
- its **own** ATTITUDE (and ATTITUDE_QUATERNION) at ``attitude_rate_hz``, stamped on its own boot clock, with
  an attitude the test chooses (``set_attitude``), so a ground station can tell the autopilot's attitude from
  the bridge's;
- TIMESYNC answered per the MAVLink spec (common.xml, message 111, and the "Time Synchronization" page): a
  request has ``tc1 == 0``; the answer carries ``tc1`` = the autopilot's clock in ns and ``ts1`` echoed
  unchanged (and ``target_system``/``target_component`` = the requester's, where the dialect has them). It
  also sends its own requests (``timesync_interval_s``) and keeps the round trips of the answers it gets;
- ODOMETRY (331) consumed: every one received is kept with its receipt time (``odometry()``), as EKF2's
  external-vision input would take it; ``latest_odometry()`` is the newest, for a controller.

``on_message(t_recv_s, msg)``, when given, also sees every message received (the SITL harness's closed loop
hands them to its receiver: the vehicle's autopilot is then the daemon's peer on the link).

Its clock is ``time.monotonic()`` shifted by ``clock_offset_s`` (an autopilot booted before the companion),
so a bridge that does not map its stamps onto the autopilot's clock is visibly off by that much.

Transport: it binds ``127.0.0.1:port`` (0: a free port). The bridge reaches it with
``--mavlink udpout:127.0.0.1:PORT`` (``url_for_bridge``); it answers whoever sent to it last, as
pymavlink's ``udpin`` does. To talk to a bridge that listens (``udpin``), pass ``peer=(host, port)``.

    with AutopilotSim() as ap:
        start the daemon with ap.url_for_bridge ...
        ap.wait_for("ODOMETRY", timeout_s=10)
        odo = ap.latest_odometry()

As its own process (a peer for a daemon under test, or for MAVSDK): ``python -m sitl.autopilot_sim --port
14540`` runs until SIGINT/SIGTERM and logs once a second what it received.

Library code: it logs, never prints; every socket and thread is closed by ``close()`` / the context manager.
"""
from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

HEARTBEAT_INTERVAL_S = 1.0


def project_dialect():
    """The project's dialect (common.xml plus ACF_STATUS) when it can be generated, else pymavlink's common
    (which has every message a peer of the bridge needs; ACF_STATUS then counts as unknown)."""
    try:
        import mavlink_defs

        return mavlink_defs.load()
    except Exception as exc:  # the generated module is a convenience, common.xml is enough
        log.warning("MAVLink: the project dialect is unavailable (%s); decoding with common.xml", exc)
        from pymavlink.dialects.v20 import common

        return common


@dataclass
class Odometry:
    """One ODOMETRY as received: receipt time (monotonic, s) and the fields a consumer uses."""

    t_recv_s: float
    time_usec: int
    frame_id: int
    child_frame_id: int
    quat_wxyz: np.ndarray
    rates_rad_s: np.ndarray
    pose_covariance: np.ndarray
    reset_counter: int
    estimator_type: int
    quality: int
    src: tuple[int, int]


@dataclass
class TimesyncRoundTrip:
    """One answer to the simulator's own TIMESYNC request: sent and received on its clock, and the peer's."""

    sent_ns: int
    received_ns: int
    peer_ns: int

    @property
    def offset_ns(self) -> float:
        """The peer's clock minus ours, at the middle of the round trip (the spec's estimate)."""
        return self.peer_ns - 0.5 * (self.sent_ns + self.received_ns)


@dataclass
class Seen:
    """What the simulator received, as plain lists."""

    counts: Counter = field(default_factory=Counter)
    odometry: list = field(default_factory=list)
    heartbeats: list = field(default_factory=list)  # (t_recv_s, sysid, compid, type, autopilot)
    timesync_answers: list = field(default_factory=list)  # TimesyncRoundTrip
    timesync_requests_answered: int = 0


class AutopilotSim:
    """A PX4-like autopilot on UDP (see the module docstring)."""

    def __init__(self, system_id: int = 1, component_id: int = 1, port: int = 0, peer: tuple | None = None,
                 attitude_rate_hz: float = 50.0, clock_offset_s: float = 1000.0,
                 timesync_interval_s: float | None = 1.0, on_message=None):
        self.dialect = project_dialect()
        d = self.dialect
        self.system_id = system_id
        self.component_id = component_id
        self.attitude_rate_hz = attitude_rate_hz
        self.clock_offset_s = clock_offset_s
        self.timesync_interval_s = timesync_interval_s
        self.on_message = on_message  # also given every message received, with its receipt time (the harness)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(("127.0.0.1", port))
        except OSError as exc:
            raise OSError(f"autopilot sim: cannot bind 127.0.0.1:{port} ({exc}) — pick another port or 0") from exc
        self.port = self._sock.getsockname()[1]
        self._peer = peer
        self.mav = d.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._lock = threading.Lock()
        self._new = threading.Condition(self._lock)
        self._quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        self._rates_rad_s = np.zeros(3)
        self.seen = Seen()
        self._pending_ts1: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="autopilot-sim", daemon=True)
        self.sent = Counter()

    # --- life ---
    @property
    def url_for_bridge(self) -> str:
        """The bridge's ``--mavlink`` endpoint that reaches this autopilot."""
        return f"udpout:127.0.0.1:{self.port}"

    def start(self) -> "AutopilotSim":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> "AutopilotSim":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- its clock and its attitude ---
    def time_ns(self) -> int:
        """The autopilot's clock (ns since its boot): monotonic time shifted by ``clock_offset_s``."""
        return int((time.monotonic() + self.clock_offset_s) * 1e9)

    def time_boot_ms(self) -> int:
        return self.time_ns() // 1_000_000

    def time_usec_at(self, t_monotonic_s: float) -> int:
        """The autopilot's clock (µs) at a given ``time.monotonic()``: what a synced bridge's ``time_usec``
        of a sample taken then should read."""
        return int(round((t_monotonic_s + self.clock_offset_s) * 1e6))

    def set_attitude(self, quat_wxyz, rates_rad_s=(0.0, 0.0, 0.0)) -> None:
        """The attitude the autopilot reports as its own (NED from FRD) from now on."""
        q = np.asarray(quat_wxyz, dtype=float)
        with self._lock:
            self._quat_wxyz = q / np.linalg.norm(q)
            self._rates_rad_s = np.asarray(rates_rad_s, dtype=float)

    # --- what it received ---
    def odometry(self) -> list[Odometry]:
        with self._lock:
            return list(self.seen.odometry)

    def latest_odometry(self) -> Odometry | None:
        with self._lock:
            return self.seen.odometry[-1] if self.seen.odometry else None

    def counts(self) -> Counter:
        with self._lock:
            return Counter(self.seen.counts)

    def timesync_answers(self) -> list[TimesyncRoundTrip]:
        with self._lock:
            return list(self.seen.timesync_answers)

    def wait_for(self, kind: str, count: int = 1, timeout_s: float = 10.0) -> bool:
        """Until ``count`` messages of ``kind`` arrived (True), or ``timeout_s`` passed (False)."""
        deadline = time.monotonic() + timeout_s
        with self._new:
            while self.seen.counts[kind] < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._new.wait(left)
            return True

    # --- pymavlink's MAVLink.send writes here ---
    def write(self, buf) -> None:
        if self._peer is None:
            return  # nobody has talked to us yet: like udpin, no one to answer
        try:
            self._sock.sendto(bytes(buf), self._peer)
        except OSError as exc:  # a peer gone away must not end the simulator
            log.debug("autopilot sim: send to %s failed: %s", self._peer, exc)

    def _send(self, msg) -> None:
        self.mav.send(msg)
        self.sent[msg.get_type()] += 1

    # --- the loop ---
    def _loop(self) -> None:
        d = self.dialect
        next_beat = next_att = next_sync = time.monotonic()
        att_dt = 1.0 / self.attitude_rate_hz if self.attitude_rate_hz > 0 else math.inf
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                next_beat = now + HEARTBEAT_INTERVAL_S
                self._send(d.MAVLink_heartbeat_message(
                    d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_PX4,
                    d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_STABILIZE_ENABLED, 0,
                    d.MAV_STATE_ACTIVE, 3))
            if now >= next_att:
                next_att = max(next_att + att_dt, now)
                self._send_attitude()
            if self.timesync_interval_s and now >= next_sync:
                next_sync = now + self.timesync_interval_s
                if self._peer is not None:
                    ts1 = self.time_ns()
                    with self._lock:
                        self._pending_ts1.add(ts1)
                    self._send(self._timesync(0, ts1, 0, 0))
            timeout = max(0.0, min(next_beat, next_att, next_sync if self.timesync_interval_s else math.inf)
                          - time.monotonic())
            ready, _, _ = select.select([self._sock], [], [], min(timeout, 0.05))
            if not ready:
                continue
            try:
                data, addr = self._sock.recvfrom(65535)
            except OSError:
                if self._stop.is_set():
                    return
                continue
            t_recv = time.monotonic()
            self._peer = addr
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception as exc:  # a garbled datagram must not end the simulator
                log.debug("autopilot sim: undecodable datagram (%s)", exc)
                continue
            for msg in msgs:
                self._handle(t_recv, msg)

    def _send_attitude(self) -> None:
        from estimators.rotations import quat_to_euler

        d = self.dialect
        with self._lock:
            q, w = self._quat_wxyz.copy(), self._rates_rad_s.copy()
        roll, pitch, yaw = quat_to_euler(q)
        tb = self.time_boot_ms() & 0xFFFFFFFF
        self._send(d.MAVLink_attitude_message(tb, roll, pitch, yaw, *w))
        self._send(d.MAVLink_attitude_quaternion_message(tb, *q, *w))

    def _timesync(self, tc1: int, ts1: int, target_system: int, target_component: int):
        d = self.dialect
        try:  # MAVLink 2 extension fields (target_system, target_component) where the dialect has them
            return d.MAVLink_timesync_message(tc1, ts1, target_system, target_component)
        except TypeError:
            return d.MAVLink_timesync_message(tc1, ts1)

    def _handle(self, t_recv: float, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._new:
            self.seen.counts[kind] += 1
            if kind == "ODOMETRY":
                self.seen.odometry.append(Odometry(
                    t_recv, int(msg.time_usec), int(msg.frame_id), int(msg.child_frame_id),
                    np.array(msg.q, dtype=float), np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed]),
                    np.array(msg.pose_covariance, dtype=float), int(getattr(msg, "reset_counter", 0)),
                    int(getattr(msg, "estimator_type", 0)), int(getattr(msg, "quality", 0)), src))
            elif kind == "HEARTBEAT":
                self.seen.heartbeats.append((t_recv, *src, msg.type, msg.autopilot))
            elif kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in self._pending_ts1:
                self._pending_ts1.discard(msg.ts1)
                self.seen.timesync_answers.append(TimesyncRoundTrip(msg.ts1, self.time_ns(), msg.tc1))
            self._new.notify_all()
        if self.on_message is not None:
            self.on_message(t_recv, msg)
        if kind == "TIMESYNC" and msg.tc1 == 0:
            # a request: our clock in tc1, theirs echoed in ts1 (the spec's two-way exchange)
            with self._lock:
                self.seen.timesync_requests_answered += 1
            self._send(self._timesync(self.time_ns(), msg.ts1, *src))


def main(argv: list[str] | None = None) -> int:
    import argparse

    from bridge.stop_signals import StopSignals

    parser = argparse.ArgumentParser(prog="python -m sitl.autopilot_sim", description=__doc__.split("\n")[0])
    parser.add_argument("--port", type=int, default=0, help="UDP port to bind on 127.0.0.1 (0: a free one)")
    parser.add_argument("--peer", metavar="HOST:PORT", help="send to this address before anyone talks to us")
    parser.add_argument("--system-id", type=int, default=1)
    parser.add_argument("--attitude-rate", type=float, default=50.0, help="ATTITUDE rate, Hz")
    parser.add_argument("--clock-offset", type=float, default=1000.0, help="its clock minus monotonic time, s")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    peer = None
    if args.peer:
        host, _, port = args.peer.rpartition(":")
        if not host or not port.isdigit():
            parser.error(f"--peer {args.peer!r}: expected HOST:PORT, e.g. 127.0.0.1:14550")
        peer = (host, int(port))
    stop = StopSignals()  # (bridge/stop_signals.py: a handler that takes no lock)
    try:
        with AutopilotSim(system_id=args.system_id, port=args.port, peer=peer, attitude_rate_hz=args.attitude_rate,
                          clock_offset_s=args.clock_offset) as ap:
            log.info("simulated PX4 autopilot %d/1 on udp 127.0.0.1:%d (bridge: --mavlink %s)", args.system_id,
                     ap.port, ap.url_for_bridge)
            while stop.wait(1.0) is None:
                log.info("received: %s", dict(ap.counts()))
    finally:
        stop.restore()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
