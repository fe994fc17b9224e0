"""The daemon object in-process: what one sample does, without a device (fast, deterministic)."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from bridge.daemon import config
from bridge.daemon.main import Daemon
from bridge.xsens.samples import ImuSample
from daemon_support import ESTIMATOR, Receiver


@pytest.fixture
def daemon(tmp_path):
    rx = Receiver()
    p = argparse.ArgumentParser()
    config.add_arguments(p)
    args = p.parse_args(["--estimator", ESTIMATOR, "--device", str(tmp_path / "absent"), "--mavlink", rx.url,
                         "--state-file", str(tmp_path / "p.json"), "--sensor-rate", "100", "--rate", "50"])
    d = Daemon(config.load(args))
    d.links.open_due(0.0)
    yield d, rx
    d.links.close()
    d.session.close()
    rx.close()


def _sample(k: int, gyr=(0.0, 0.0, 0.1)) -> ImuSample:
    return ImuSample(t_s=k * 0.01, packet_counter=k, gyr_rad_s=np.array(gyr), acc_m_s2=np.array([0, 0, -9.81]),
                     mag=np.array([0.2, 0.0, 0.45]), status_word=3, clipping=False, gap=0)


def test_decimation_by_the_device_clock(daemon):
    d, rx = daemon
    for k in range(100):  # 1 s of 100 Hz samples at 50 Hz out: every other one, the first included
        d._on_sample(_sample(k), 0.0)
    assert d.samples_received == 100 and d.samples_sent == 50


def test_a_backlog_through_the_estimator_in_one_call_sends_what_one_by_one_sends(tmp_path):
    p = argparse.ArgumentParser()
    config.add_arguments(p)
    d, ref = (Daemon(config.load(p.parse_args(["--estimator", ESTIMATOR, "--device", str(tmp_path / "absent"),
                                               "--state-file", str(tmp_path / f"{k}.json"), "--sensor-rate", "100",
                                               "--rate", "10"]))) for k in (1, 2))
    sent = {id(d): [], id(ref): []}
    for x in (d, ref):
        x.telemetry.send = lambda stamp, mon, odom, att, diag, mag, _to=sent[id(x)]: _to.append(
            (mon, odom, att.quat_wxyz.tolist(), att.rates_rad_s.tolist()))
    samples = [_sample(k, gyr=(0.3 * np.sin(k / 7), 0.1, -0.2)) for k in range(41)]
    samples[17] = _sample(17, gyr=(np.nan, 0.0, 0.0))  # a NaN sample inside a batch: skipped alike
    for s in samples:
        ref._on_sample(s, 0.0)
    d._on_samples(samples[:1], 0.0)  # one alone, then a backlog of 40 (one batch per output: 10 samples)
    d._on_samples(samples[1:], 0.0)
    assert len(sent[id(d)]) == 5 and sent[id(d)] == sent[id(ref)]
    assert (d.samples_received, d.bad_samples) == (ref.samples_received, ref.bad_samples) == (41, 1)


def test_an_estimator_failure_skips_the_sample_and_is_reported(daemon, monkeypatch):
    d, rx = daemon

    def broken(*a, **k):
        raise FloatingPointError("kernel blew up")

    monkeypatch.setattr(d.estimator, "update", broken)
    d._on_sample(_sample(0), 0.0)  # does not raise
    assert d.estimator_errors == 1 and d.samples_sent == 0
    assert rx.wait_text("estimator failed", 3) is not None


def test_heartbeat_says_boot_while_the_kernels_compile_however_long(daemon, monkeypatch):
    import time

    d, rx = daemon
    real = d.estimator.update

    def slow_compile(*a, **k):  # a Pi-class first start: the compile outlasts several heartbeats
        time.sleep(3.2)
        return real(*a, **k)

    monkeypatch.setattr(d.estimator, "update", slow_compile)
    t0 = time.monotonic()
    d.compile_kernels()
    beats = [m for t, m in rx.of_type("HEARTBEAT") if t >= t0]
    assert len(beats) >= 3 and all(m.system_status == d.dialect.MAV_STATE_BOOT for m in beats)
    # compiled: BOOT while waiting for the first sample, for 10 s from now, not from the daemon's start
    assert d.system_status(time.monotonic() + 5.0) == d.dialect.MAV_STATE_BOOT


def test_a_boot_beat_missed_at_the_end_of_the_compile_is_sent_at_once(daemon, monkeypatch):
    """Loading a kernel holds the GIL: the boot thread's wait may time out, then get the GIL only after the
    compile ended, see it done and send nothing. The loop's first beat is then due at once (a second after
    the last boot beat), not a second after the compile: no 2 s gap (a CI failure, 7 beats in 8 s)."""
    import threading
    import time

    d, rx = daemon
    real = d.estimator.update

    def slow_compile(*a, **k):
        time.sleep(1.5)
        return real(*a, **k)

    class LateWake(threading.Event):  # a timed-out wait resumes only once the event is set (the GIL's delay)
        def wait(self, timeout=None):
            return super().wait(timeout) or super().wait()

    monkeypatch.setattr(d.estimator, "update", slow_compile)
    monkeypatch.setattr(threading, "Event", LateWake)
    t0 = time.monotonic()
    d.compile_kernels()
    monkeypatch.undo()
    after_s = time.monotonic()
    beats = [t for t, m in rx.of_type("HEARTBEAT") if t >= t0]
    assert len(beats) == 1  # the one boot beat; its second ended during the compile
    assert after_s - t0 > 1.4 and d.next_heartbeat_s <= beats[0] + 1.0 < after_s


def test_between_sent_samples_the_loop_does_not_wake_per_frame(tmp_path):
    """400 Hz in, 50 Hz out (issue 12 item 6): once the sample clock has settled (a quarter second), the loop
    reads an output interval's backlog and the sample to send in one read, just after that sample arrives:
    about one wake-up per output instead of 8 frames; every sample still arrives and every eighth goes out."""
    import os
    import signal
    import threading
    import time
    import tty

    from bridge.xsens import mtdata2
    from bridge.xsens.session import imu_outputs

    rate_hz, seconds = 400.0, 1.5
    rx = Receiver()
    p = argparse.ArgumentParser()
    config.add_arguments(p)
    d = Daemon(config.load(p.parse_args([
        "--estimator", ESTIMATOR, "--device", str(tmp_path / "pty"), "--mavlink", rx.url, "--state-file",
        str(tmp_path / "p.json"), "--sensor-rate", f"{rate_hz:g}", "--rate", "50", "--status-rate", "1"])))
    ids = [did for did, _ in imu_outputs(rate_hz)]
    values = [0, 0, 3, (0.0, 0.0, 9.81), (0.01, -0.02, 0.03), (0.3, 0.0, -0.5)]
    n = int(rate_hz * seconds)
    frames = [mtdata2.encode_frame(zip(ids, [k & 0xFFFF, 1000 + 25 * k, *values[2:]])) for k in range(n)]
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(slave, False)
    d.session._ser, d.session._fd = object(), slave  # as connected: the loop reads the pty
    wakeups_late = []

    def device() -> None:
        t0 = time.monotonic()
        for k, f in enumerate(frames):
            time.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))
            os.write(master, f)
            if k == int(1.15 * rate_hz):
                wakeups_late.append(d.wakeups)  # from here on the clock has settled
        time.sleep(0.1)
        wakeups_late.append(d.wakeups)
        os.kill(os.getpid(), signal.SIGTERM)  # as systemd stops the service: the loop notes it and ends

    writer = threading.Thread(target=device, daemon=True)
    d.links.open_due(time.monotonic())
    writer.start()
    try:
        d.run()
    finally:
        writer.join(5)
        os.close(master)
        os.close(slave)
        d.session._ser = d.session._fd = None
        rx.close()
    frames_late = n - int(1.15 * rate_hz)
    assert d.samples_received == n and abs(d.samples_sent - n / 8) <= 1
    assert d.parked_wakes >= frames_late / 8 * 0.5  # the backlog of most output intervals in one read
    assert wakeups_late[1] - wakeups_late[0] < 0.5 * frames_late, (wakeups_late, frames_late)
    assert d.parked_early <= max(2, d.parked_wakes // 4)  # and woken after the sample to send, mostly
