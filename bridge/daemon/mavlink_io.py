"""The MAVLink endpoints: several pymavlink connection strings at once, none of them fatal.

Each endpoint (``udpout:HOST:PORT``, ``udpin:HOST:PORT``, ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, a serial
device ``/dev/ttyAMA0`` or ``/dev/ttyAMA0,921600``) gets its own pymavlink ``MAVLink`` object from the
project's dialect (own sequence numbers, own signing link id), and exposes a file descriptor for the daemon's
``select``. An endpoint that cannot be opened or written is reported (log and, through the daemon,
STATUSTEXT on the other links), retried every few seconds, and never stops the others.

UDP writes go straight to the socket: pymavlink's ``mavudp.write`` swallows every error, and a refused or
unroutable destination is exactly what the operator needs to hear about. ``udpout`` sockets are connected so
that the kernel reports an ICMP port-unreachable as ``ECONNREFUSED`` on the next send or receive.

Sources: a link sends as several (system, component) pairs (the bridge on the vehicle's id, the monitoring
stream on its own id), each with its own pymavlink ``MAVLink`` object (its own sequence numbers) and one
signing state shared per link. Incoming bytes are parsed by a separate ``MAVLink`` object without the key:
signatures are checked by ``signing.SigningPolicy.accept`` before anything about them is stored.

``allow_peers`` (IP addresses): datagrams from any other address are dropped unread on UDP links — without
signing, anyone who can reach a ``udpin`` port could otherwise set parameters.

A message whose packing fails on a value its field cannot carry (``OverflowError``, ``struct.error``) is
clamped field by field (``wire.sanitize``) and sent again: no value can raise out of ``send``.
"""
from __future__ import annotations

import errno
import logging
import os
import socket
import struct
import time
from typing import Callable, Iterable

from .wire import sanitize, split_frames

log = logging.getLogger(__name__)

RETRY_INTERVAL_S = 3.0
SERIAL_BACKLOG_BYTES = 4096  # at most this much waits for a serial link (≈ 0.7 s at 57600 baud)
ERROR_REPORT_INTERVAL_S = 30.0  # repeat "still failing" at most this often


class Endpoint:
    """One MAVLink link. ``write`` is what pymavlink's ``MAVLink.send`` calls with packed bytes."""

    def __init__(self, url: str, dialect, system_id: int, component_id: int, baud: int = 57600,
                 link_id: int = 1, on_report: Callable[[int, str], None] | None = None, signing=None,
                 allow_peers: Iterable[str] = ()):
        self.url = url
        self.dialect = dialect
        self.system_id = system_id
        self.component_id = component_id
        self.baud = baud
        self.link_id = link_id
        self.on_report = on_report or (lambda severity, text: None)
        self.conn = None  # the pymavlink mavfile (transport)
        self.policy = signing  # signing.SigningPolicy or None
        self.signing_state = dialect.MAVLinkSigning()  # shared by every source of this link
        if signing is not None:
            signing.apply(self.signing_state, link_id)
        self.sources: dict[tuple[int, int], object] = {}
        self.mav = self.source(system_id, component_id)
        self.parser = dialect.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.parser.robust_parsing = True  # no key: signatures are the policy's to check
        self.allow_peers = frozenset(allow_peers)
        self.refused_peers = 0
        self.refused_by_policy = 0
        self.kind = url.split(":", 1)[0] if ":" in url and not url.startswith("/") else "serial"
        self.next_retry_s = 0.0
        self.sent = 0
        self.send_errors = 0
        self.received = 0
        self._failing = False
        self._last_error_report_s = 0.0
        self._errors_since_report = 0
        self._last_error = ""
        self._last_error_s = 0.0
        self.dropped = 0  # messages a saturated serial link could not take
        self._last_drop_report_s = -1e9
        self._serial_fd: int | None = None
        self._backlog = bytearray()
        self.tap: Callable[[bytes, int], None] | None = None  # sees every frame sent (the .tlog of --record)

    # --- life ------------------------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self.conn is not None

    def open(self, now_s: float) -> bool:
        """Try to open the transport; on failure report it and schedule a retry."""
        from pymavlink import mavutil

        self.next_retry_s = now_s + RETRY_INTERVAL_S
        try:
            kwargs = dict(source_system=self.system_id, source_component=self.component_id)
            if self.kind == "serial":
                kwargs["baud"] = self.baud
            if self.kind == "tcp":
                kwargs["retries"] = 0
            conn = mavutil.mavlink_connection(self.url, **kwargs)
        except Exception as exc:  # pymavlink raises bare Exceptions, socket.error, SerialException...
            self._report_failure(now_s, f"cannot open: {exc}")
            return False
        if self.kind == "udpout":
            try:
                addr = (socket.gethostbyname(conn.destination_addr[0]), conn.destination_addr[1])
                conn.port.connect(addr)
                conn.destination_addr = addr
            except OSError as exc:
                conn.close()
                self._report_failure(now_s, f"cannot reach: {exc.strerror or exc}")
                return False
        if self.kind == "serial":
            # never block the loop on a slow or stuck TELEM link: non-blocking writes through a small backlog
            fd = conn.port.fileno()
            os.set_blocking(fd, False)
            self._serial_fd = fd
            self._backlog = bytearray()
        self.conn = conn
        if self._failing:
            self._failing = False
            self.on_report(self.dialect.MAV_SEVERITY_NOTICE, f"MAVLink {self.url}: open again")
        log.info("MAVLink endpoint %s open", self.url)
        return True

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None

    def fileno(self) -> int | None:
        if self.conn is None:
            return None
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    # --- errors ----------------------------------------------------------------------------------------
    def _report_failure(self, now_s: float, text: str) -> None:
        self._errors_since_report += 1
        self._last_error_s = now_s
        self._last_error = text
        if not self._failing:
            self._failing = True
            self._last_error_report_s = now_s
            self._errors_since_report = 0
            log.warning("MAVLink %s: %s (retrying every %.0f s; the other links carry on)",
                        self.url, text, RETRY_INTERVAL_S)
            self.on_report(self.dialect.MAV_SEVERITY_WARNING, f"MAVLink {self.url}: {text}")
        elif now_s - self._last_error_report_s >= ERROR_REPORT_INTERVAL_S:
            log.warning("MAVLink %s: still failing (%d errors in %.0f s, last: %s)", self.url,
                        self._errors_since_report, now_s - self._last_error_report_s, text)
            self._last_error_report_s = now_s
            self._errors_since_report = 0

    def _write_failed(self, exc: BaseException) -> None:
        self.send_errors += 1
        now_s = time.monotonic()
        reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
        if self.kind in ("udpout", "udpin", "udp", "udpbcast"):
            # A datagram socket stays usable after ECONNREFUSED / ENETUNREACH: keep it, keep sending.
            self._report_failure(now_s, f"destination unreachable ({reason})")
        else:
            self._report_failure(now_s, f"write failed ({reason}); reopening")
            self.close()

    def note_success(self) -> None:
        if self._failing and self.conn is not None:
            self._failing = False
            log.info("MAVLink %s: sending again", self.url)
            self.on_report(self.dialect.MAV_SEVERITY_NOTICE, f"MAVLink {self.url}: reachable again")

    # --- I/O -------------------------------------------------------------------------------------------
    def write(self, buf) -> int:
        """``buf`` on the link: one MAVLink frame or several one after another (the tap logs each on its own)."""
        conn = self.conn
        if conn is None:
            return 0
        try:
            if self.kind == "udpout":
                n = conn.port.send(buf)
            elif self.kind in ("udpin", "udp") and getattr(conn, "udp_server", False):
                n = 0
                for address in list(conn.clients):
                    n = conn.port.sendto(buf, address)
            elif self.kind == "serial":
                n = self._serial_write(buf)
            else:
                n = conn.write(buf)
                if n is not None and n < 0:
                    raise OSError(errno.EIO, "transport write failed")
        except (OSError, Exception) as exc:  # serial.SerialException is an OSError subclass on pyserial 3
            self._write_failed(exc)
            return 0
        self.sent += 1
        if self.tap is not None:  # (one entry a frame: a datagram of a sample's messages is several)
            for frame in split_frames(buf):
                self.tap(frame, self.link_id - 1)
        if self._failing and self.kind == "udpout":
            # a send that did not fail is no proof for UDP (the ICMP error comes later): wait for a clean period
            if time.monotonic() - self._last_error_s > 2 * RETRY_INTERVAL_S:
                self.note_success()
        return n or 0

    def _serial_write(self, buf) -> int:
        """Append whole messages to the backlog and write what the port takes now; a message that does not
        fit in ``SERIAL_BACKLOG_BYTES`` is dropped whole (the link is slower than the output rate)."""
        backlog = self._backlog
        if len(backlog) + len(buf) > SERIAL_BACKLOG_BYTES:
            self.dropped += 1
            now_s = time.monotonic()
            if now_s - self._last_drop_report_s >= ERROR_REPORT_INTERVAL_S:
                self._last_drop_report_s = now_s
                log.warning("MAVLink %s: link saturated, %d messages dropped so far — lower the output rate "
                            "(--rate) or raise the link's baud rate", self.url, self.dropped)
                self.on_report(self.dialect.MAV_SEVERITY_WARNING, f"MAVLink {self.url}: saturated, messages dropped")
        else:
            backlog += buf
        try:
            n = os.write(self._serial_fd, backlog)
        except BlockingIOError:
            return 0
        del backlog[:n]
        return n

    def source(self, system_id: int, component_id: int):
        """The pymavlink ``MAVLink`` object sending as ``(system_id, component_id)`` on this link."""
        key = (system_id, component_id)
        mav = self.sources.get(key)
        if mav is None:
            mav = self.dialect.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
            mav.signing = self.signing_state
            self.sources[key] = mav
        return mav

    def send(self, msg, source: tuple[int, int] | None = None) -> None:
        if self.conn is None:
            return
        mav = self.mav if source is None else self.source(*source)
        try:
            mav.send(msg)
        except (OverflowError, struct.error, ValueError) as exc:
            # a value its field cannot carry (from a sensor): clamp every field and send that instead
            log.warning("MAVLink %s: %s could not be packed (%s): sent with its values clamped", self.url,
                        msg.get_type(), exc)
            sanitize(msg)
            mav.send(msg)

    def read_messages(self) -> list:
        """Every complete message the transport has now (non-blocking)."""
        conn = self.conn
        if conn is None:
            return []
        out = []
        for _ in range(64):  # bounded: one busy link cannot starve the sensor
            try:
                if self.kind in ("udpout", "udpin", "udp"):
                    try:
                        data, addr = conn.port.recvfrom(65535)
                    except BlockingIOError:
                        break
                    if self.allow_peers and addr[0] not in self.allow_peers:
                        self.refused_peers += 1
                        if self.refused_peers == 1 or self.refused_peers % 1000 == 0:
                            log.warning("MAVLink %s: %d datagrams from peers outside mavlink.allow_peers dropped "
                                        "(last from %s)", self.url, self.refused_peers, addr[0])
                        continue
                    if getattr(conn, "udp_server", False):
                        conn.clients.add(addr)
                        conn.clients_last_alive[addr] = time.time()
                else:
                    data = conn.recv(4096)
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                self._write_failed(exc)
                break
            if not data:
                break
            if isinstance(data, str):
                data = data.encode("latin-1")
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception as exc:  # a pymavlink MAVError on a garbled buffer: drop it, keep the link
                log.debug("MAVLink %s: unparsable input dropped: %s", self.url, exc)
                msgs = []
            policy = self.policy
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    continue
                if policy is not None and not policy.accept(m):
                    self.refused_by_policy += 1
                    continue
                out.append(m)
            self.received += len(data)
            if self.kind == "serial":
                if len(data) < 4096:
                    break
        return out


class Links:
    """All endpoints; ``send`` packs a message for each open one."""

    def __init__(self, urls: Iterable[str], dialect, system_id: int, component_id: int, baud: int = 57600,
                 signing=None, on_report: Callable[[int, str], None] | None = None,
                 allow_peers: Iterable[str] = ()):
        allow = tuple(allow_peers)
        self.endpoints = [
            Endpoint(url, dialect, system_id, component_id, baud=baud, link_id=i + 1, on_report=on_report,
                     signing=signing, allow_peers=allow)
            for i, url in enumerate(urls)
        ]
        self._open_seen: set = set()

    def tap_into(self, tap: Callable[[bytes, int], None]) -> None:
        """Give every frame written on any link, and the link's index, to ``tap`` (``Recorder.mavlink_sent``)."""
        for ep in self.endpoints:
            ep.tap = tap

    def open_due(self, now_s: float) -> None:
        for ep in self.endpoints:
            if ep.conn is None and now_s >= ep.next_retry_s:
                ep.open(now_s)

    def next_retry_s(self) -> float | None:
        due = [ep.next_retry_s for ep in self.endpoints if ep.conn is None]
        return min(due) if due else None

    def send(self, msg, source: tuple[int, int] | None = None) -> None:
        for ep in self.endpoints:
            if ep.conn is not None:
                ep.send(msg, source)

    def send_frames(self, items: tuple) -> None:
        """Several frames, ``(packer, values, source)`` each, in one write per link: one datagram on UDP. A
        send costs more than packing here (a syscall that wakes the receiver: about a seventh of the daemon's CPU
        at 2 kHz with one datagram per message), and receivers parse a datagram as a byte stream (MAVSDK,
        pymavlink, PX4's and ArduPilot's receivers, QGroundControl), so the sample's messages go together."""
        for ep in self.endpoints:
            if ep.conn is not None:
                ep.write(b"".join([packer.frame(ep.mav if source is None else ep.source(*source), values)
                                   for packer, values, source in items]))

    def changed(self) -> bool:
        """Whether an endpoint opened or closed since the last ``fds()``."""
        return any((ep.conn is not None) != (ep in self._open_seen) for ep in self.endpoints)

    def fds(self) -> dict[int, Endpoint]:
        self._open_seen = {ep for ep in self.endpoints if ep.conn is not None}
        out = {}
        for ep in self.endpoints:
            fd = ep.fileno()
            if fd is not None:
                out[fd] = ep
        return out

    def close(self) -> None:
        for ep in self.endpoints:
            ep.close()


def describe(urls: Iterable[str]) -> str:
    return ", ".join(urls) or "(none)"

