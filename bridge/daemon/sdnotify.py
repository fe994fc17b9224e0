"""sd_notify(3) without libsystemd: one unix datagram to ``$NOTIFY_SOCKET`` per state change.

systemd starts a ``Type=notify`` service with ``NOTIFY_SOCKET`` set (a path, or ``@name`` for an abstract
socket) and ``WATCHDOG_USEC`` when ``WatchdogSec=`` is set. Outside systemd the notifier does nothing.

Start-up: ``READY=1`` must come within ``TimeoutStartSec=``; a first start compiles the estimator kernels
(tens of seconds, minutes on a Pi-class core), so while that runs ``extending()`` sends
``EXTEND_TIMEOUT_USEC=`` from a helper thread, each one granting a little more than its period: a start
that keeps compiling is never killed, one that hangs still is.
"""
from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading

log = logging.getLogger(__name__)


class Notifier:
    """Sends ``READY=1``, ``WATCHDOG=1``, ``STATUS=…``, ``STOPPING=1`` to the service manager."""

    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self._sock: socket.socket | None = None
        self._address: str | None = None
        if address:
            # "@name" is an abstract-namespace socket: a leading NUL byte on the wire (sd_notify(3)).
            self._address = "\0" + address[1:] if address.startswith("@") else address
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_interval_s: float | None = None
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_interval_s = int(usec) / 1e6
        self._failed_once = False

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, text: str) -> bool:
        if self._sock is None or self._address is None:
            return False
        try:
            self._sock.sendto(text.encode("utf-8", "replace"), self._address)
            return True
        except OSError as exc:
            if not self._failed_once:
                log.warning("sd_notify to %r failed: %s — is NOTIFY_SOCKET stale?", self._address, exc)
                self._failed_once = True
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def extend_timeout(self, seconds: float) -> bool:
        """``EXTEND_TIMEOUT_USEC``: the start (or stop) may take ``seconds`` more from now (systemd ≥ 236)."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={int(seconds * 1e6)}")

    @contextlib.contextmanager
    def extending(self, status: str, period_s: float = 10.0):
        """While the block runs: ``STATUS=status`` and, every ``period_s``, ``EXTEND_TIMEOUT_USEC`` of
        ``2·period_s`` (so one late tick is forgiven, a hung block is not)."""
        if not self.enabled:
            yield
            return
        self.status(status)
        done = threading.Event()

        def tick() -> None:
            while True:
                self.extend_timeout(2.0 * period_s)
                if done.wait(period_s):
                    return

        thread = threading.Thread(target=tick, name="sd-notify-extend", daemon=True)
        thread.start()
        try:
            yield
        finally:
            done.set()
            thread.join(timeout=1.0)

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
