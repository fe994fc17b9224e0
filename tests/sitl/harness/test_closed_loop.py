"""The closed loop: a vehicle flown on the daemon's ATTITUDE_QUATERNION, through the emulator and the real
daemon, against the same vehicle flown on its true attitude."""
import json

import pytest

from bridge import cli
from sitl.closed_loop import ClosedLoopConfig
from sitl.harness import runner

pytestmark = pytest.mark.slow


def _check_flight(result):
    assert result.passed, result.failures
    for step in result.steps:  # every 20° step settles within the bound the report prints
        assert step["settle_s"] <= result.settling_bound_s, step
        # and not much slower than on the truth: the chain's delay costs little
        assert step["settle_s"] <= step["truth_settle_s"] + 0.25, step
    assert result.hold_max_deg["chain"] <= result.hold_bound_deg  # gusts held
    assert not any("lost" in e for e in result.events)
    assert result.stream["attitude_error_deg"]["rmse"]["roll_pitch"] < 2.0


def test_short_flight_settles_each_step_and_holds_the_gust():
    _check_flight(runner.run_closed_loop(ClosedLoopConfig(short=True)))


def test_full_flight_steps_on_every_axis_and_holds_gusts_and_a_shove():
    result = runner.run_closed_loop(ClosedLoopConfig(speed=1.5))
    _check_flight(result)
    assert {tuple(s["target_rpy_deg"]) for s in result.steps} >= {(20, 0, 0), (0, 20, 0), (0, 0, 20)}


def test_the_loop_fails_visibly_when_the_daemon_is_stopped_mid_flight(tmp_path, capsys):
    out = tmp_path / "cl.json"
    code = cli.main(["sitl", "--closed-loop", "--short", "--speed", "2", "--stop-daemon-at", "2.0",
                     "--json", str(out)])
    table = capsys.readouterr().out
    assert code == 1
    assert "FAIL" in table and "attitude stream lost at 2." in table
    figures = json.loads(out.read_text())
    assert figures["passed"] is False
    assert any("stream lost" in f for f in figures["failures"])
    assert figures["steps"][-1]["settle_s"] is None  # the step after the stop never settled (inf: JSON null)
