"""sd_notify(3) without libsystemd: one unix datagram to ``$NOTIFY_SOCKET`` per state change.

systemd starts a ``Type=notify`` service with ``NOTIFY_SOCKET`` set (a path, or ``@name`` for an abstract
socket) and ``WATCHDOG_USEC`` when ``WatchdogSec=`` is set. Outside systemd the notifier does nothing.

Start-up: ``READY=1`` must come within ``TimeoutStartSec=``; a first start compiles the estimator kernels
(tens of seconds, minutes on a Pi-class core), so ``extending()`` sends ``EXTEND_TIMEOUT_USEC=`` before
that step: the start is given ten minutes more, and a hung compile is still killed after that.
"""
from __future__ import annotations

import contextlib
import logging
import os
import socket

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
        self.dropped = 0  # notifications not sent because the manager's queue was full

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, text: str) -> bool:
        if self._sock is None or self._address is None:
            return False
        try:
            # never block the daemon on the service manager: a full queue drops this notification
            self._sock.sendto(text.encode("utf-8", "replace"), socket.MSG_DONTWAIT, self._address)
            return True
        except BlockingIOError:
            self.dropped += 1
            if self.dropped == 1:
                log.warning("sd_notify to %r: the service manager's queue is full; notifications are dropped "
                            "rather than stall the daemon", self._address)
            return False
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
    def extending(self, status: str, budget_s: float = 600.0):
        """Around a long start-up step: ``STATUS=status`` and ``EXTEND_TIMEOUT_USEC`` of ``budget_s`` from now
        (a Pi-class core compiles the kernels in minutes; READY=1 right after ends the wait anyway). One
        message, no helper thread: the step is a single blocking call, and a thread left behind in the
        daemon's process cost it half its output rate in a test (not understood; not worth the risk)."""
        if self.enabled:
            self.status(status)
            self.extend_timeout(budget_s)
        yield

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
