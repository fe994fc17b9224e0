"""Faults: the process stays up (or exits cleanly on SIGTERM) and says what happened."""
from __future__ import annotations

import subprocess
import sys
import re
import time

import numpy as np
import pytest

from daemon_support import ESTIMATOR, ROOT, Bench, Receiver, free_udp_port, synthetic_recording


@pytest.fixture
def made(tmp_path):
    benches = []
    yield benches
    for b in benches:
        b.close()


def test_garbage_nan_gaps_and_an_unreachable_destination(made, tmp_path):
    rec = synthetic_recording(1200, 100.0)
    rec.gyr_rad_s[300] = np.nan  # one NaN sample in the stream
    b = Bench(tmp_path, rate_hz=100.0, recording=rec)
    made.append(b)
    dead_port = free_udp_port()  # nobody listens there: ICMP port unreachable
    d = b.start_daemon("--rate", "100", "--status-rate", "2", "--mavlink", f"udpout:127.0.0.1:{dead_port}")
    assert b.rx.wait_for("ATTITUDE_QUATERNION", 10) is not None
    b.emu.corrupt(5)  # garbage on the line
    time.sleep(0.5)
    b.emu.drop(3)  # a gap in the packet counter
    assert b.rx.wait_text("unreachable", 5) is not None
    late = Receiver(port=dead_port)  # the ground station comes up: the link recovers by itself
    b.extra_receivers.append(late)
    assert b.rx.wait_text("reachable again", 12) is not None
    assert late.wait_for("ATTITUDE_QUATERNION", 3) is not None
    b.wait_finished()

    texts = " | ".join(b.rx.texts())
    assert "unreachable" in texts and f"127.0.0.1:{dead_port}" in texts
    assert "NaN" in texts
    assert "outside valid frames" in texts or "garbage" in texts
    assert "lost before counter" in texts or "samples lost in" in texts
    assert d.alive()
    quats = [m for _, m in b.rx.of_type("ATTITUDE_QUATERNION")]
    q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in quats])
    assert np.isfinite(q).all()
    # every sample that reached the daemon intact went out (1200 written, 3 dropped, ≤ 5 corrupted, the NaN
    # one dropped by the driver's plausibility check before the daemon: issue 13)
    assert 1200 - 3 - 5 - 1 <= len(quats) <= 1200 - 3 - 1
    status = b.rx.wait_for("ACF_STATUS", 3, cond=lambda m: m.samples_missing >= 3)
    assert status is not None and status.gap_events >= 1
    log = d.log()
    assert "unreachable" in log and "NaN" in log


def test_device_unplugged_and_plugged_back_then_sigterm(made, tmp_path):
    b = Bench(tmp_path, rate_hz=100.0, seconds=3.0, loop=True)
    made.append(b)
    d = b.start_daemon("--rate", "50")
    assert b.rx.wait_for("ATTITUDE_QUATERNION", 10) is not None
    t_unplug = time.monotonic()
    b.emu.vanish(3.0)
    lost = b.rx.wait_for("STATUSTEXT", 5, cond=lambda m: "lost" in m.text and "MTi" in m.text, since=t_unplug)
    assert lost is not None, d.log()
    time.sleep(1.2)
    assert d.alive()
    beat = b.rx.wait_for("HEARTBEAT", 3, since=time.monotonic())
    assert beat is not None and beat.system_status == 5  # MAV_STATE_CRITICAL while the sensor is away
    back = b.rx.wait_for("STATUSTEXT", 15, cond=lambda m: "connected" in m.text, since=t_unplug)
    assert back is not None, d.log()
    t_back = time.monotonic()
    assert b.rx.wait_for("ATTITUDE_QUATERNION", 10, since=t_back) is not None
    time.sleep(1.5)
    resumed = b.rx.of_type("ATTITUDE_QUATERNION", since=t_back)
    assert len(resumed) > 50  # streaming again at 50 Hz
    beat = b.rx.wait_for("HEARTBEAT", 3, since=time.monotonic())
    assert beat is not None and beat.system_status == 4
    # SIGTERM: a clean exit that says so
    assert d.terminate(timeout=10) == 0
    log = d.log()
    assert "stopping (SIGTERM)" in log and "lost" in log and "Traceback" not in log


def _run(*args: str, timeout: float = 60.0, env: dict | None = None) -> subprocess.CompletedProcess:
    import os

    full = {k: v for k, v in os.environ.items() if k not in ("JOURNAL_STREAM", "INVOCATION_ID")}
    full.update(env or {})
    return subprocess.run([sys.executable, "-m", "bridge.cli", "run", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, env=full)


def test_wrong_config_values_stop_the_daemon_naming_key_and_fix(tmp_path):
    done = _run("--estimator", ESTIMATOR, "--sensor-rate", "100", "--rate", "400", "--device", "/dev/null")
    assert done.returncode == 2
    assert "mavlink.rate_hz" in done.stderr and "lower the output rate" in done.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[mavlink]\noutputs = ["udpout:127.0.0.1:14550"]\nsytem_id = 3\n')
    done = _run("--config", str(cfg))
    assert done.returncode == 2 and "mavlink.sytem_id" in done.stderr and "system_id" in done.stderr
    cfg.write_text('[estimator]\nname = "acf"\n[estimator.params]\nno_such_gain = 1.0\n')
    done = _run("--config", str(cfg))
    assert done.returncode == 2 and "estimator.params.no_such_gain" in done.stderr
    done = _run("--estimator", ESTIMATOR, "--mavlink", "udp-out:1.2.3.4")
    assert done.returncode == 2 and "udpout:HOST:PORT" in done.stderr
    # under systemd (journald on stderr): syslog priorities, no timestamps
    done = _run("--estimator", ESTIMATOR, "--mavlink", "udp-out:1.2.3.4", env={"JOURNAL_STREAM": "8:1234"})
    assert done.returncode == 2
    assert done.stderr.splitlines()[-1].startswith("<3>bridge.daemon: configuration error: mavlink output")


def test_no_sensor_value_ends_the_process(made, tmp_path):
    """Issue 13: accelerometer and gyro vectors at float32's limit (norm above float32's maximum) used to end
    the daemon with OverflowError in ACF_STATUS packing, on every restart."""
    rec = synthetic_recording(800, 100.0)
    rec.acc_m_s2[200:260] = 3.0e38  # each axis representable on the wire, the norm is not (5.2e38)
    rec.gyr_rad_s[230:240] = -3.0e38
    rec.acc_m_s2[400] = (1e-45, -1e-45, 0.0)  # and the other end: subnormal, a zero norm
    b = Bench(tmp_path, rate_hz=100.0, recording=rec)
    made.append(b)
    d = b.start_daemon("--rate", "100", "--status-rate", "10", "--odometry", "on", "--odometry-rate", "100")
    b.wait_finished()
    assert d.alive(), d.log()
    assert "Traceback" not in d.log() and "OverflowError" not in d.log()
    statuses = [m for _, m in b.rx.of_type("ACF_STATUS")]
    # what the driver's plausibility check (issue 13) drops never reaches the daemon: it says how many
    dropped = sum(int(re.search(r"MTi: (\d+) sample\(s\) dropped", t).group(1))
                  for t in b.rx.texts() if re.search(r"MTi: \d+ sample\(s\) dropped", t))
    assert len(statuses) >= 50
    assert statuses[-1].samples_received + dropped == 800  # every sample reached the estimator or was reported
    for m in statuses:  # every field a value its type carries (pymavlink decoded them)
        assert all(abs(x) <= 3.5e38 for x in m.gyro_bias if x == x)
    odo = [m for _, m in b.rx.of_type("ODOMETRY")]
    assert len(odo) >= 700  # the estimates kept going out around the hostile stretch
    assert d.terminate() == 0
