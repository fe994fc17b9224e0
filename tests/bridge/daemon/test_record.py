"""``--record``: files that survive the process being killed, rotated by size."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from bridge.daemon.record import CSV_HEADER, Recorder


class _Att:
    def __init__(self, k):
        self.quat_wxyz = np.array([1.0, 0.0, 0.0, k * 1e-3])
        self.euler_rpy_rad = np.array([0.0, 0.0, k * 2e-3])
        self.rates_rad_s = np.zeros(3)


def test_a_killed_recorder_keeps_everything_it_wrote(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time, numpy as np
        sys.path.insert(0, {str(os.getcwd())!r})
        from bridge.daemon.record import Recorder
        class A:
            quat_wxyz = np.array([1.0, 0, 0, 0]); euler_rpy_rad = np.zeros(3); rates_rad_s = np.zeros(3)
        r = Recorder({str(tmp_path)!r})
        for k in range(500):
            r.raw_bytes(bytes([k % 256]) * 10)
            r.estimate(k * 0.0025, k, k, 0, A())
        print("written", flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(__file__) + "/../../..")
    try:
        assert proc.stdout.readline().strip() == "written"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    raw = list(tmp_path.glob("*.bin"))
    csv = list(tmp_path.glob("*.csv"))
    assert len(raw) == 1 and len(csv) == 1
    assert raw[0].stat().st_size == 5000
    lines = csv[0].read_text().splitlines()
    assert lines[0] + "\n" == CSV_HEADER and len(lines) == 501
    assert lines[-1].startswith("1.247500,499,499,0,")


def test_files_rotate_by_size_and_old_ones_are_pruned(tmp_path):
    r = Recorder(tmp_path, max_file_bytes=4096, max_files=3, sync_interval_s=0.0)
    for k in range(400):
        r.raw_bytes(b"\xfa" * 100)  # 40 kB in total: 10 files' worth
        r.estimate(k * 0.01, k, k, 0, _Att(k))
        r.tick(time.monotonic())
    r.close()
    raw = sorted(tmp_path.glob("*.bin"))
    csv = sorted(tmp_path.glob("*.csv"))
    assert len(raw) == 3 and len(csv) == 3
    assert all(p.stat().st_size <= 4096 for p in raw + csv)
    assert raw[-1].name.endswith("-010.bin")
    for p in csv:  # every rotated estimate file starts with its header
        assert p.read_text().startswith(CSV_HEADER)
