"""SIGTERM and SIGINT for a process's main thread (the daemon's loop, the autopilot simulator, the MTi emulator),
noted by a handler that takes no lock.

A Python signal handler runs in the main thread between two of its bytecodes, also while that thread holds a
lock: one that sets a ``threading.Event`` the main thread is waiting on can take the Event's lock a second
time and hang the process for good (CPython issue 126434 is the multiprocessing twin). The simulator, which
stopped that way, was once seen in CI still running 10 s after SIGTERM (not reproduced since: the cause is not
confirmed; its test now prints the threads' stacks if it happens again). Here the handler only notes the
signal (a list append takes no lock), and the interpreter's own C-level handler writes to a socket
(``signal.set_wakeup_fd``) that the main thread waits on: alone (``wait``) or beside its other descriptors in its
own ``select`` (``fileno``, then ``drain``), as the daemon's loop does. Blocking the signals instead is no cure:
threads that native libraries start at import (OpenBLAS's) do not block them, and the kernel may hand the signal
to one.
"""
from __future__ import annotations

import select
import signal
import socket

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopSignals:
    """From the main thread: ``signals`` lists the stop signals that came (the handler appends to it); ``wait``
    returns the first, or None after ``timeout_s``; ``restore`` puts the previous handlers back."""

    def __init__(self) -> None:
        self.signals: list[int] = []
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._w.fileno(), warn_on_full_buffer=False)
        self._old = {s: signal.signal(s, self._note) for s in STOP_SIGNALS}

    def _note(self, signum, _frame) -> None:
        self.signals.append(signum)

    @property
    def received(self) -> int | None:
        return self.signals[0] if self.signals else None

    def fileno(self) -> int:
        """The descriptor that turns readable when a signal comes, for a caller's own ``select``."""
        return self._r.fileno()

    def drain(self) -> None:
        """Empty the wakeup socket (after ``fileno`` was readable)."""
        try:
            while self._r.recv(64):
                pass
        except BlockingIOError:
            pass

    def wait(self, timeout_s: float) -> int | None:
        if not self.signals:
            select.select([self._r], [], [], max(0.0, timeout_s))  # (the handler has run once select returns)
            self.drain()
        return self.received

    def restore(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        signal.set_wakeup_fd(self._old_fd)
        self._r.close()
        self._w.close()
