"""bridge.stop_signals: a process's main thread takes SIGTERM/SIGINT without a handler, also while it holds a lock."""
from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# The pattern that hung the simulator: a main thread forever in Event.wait (taking the Event's lock), a worker
# thread, numpy's (OpenBLAS's) threads. A handler that set that Event could deadlock; here the signal is noted.
CHILD = textwrap.dedent("""
    import sys, threading, time
    import numpy
    from bridge.stop_signals import StopSignals
    stop = StopSignals()
    busy = threading.Event()
    worker = threading.Thread(target=lambda: busy.wait(30.0), daemon=True)
    worker.start()
    print("ready", flush=True)
    while stop.wait(0.0) is None:
        busy.wait(1e-4)
    print("stopped by", stop.received, stop.wait(5.0), flush=True)
""")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_ends_a_main_thread_that_keeps_taking_a_lock(sig):
    for _ in range(5):  # the signal lands at a random point of the loop each time
        proc = subprocess.Popen([sys.executable, "-c", CHILD], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "ready"
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=10)
        finally:
            proc.kill()
        # the first signal is kept (a later wait returns it at once), whichever thread the kernel gave it to
        assert proc.returncode == 0 and out.split() == ["stopped", "by", str(int(sig)), str(int(sig))], err


def test_restore_puts_the_previous_handlers_back():
    from bridge.stop_signals import StopSignals

    before = [signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)]
    stop = StopSignals()
    try:
        assert stop.wait(0.0) is None and signal.getsignal(signal.SIGTERM) != before[0]
    finally:
        stop.restore()
    assert [signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)] == before
