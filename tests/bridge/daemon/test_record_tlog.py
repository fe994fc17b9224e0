"""``--record``'s telemetry log (.tlog): what the daemon sent, readable by pymavlink and its mavlogdump."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.daemon.record import Recorder
from daemon_support import Bench


def _tlog_messages(path: Path, types=None) -> list:
    """Every message pymavlink's own tlog reader finds in ``path`` (its ``_timestamp`` from the stamp)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    try:
        while True:
            m = conn.recv_match(type=types)
            if m is None:
                return out
            if m.get_type() != "BAD_DATA":
                out.append(m)
    finally:
        conn.close()


def _heartbeat_frames(n: int) -> list[bytes]:
    from pymavlink.dialects.v20 import common

    mav = common.MAVLink(None, srcSystem=1, srcComponent=200)
    frames = []
    for k in range(n):
        msg = mav.heartbeat_encode(common.MAV_TYPE_ONBOARD_CONTROLLER, common.MAV_AUTOPILOT_INVALID, 0, k, 4)
        frames.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return frames


def test_a_killed_recorder_keeps_every_telemetry_entry_it_wrote(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parents[3])!r})
        sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
        from bridge.daemon.record import Recorder
        from test_record_tlog import _heartbeat_frames
        r = Recorder({str(tmp_path)!r})
        for k, frame in enumerate(_heartbeat_frames(500)):
            r.mavlink_sent(frame, 0, 1.7e9 + k * 0.01)
        print("written", flush=True)
        time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "written"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    (tlog,) = tmp_path.glob("*.tlog")
    beats = _tlog_messages(tlog, "HEARTBEAT")
    assert [m.custom_mode for m in beats] == list(range(500))
    stamps = np.array([m._timestamp for m in beats])
    np.testing.assert_allclose(stamps - 1.7e9, np.arange(500) * 0.01, atol=1e-5)


def test_rotated_telemetry_logs_each_start_on_an_entry_and_carry_the_link(tmp_path):
    r = Recorder(tmp_path, max_file_bytes=2048, max_files=100, sync_interval_s=0.0)
    for k, frame in enumerate(_heartbeat_frames(300)):
        r.mavlink_sent(frame, k % 2, 1.7e9 + k * 0.01)
    r.close()
    files = sorted(tmp_path.glob("*.tlog"))
    assert len(files) >= 4 and all(p.stat().st_size <= 2048 for p in files)  # 300 × 29 B = 8.7 kB
    beats = [m for p in files for m in _tlog_messages(p, "HEARTBEAT")]  # every file parses from its start
    assert [m.custom_mode for m in beats] == list(range(300))
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(files[0]), dialect="common")
    links = [conn.recv_match(type="HEARTBEAT") and conn._link for _ in range(4)]
    conn.close()
    assert links == [0, 1, 0, 1]


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path, rate_hz=200.0, seconds=4.0)
    yield b
    b.close()


@pytest.mark.slow
def test_the_daemon_logs_what_it_sent_and_pymavlink_tools_read_it(bench, tmp_path):
    rec = tmp_path / "rec"
    t_unix_start = time.time()
    d = bench.start_daemon("--rate", "50", "--record", str(rec))
    bench.wait_finished()
    assert d.terminate() == 0, d.log()
    t_unix_end = time.time()
    (tlog,) = rec.glob("*.tlog")

    logged = _tlog_messages(tlog)
    kinds = {m.get_type() for m in logged}
    assert {"HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "STATUSTEXT"} <= kinds
    # the same ATTITUDE_QUATERNIONs, in the same order, as the ground station received (loopback loses none)
    got = [m for _, m in bench.rx.of_type("ATTITUDE_QUATERNION")]
    in_log = [m for m in logged if m.get_type() == "ATTITUDE_QUATERNION"]
    assert len(got) >= 150 and len(in_log) == len(got)
    assert [m.time_boot_ms for m in in_log] == [m.time_boot_ms for m in got]
    np.testing.assert_array_equal([[m.q1, m.q2, m.q3, m.q4] for m in in_log], [[m.q1, m.q2, m.q3, m.q4] for m in got])
    # stamps: when it was sent, on the Unix clock, never going back
    stamps = np.array([m._timestamp for m in logged])
    assert np.all(np.diff(stamps) >= 0)
    assert t_unix_start - 1.0 <= stamps[0] and stamps[-1] <= t_unix_end + 1.0
    # the goodbye heartbeat (MAV_STATE_POWEROFF) is the last entry of a clean stop
    last_beat = [m for m in logged if m.get_type() == "HEARTBEAT"][-1]
    assert last_beat.system_status == 7

    # mavlogdump, pymavlink's command-line reader, finds the same messages
    tool = shutil.which("mavlogdump.py", path=os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"])
    if tool is None:
        pytest.skip("pymavlink's mavlogdump.py is not installed beside this Python")
    out = subprocess.run([sys.executable, tool, "--types", "ATTITUDE_QUATERNION", str(tlog)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert sum("ATTITUDE_QUATERNION" in line for line in out.stdout.splitlines()) == len(got)
