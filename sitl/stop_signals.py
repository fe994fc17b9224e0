"""SIGTERM and SIGINT for a tool's main thread (the autopilot simulator, the MTi emulator), without a lock.

A Python signal handler runs in the main thread between two of its bytecodes, also while that thread holds a
lock: one that sets a ``threading.Event`` the main thread is waiting on can take the Event's lock a second
time and hang the process for good (CPython issue 126434 is the multiprocessing twin). The simulator, which
stopped that way, was once seen in CI still running 10 s after SIGTERM (not reproduced since: the cause is not
confirmed; its test now prints the threads' stacks if it happens again). Here the handler only notes the
signal (a list append takes no lock) and the main thread waits on a socket that the interpreter's own C-level handler writes to
(``signal.set_wakeup_fd``), as the daemon's loop does. Blocking the signals instead is no cure: threads that
native libraries start at import (OpenBLAS's) do not block them, and the kernel may hand the signal to one.
"""
from __future__ import annotations

import select
import signal
import socket

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopSignals:
    """From the main thread: ``wait`` returns the first stop signal that came, or None after ``timeout_s``;
    ``restore`` puts the previous handlers back."""

    def __init__(self) -> None:
        self._received: list[int] = []
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._w.fileno(), warn_on_full_buffer=False)
        self._old = {s: signal.signal(s, self._note) for s in STOP_SIGNALS}

    def _note(self, signum, _frame) -> None:
        self._received.append(signum)

    @property
    def received(self) -> int | None:
        return self._received[0] if self._received else None

    def wait(self, timeout_s: float) -> int | None:
        if not self._received:
            select.select([self._r], [], [], max(0.0, timeout_s))  # (the handler has run once select returns)
            try:
                while self._r.recv(64):
                    pass
            except BlockingIOError:
                pass
        return self.received

    def restore(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        signal.set_wakeup_fd(self._old_fd)
        self._r.close()
        self._w.close()
