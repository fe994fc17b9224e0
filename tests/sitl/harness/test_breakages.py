"""Each breakage of the chain that the harness must catch, injected through the real processes: the verdict
turns to FAIL, for the reason the breakage should cause. (The same recording passes in test_harness_replay.)"""
import pytest

from sitl.emulator import Faults
from sitl.harness import runner
from sitl.loaders import load

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recording(fixtures_dir):
    # BROAD trial 07 excerpt: at rest, then fast rotation about every axis
    return load(str(fixtures_dir / "broad/07_excerpt.npz"))


def _run(recording, mounting=None, **faults):
    return runner.run_replay(recording, speed=4.0, rate_hz=50.0, faults=Faults(**faults), mounting=mounting)


def test_a_frame_mix_up_the_daemon_started_without_the_z_up_mounting_fails(recording):
    result = _run(recording, mounting="identity")
    assert not result.passed
    assert result.attitude_error_deg["max"]["roll_pitch"] > 90  # the sensor read as FRD: upside down
    assert any("roll/pitch" in f for f in result.failures)


def test_an_axis_swap_in_the_mounting_fails(recording):
    result = _run(recording, mounting="180,0,90 deg")  # z-up, but with x and y exchanged
    assert not result.passed
    assert any("roll/pitch" in f or "heading" in f for f in result.failures)


def test_a_gyro_sign_error_in_the_sensor_data_fails(recording):
    # the emulated MTi sends the x rate of turn negated (a miswired or misconfigured axis); the excerpt
    # rotates fast about the sensor's x (RMS 5.4 rad/s), so the daemon's attitude turns the wrong way
    result = _run(recording, flip_axes=("gyr_x",))
    assert not result.passed
    assert result.attitude_error_deg["max"]["roll_pitch"] > 90
    assert result.attitude_error_deg["rmse"]["roll_pitch"] > 20
    assert any("roll/pitch RMSE" in f for f in result.failures)


def test_a_sign_error_on_a_less_exercised_gyro_axis_still_fails(recording):
    # z carries only 0.75 rad/s RMS here: the error is smaller, still out of both roll/pitch thresholds
    # (the estimator run offline on the flipped excerpt: RMSE 4.2°, max 13.6°; matched by stamp the harness
    # measures the same; the rate heuristics it replaced tied messages to wrong samples and reported > 20°)
    result = _run(recording, flip_axes=("gyr_z",))
    assert not result.passed
    assert result.attitude_error_deg["max"]["roll_pitch"] > 10 and result.attitude_error_deg["rmse"]["roll_pitch"] > 3
    assert any("roll/pitch" in f for f in result.failures)
    assert result.lost_samples == 0  # a sign error loses nothing: the stamps, not the rates, find the samples


def test_a_stalled_stream_fails_and_the_stall_is_reported_then_recovers(recording):
    # 1.3 s without a frame, mid-motion, at real time; the recording goes on after it
    result = runner.run_replay(recording, speed=1.0, rate_hz=50.0, faults=Faults(stall_at_s=2.0, stall_s=1.3))
    assert not result.passed
    assert any("stalled" in f for f in result.failures)
    assert result.lost_samples > 0.2 * result.details["window_samples"]
    events = result.details["events"]
    assert any("emulator: stall" in e for e in events)
    assert any("daemon: MTi: no sample" in e for e in events)
    # and the stream came back: attitudes from the samples after the stall arrived
    after = result.series["msg_t_s"] > 3.5
    assert after.sum() > 0.8 * 50.0 * (recording.duration_s - 3.5)
