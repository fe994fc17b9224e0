"""The harness end to end (emulated MTi → the real daemon process → MAVLink over UDP) on real recordings and
simulated experiments: every run passes the thresholds that the breakage tests show a broken chain fails."""
import json

import pytest

from bridge import cli
from sitl.harness import runner
from sitl.loaders import load

pytestmark = pytest.mark.slow

SPEED = 4.0


def _assert_healthy(result, rate_hz=50.0):
    assert result.passed, result.failures
    assert result.rate_hz == pytest.approx(rate_hz, rel=0.05)
    assert result.messages["ATTITUDE_QUATERNION"] > 0 and result.messages["ATTITUDE"] > 0
    assert result.lost_samples <= 0.01 * result.details["window_samples"]
    assert result.latency_ms["p50"] < 20.0


def test_the_demo_on_the_bundled_recording_prints_a_passing_table(tmp_path, capsys):
    out = tmp_path / "demo.json"
    code = cli.main(["sitl", "default", "--duration", "12", "--speed", str(SPEED), "--json", str(out),
                     "--report", str(tmp_path / "report")])
    table = capsys.readouterr().out
    assert code == 0, table
    for line in ("ATTITUDE_QUATERNION", "latency p50 / p99", "roll/pitch error RMSE / max", "lost samples", "PASS"):
        assert line in table
    figures = json.loads(out.read_text())
    assert figures["passed"] is True
    assert set(figures) >= {"messages", "rate_hz", "latency_ms", "attitude_error_deg", "lost_samples", "passed"}
    assert set(figures["latency_ms"]) == {"p50", "p99"}
    assert figures["attitude_error_deg"]["rmse"]["roll_pitch"] < 3.0
    for png in ("attitude.png", "error.png"):
        assert (tmp_path / "report" / png).stat().st_size > 10_000


@pytest.mark.parametrize("path", ["broad/07_excerpt.npz", "ulog/sample_excerpt.ulg"])
def test_recorded_streams_pass(fixtures_dir, path):
    _assert_healthy(runner.run_replay(load(str(fixtures_dir / path)), speed=SPEED, rate_hz=50.0))


@pytest.mark.parametrize("scenario", [
    "scenario:dual-axis?duration_s=8",                      # 20° tilt about X, ±10° sine about Y
    "scenario:steps?duration_s=10&hold_s=2&amps_deg=20",   # 20° steps about Y and back
    "scenario:turntable-r10-v60?duration_s=8",             # centripetal acceleration while turning
])
def test_simulated_experiments_pass(scenario):
    _assert_healthy(runner.run_replay(load(scenario), speed=SPEED, rate_hz=50.0))


@pytest.mark.shared
def test_the_shared_px4_flight_passes_at_a_higher_output_rate(shared_dir):
    recording = load(str(shared_dir / "data/ulog/sample.ulg")).slice(10.0, 25.0)
    _assert_healthy(runner.run_replay(recording, speed=1.5, rate_hz=100.0), rate_hz=100.0)


def test_a_daemon_that_cannot_start_ends_the_run_with_its_own_message(fixtures_dir, capsys):
    code = cli.main(["sitl", str(fixtures_dir / "broad/07_excerpt.npz"), "--inject-mounting", "sideways"])
    err = capsys.readouterr().err
    assert code == 2
    assert "the daemon exited" in err and "device.mounting" in err  # the daemon's message, with its fix
