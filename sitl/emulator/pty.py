"""The emulated MTi's end of the line: a pseudo-terminal whose slave ``link_path`` points to.

A pty has no baud rate, but the termios speed the driver set on the slave is readable from the master:
while it differs from the device's, what the device sends is line noise (``write``) and what it receives
is to be ignored (``baud_matches``), as on a real wire, so baud discovery is testable. The slave is closed
after linking: the master then polls POLLHUP until a reader opens the port (``reader_present``).
"""
from __future__ import annotations

import logging
import os
import random
import select
import termios
import threading
import time
import tty

from bridge.xsens import codec

log = logging.getLogger(__name__)

_SPEED_TO_BAUD = {
    getattr(termios, f"B{b}"): b
    for b in (4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
    if hasattr(termios, f"B{b}")
}
_NOISE = bytes(b for b in range(256) if b != codec.PREAMBLE)
WRITTEN, OVERFLOW, FAILED = "written", "overflow", "failed"  # PtyLine.write outcomes


class PtyLine:
    """One pseudo-terminal linked at ``link_path``; ``open()``/``close()`` may repeat (a vanishing port)."""

    def __init__(self, link_path: str, rng: random.Random, check_baud: bool = True):
        self.link_path = link_path
        self.check_baud = check_baud
        self._rng = rng
        self.master: int | None = None
        self._poll = None

    @property
    def is_open(self) -> bool:
        return self.master is not None

    def open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation before the driver sets its own mode
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = termios.B115200
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        name = os.ttyname(slave)
        os.close(slave)  # see the module docstring: POLLHUP until a reader opens it
        self.master = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN)
        tmp = f"{self.link_path}.{os.getpid()}.tmp"
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        os.symlink(name, tmp)
        os.replace(tmp, self.link_path)
        log.info("MTi emulator on %s -> %s", self.link_path, name)

    def close(self, unlink: bool) -> None:
        if unlink:
            try:
                if os.path.islink(self.link_path):
                    os.unlink(self.link_path)
            except OSError:
                pass
        if self.master is not None:
            try:
                os.close(self.master)
            except OSError:
                pass
        self.master = None

    def reader_present(self) -> bool:
        """Whether a process has the port open (the pty's slave side)."""
        if self.master is None:
            return False
        events = self._poll.poll(0)
        return not any(ev & select.POLLHUP for _, ev in events)

    def line_baud(self) -> int | None:
        """The speed the driver set on the slave (None: unknown)."""
        if self.master is None:
            return None
        try:
            return _SPEED_TO_BAUD.get(termios.tcgetattr(self.master)[5])
        except termios.error:
            return None

    def baud_matches(self, device_baud: int) -> bool:
        return not self.check_baud or self.line_baud() == device_baud

    def read(self, timeout_s: float) -> bytes:
        """What the driver wrote within timeout_s (b"" if nothing)."""
        try:
            readable, _, _ = select.select([self.master], [], [], timeout_s)
        except (OSError, ValueError):
            return b""
        if not readable:
            return b""
        try:
            return os.read(self.master, 4096)
        except OSError:  # BlockingIOError, or EIO: nobody has the slave open (we hold one, so rare)
            return b""

    def write(self, data: bytes, device_baud: int, patience_s: float, stop: threading.Event) -> str:
        """Write one message to the line: WRITTEN, OVERFLOW (no room within ``patience_s``: the reader is
        too slow or gone) or FAILED (the line is closed)."""
        if self.master is None:
            return FAILED
        if not self.baud_matches(device_baud):
            # at the wrong speed the reader sees framing errors: bytes, but never a frame
            data = bytes(self._rng.choice(_NOISE) for _ in range(len(data)))
        view = memoryview(data)
        deadline = time.monotonic() + patience_s
        while view:
            try:
                n = os.write(self.master, view)
                view = view[n:]
            except BlockingIOError:
                if time.monotonic() > deadline or stop.is_set() or not self.reader_present():
                    return OVERFLOW
                select.select([], [self.master], [], 0.02)
            except OSError:
                return FAILED
        return WRITTEN
