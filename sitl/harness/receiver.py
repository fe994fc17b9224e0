"""The MAVLink receiver that stands for the autopilot: a UDP socket on 127.0.0.1, pymavlink's parser.

The daemon sends to ``udpout:127.0.0.1:PORT``; the receiver binds that port (what ``udpin:`` does in pymavlink)
and stamps every datagram with ``time.monotonic()`` the moment ``recvfrom`` returns, before parsing, so that the
latency measured against the emulator's write log (the same clock, CLOCK_MONOTONIC, shared by every process of
the machine) includes no parsing time. Messages are decoded in robust mode with
the project's dialect (``mavlink_defs.load()``, so ACF_STATUS decodes), falling back to ``common`` when the
dialect cannot be generated; anything unknown is counted by id, never fatal.

Only what the harness uses is kept: ATTITUDE, ATTITUDE_QUATERNION and ODOMETRY (331, common.xml: the stream an
autopilot fuses) as arrays, HEARTBEAT's system status, STATUSTEXT's texts, a count per message type, and lost
datagrams from the MAVLink sequence number. ``latest(stream)`` is the newest estimate of one stream, for the
closed loop's controller: ``"odometry"`` (ODOMETRY's ``q`` and body rates), ``"attitude_quaternion"``, or
``"auto"`` (ODOMETRY once the daemon has sent one, ATTITUDE_QUATERNION until then).
"""
from __future__ import annotations

import logging
import select
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from sitl.autopilot_sim import project_dialect

log = logging.getLogger(__name__)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nothing is bound to now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Received:
    """Everything the receiver kept, as plain lists (``arrays()`` turns the attitude into numpy)."""

    counts: Counter = field(default_factory=Counter)
    # ATTITUDE_QUATERNION rows: t_recv_s, time_boot_ms, w, x, y, z, p, q, r
    att_quat: list = field(default_factory=list)
    # ATTITUDE rows: t_recv_s, time_boot_ms, roll, pitch, yaw, p, q, r
    att_euler: list = field(default_factory=list)
    # ODOMETRY rows: t_recv_s, time_usec, w, x, y, z, p, q, r, frame_id, child_frame_id, reset_counter
    odometry: list = field(default_factory=list)
    heartbeats: list = field(default_factory=list)  # (t_recv_s, system_status, type, autopilot)
    statustexts: list = field(default_factory=list)  # (t_recv_s, severity, text)
    first_recv_s: float | None = None
    last_recv_s: float | None = None
    lost_datagrams: int = 0
    bad_data: int = 0

    def quat_array(self) -> np.ndarray:
        return np.asarray(self.att_quat, dtype=float).reshape(-1, 9)

    def euler_array(self) -> np.ndarray:
        return np.asarray(self.att_euler, dtype=float).reshape(-1, 8)

    def odometry_array(self) -> np.ndarray:
        return np.asarray(self.odometry, dtype=float).reshape(-1, 12)


STREAMS = ("auto", "odometry", "attitude_quaternion")


class Receiver:
    """Receives on ``127.0.0.1:port`` in a thread until ``stop()``; ``latest()`` is the newest attitude."""

    def __init__(self, port: int | None = None, listen: bool = True):
        """``listen=False``: no socket of its own; another endpoint (``sitl.autopilot_sim.AutopilotSim``'s
        ``on_message``) hands it what it receives through ``handle``."""
        self.port = port or 0
        self._sock = None
        if listen:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            try:
                self._sock.bind(("127.0.0.1", self.port))  # port 0: the system picks a free one
            except OSError as exc:
                raise OSError(f"MAVLink receiver: cannot bind 127.0.0.1:{self.port} ({exc}) — pick another port") from exc
            self.port = self._sock.getsockname()[1]
        self._mav = project_dialect().MAVLink(None)
        self._mav.robust_parsing = True
        self._lock = threading.Lock()
        self._latest: tuple[float, np.ndarray, np.ndarray, float] | None = None
        self._latest_odometry: tuple[float, np.ndarray, np.ndarray, float] | None = None
        self._last_seq: dict[tuple[int, int], int] = {}
        self._chunks: dict[int, tuple[float, int, str]] = {}
        self.sim_time_s = 0.0
        self._stop = threading.Event()
        self.data = Received()
        self._thread = threading.Thread(target=self._loop, name="mavlink-receiver", daemon=True)
        self.new_attitude = threading.Condition(self._lock)

    @property
    def url_for_sender(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def start(self) -> "Receiver":
        if self._sock is not None:
            self._thread.start()
        return self

    def stop(self) -> Received:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()
        return self.data

    def handle(self, t_recv: float, msg) -> None:
        """One message received elsewhere at ``t_recv`` (monotonic), kept as if it had come to this socket."""
        self._handle(t_recv, msg)

    def latest(self, stream: str = "attitude_quaternion") -> tuple[float, np.ndarray, np.ndarray, float] | None:
        """(t_recv_s, quat_wxyz, rates_rad_s, sim_time_s at receipt) of the newest estimate of ``stream``
        (see the module docstring), or None before the first. ``sim_time_s`` is whatever the closed loop last
        set in ``self.sim_time_s``, so that it can age an estimate on its own clock (a stalled harness process
        does not age it)."""
        if stream not in STREAMS:
            raise ValueError(f"unknown attitude stream {stream!r}; use one of {', '.join(STREAMS)}")
        with self._lock:
            if stream == "odometry" or (stream == "auto" and self._latest_odometry is not None):
                return self._latest_odometry
            return self._latest

    def streaming_odometry(self) -> bool:
        """Whether an ODOMETRY has arrived (what ``latest("auto")`` then follows)."""
        with self._lock:
            return self._latest_odometry is not None

    def _loop(self) -> None:
        sock = self._sock
        while not self._stop.is_set():
            ready, _, _ = select.select([sock], [], [], 0.05)
            if not ready:
                continue
            try:
                datagram = sock.recv(65535)
            except OSError:
                return
            t_recv = time.monotonic()
            try:
                messages = self._mav.parse_buffer(datagram) or []
            except Exception as exc:  # a broken datagram must not end the receiver
                log.warning("MAVLink receiver: undecodable datagram (%s)", exc)
                self.data.bad_data += 1
                continue
            for msg in messages:
                self._handle(t_recv, msg)

    def _handle(self, t_recv: float, msg) -> None:
        d = self.data
        kind = msg.get_type()
        if kind == "BAD_DATA":
            d.bad_data += 1
            reason = getattr(msg, "reason", "")
            if "unknown MAVLink message ID" in str(reason):
                d.counts["UNKNOWN"] += 1
            return
        d.counts[kind] += 1
        if kind.startswith("UNKNOWN_"):
            return  # pymavlink gives an unknown message no header to count its sequence by
        d.first_recv_s = t_recv if d.first_recv_s is None else d.first_recv_s
        d.last_recv_s = t_recv
        header = msg.get_header()
        key = (header.srcSystem, header.srcComponent)
        seq = header.seq
        if key in self._last_seq:
            d.lost_datagrams += (seq - self._last_seq[key] - 1) % 256
        self._last_seq[key] = seq
        if kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
            with self.new_attitude:
                d.att_quat.append((t_recv, msg.time_boot_ms, *q, *rates))
                self._latest = (t_recv, q, rates, self.sim_time_s)
                self.new_attitude.notify_all()
        elif kind == "ODOMETRY":
            # q: the body (FRD) attitude in frame_id (MAV_FRAME_LOCAL_FRD / LOCAL_NED); rates about the body axes
            q = np.array(msg.q, dtype=float)
            rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
            with self.new_attitude:
                d.odometry.append((t_recv, msg.time_usec, *q, *rates, msg.frame_id, msg.child_frame_id,
                                   getattr(msg, "reset_counter", 0)))
                self._latest_odometry = (t_recv, q, rates, self.sim_time_s)
                self.new_attitude.notify_all()
        elif kind == "ATTITUDE":
            d.att_euler.append(
                (t_recv, msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            )
        elif kind == "HEARTBEAT":
            d.heartbeats.append((t_recv, msg.system_status, msg.type, msg.autopilot))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            text = text.split("\x00", 1)[0]
            text_id, chunk = getattr(msg, "id", 0), getattr(msg, "chunk_seq", 0)
            # a text longer than 50 characters comes in chunks sharing an id (MAVLink 2 extension fields)
            if text_id and chunk > 0 and self._chunks.get(text_id) is not None:
                t0, severity, head = self._chunks[text_id]
                self._chunks[text_id] = (t0, severity, head + text)
            elif text_id:
                self._chunks[text_id] = (t_recv, msg.severity, text)
            if text_id and len(text) == 50:
                return  # more chunks to come
            if text_id:
                t_recv, severity, text = self._chunks.pop(text_id)
            else:
                severity = msg.severity
            d.statustexts.append((t_recv, severity, text))
            log.debug("daemon STATUSTEXT (severity %d): %s", severity, text)
