"""Faults of the emulated device end as reported events and a recovered stream, never a crash of any part."""
import numpy as np
import pytest

from sitl.emulator import Faults
from sitl.harness import runner
from sitl.loaders import load

pytestmark = pytest.mark.slow


def test_dropped_and_corrupted_frames_are_reported_and_the_attitude_stays_right():
    recording = load("scenario:dual-axis?duration_s=8")
    result = runner.run_replay(recording, speed=4.0, rate_hz=50.0, faults=Faults(drop_prob=0.03, corrupt_prob=0.03))
    events = result.details["events"]
    assert any("frames dropped" in e for e in events) and any("frames corrupted" in e for e in events)
    # the daemon noticed (sample gaps from the packet counter, garbage on the line) and said so over MAVLink
    daemon = [e.split("daemon: ", 1)[1].lower() for e in events if "daemon: " in e]
    assert any("lost" in text for text in daemon), events  # the gap in the packet counter
    assert any("frame" in text or "checksum" in text for text in daemon), events  # the garbage
    # a lost frame costs a sample, not the stream: every figure stays within its threshold
    assert result.passed, result.failures


def test_a_vanishing_port_is_reported_and_the_stream_resumes_after_reconnection():
    recording = load("scenario:dual-axis?duration_s=10")
    result = runner.run_replay(recording, speed=1.0, rate_hz=50.0, faults=Faults(vanish_at_s=3.0, vanish_s=1.5))
    events = result.details["events"]
    texts = " | ".join(events)
    assert "emulator: vanished" in texts and "emulator: reappeared" in texts
    assert "daemon: MTi lost" in texts
    assert sum("daemon: MTi connected" in e for e in events) >= 2, texts  # connected again after the outage
    # the outage shows in the verdict (a silent autopilot link must not pass) ...
    assert not result.passed and any("stalled" in f for f in result.failures)
    # ... and attitudes flow again afterwards, as accurate as before
    t = result.series["msg_t_s"]
    assert np.sum(t > 6.0) > 0.8 * 50.0 * (recording.duration_s - 6.0)
    assert result.attitude_error_deg["max"]["roll_pitch"] < 10.0
