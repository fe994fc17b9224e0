"""Test support for the daemon: start the real process, receive its MAVLink on loopback.

The daemon runs as a subprocess (``python -m bridge.cli run``) against an emulated MTi on a
pseudo-terminal; what it sends is received on a UDP socket bound to a free loopback port and parsed with
the project's dialect (pymavlink). Every process and socket is closed in the fixtures' teardown.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import mavlink_defs

ROOT = Path(__file__).resolve().parents[3]


def free_udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def free_udp_port() -> int:
    with free_udp_socket() as s:
        return s.getsockname()[1]


class Receiver:
    """A ground station on a UDP port: records every message with its CLOCK_MONOTONIC receipt time."""

    def __init__(self, key: bytes | None = None, system_id: int = 255, component_id: int = 190):
        self.dialect = mavlink_defs.load()
        self.sock = free_udp_socket()
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.mav = self.dialect.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if key is not None:
            from bridge.daemon.signing import initial_timestamp

            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 7
            self.mav.signing.timestamp = initial_timestamp()
            self.mav.signing.allow_unsigned_callback = lambda mav, msg_id: True
        self.peer = None
        self.lock = threading.Lock()
        self.messages: list[tuple[float, object]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop:
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                if self._stop:
                    return
                continue
            t = time.monotonic()
            self.peer = addr
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:
                msgs = []
            with self.lock:
                for m in msgs:
                    if m.get_type() != "BAD_DATA":
                        self.messages.append((t, m))

    # pymavlink's MAVLink.send writes here
    def write(self, buf) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(buf), self.peer)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def of_type(self, kind: str, since: float = 0.0) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.messages if m.get_type() == kind and t >= since]

    def wait_for(self, kind: str, timeout: float = 10.0, cond=None, since: float = 0.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, m in self.of_type(kind, since):
                if cond is None or cond(m):
                    return m
            time.sleep(0.02)
        return None

    def texts(self) -> list[str]:
        return [m.text for _, m in self.of_type("STATUSTEXT")]

    def wait_text(self, needle: str, timeout: float = 10.0) -> str | None:
        m = self.wait_for("STATUSTEXT", timeout, cond=lambda m: needle.lower() in m.text.lower())
        return None if m is None else m.text

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        self.sock.close()


class DaemonProcess:
    """``python -m bridge.cli run ARGS`` with its stderr in a file; killed on close."""

    def __init__(self, args: list[str], tmp: Path, env: dict | None = None, name: str = "daemon"):
        self.log_path = tmp / f"{name}.log"
        self._log = open(self.log_path, "wb")
        full_env = dict(os.environ)
        full_env.pop("NOTIFY_SOCKET", None)
        full_env.pop("WATCHDOG_USEC", None)
        full_env.update(env or {})
        self.proc = subprocess.Popen([sys.executable, "-m", "bridge.cli", "run", *args], cwd=ROOT,
                                     stdout=self._log, stderr=subprocess.STDOUT, env=full_env)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def terminate(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
            return -9

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self._log.close()
