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
