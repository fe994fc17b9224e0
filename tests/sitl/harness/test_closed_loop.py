"""The closed loop: a vehicle flown on the daemon's attitude stream (ODOMETRY once the daemon sends it), through
the emulator and the real daemon, against the same vehicle flown on its true attitude."""
import json
import re

import numpy as np
import pytest

from bridge import cli
from sitl.harness.closed_loop import ClosedLoopConfig
from sitl.harness import runner

pytestmark = pytest.mark.slow


def _check_flight(result):
    assert result.passed, result.failures
    assert result.steps, "the plan has steps: a check over none would pass on nothing"
    for step in result.steps:  # every 20° step settles within the bound the report prints
        assert step["settle_s"] <= result.settling_bound_s, step
        # and not much slower than on the truth: the chain's delay costs little
        assert step["settle_s"] <= step["truth_settle_s"] + 0.25, step
    assert result.hold_max_deg["chain"] <= result.hold_bound_deg  # gusts held
    assert not any("lost" in e for e in result.events)
    assert result.stream["attitude_error_deg"]["rmse"]["roll_pitch"] < 2.0


def test_short_flight_settles_each_step_and_holds_the_gust():
    result = runner.run_closed_loop(ClosedLoopConfig(short=True))
    _check_flight(result)
    # the daemon's peer was the simulated autopilot: it heard the daemon's heartbeat every second, and the
    # vehicle flew on the daemon's ODOMETRY, judged on it by time stamp (boot clock, then the autopilot's)
    assert result.stream["autopilot_peer"]["heartbeats"] >= 4
    assert result.stream["flown_on"] == "ODOMETRY"
    assert result.stream["autopilot_peer"]["odometry"] >= 0.9 * 100 * 6  # 100 Hz for 6 s
    assert result.comparison.details["alignment"]["by"] == "time stamp"


def test_full_flight_steps_on_every_axis_and_holds_gusts_and_a_shove():
    # at real time: faster, the emulated device clock outruns the host's and the daemon's per-sample stamps
    # collapse onto read times (bridge/daemon/clock.py follows ≤ 100 ppm), which the harness then misreads
    result = runner.run_closed_loop(ClosedLoopConfig(speed=1.0))
    _check_flight(result)
    assert {tuple(s["target_rpy_deg"]) for s in result.steps} >= {(20, 0, 0), (0, 20, 0), (0, 0, 20)}


def test_the_loop_fails_visibly_when_the_daemon_is_stopped_mid_flight(tmp_path, capsys):
    out = tmp_path / "cl.json"
    # at real time: at ×2 the simulation fell behind the wall clock in CI (166 steps > 50 ms late) and the
    # stream was seen lost at 1.31 s, before the stop
    code = cli.main(["sitl", "--closed-loop", "--short", "--speed", "1", "--stop-daemon-at", "2.0",
                     "--json", str(out)])
    table = capsys.readouterr().out
    assert code == 1
    assert "FAIL" in table
    # lost where the daemon stopped: its last attitude is of a sample just before 2.0 s (1.97 s seen)
    lost = re.search(r"attitude stream lost at ([\d.]+) s", table)
    assert lost and 1.75 <= float(lost.group(1)) <= 2.5, table
    figures = json.loads(out.read_text())
    assert figures["passed"] is False
    assert any("stream lost" in f for f in figures["failures"])
    assert figures["steps"][-1]["settle_s"] is None  # the step after the stop never settled (inf: JSON null)


def test_a_scenario_input_is_flown_as_the_setpoint_trajectory(tmp_path, capsys):
    # 20° steps about the sensor's y (the body's pitch) of the steps scenario, 6 s: its reference is the setpoint
    out = tmp_path / "traj.json"
    code = cli.main(["sitl", "--closed-loop", "scenario:steps?amps_deg=20&hold_s=1.5&duration_s=6&rest_s=1",
                     "--json", str(out)])
    table = capsys.readouterr().out
    figures = json.loads(out.read_text())
    assert code == 0, table
    assert "tracking the input's reference attitude" in table and "PASS" in table
    tr = figures["tracking"]
    assert tr["input"] == "scenario-steps"
    # the setpoint moved: the vehicle really flew the steps (not a level hover with a zero error)
    from estimators import rotations as rot
    from sitl.harness.closed_loop import reference_trajectory
    from sitl.loaders import load

    traj = reference_trajectory(load("scenario:steps?amps_deg=20&hold_s=1.5&duration_s=6&rest_s=1"), 200.0)
    pitch = np.degrees(rot.quat_to_euler(traj.quat_wxyz)[:, 1])
    assert np.ptp(pitch) == pytest.approx(20.0, abs=0.5) and traj.duration_s == pytest.approx(5.99, abs=0.02)
    assert tr["chain"]["rmse_deg"] <= tr["bound_rmse_deg"] and tr["chain"]["max_deg"] <= tr["bound_max_deg"]
    assert tr["chain"]["rmse_deg"] <= tr["truth"]["rmse_deg"] + 1.0
    assert figures["attitude_error_deg"]["rmse"]["roll_pitch"] < 2.0
    assert figures["steps"] == []


def test_an_input_without_a_reference_stops_with_a_clear_error(tmp_path, capsys):
    csv = tmp_path / "noref.csv"
    rows = ["t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x,mag_y,mag_z"]
    rows += [f"{k / 100:.2f},0,0,0,0,0,9.81,0.2,0,0.4" for k in range(50)]
    csv.write_text("\n".join(rows) + "\n")
    code = cli.main(["sitl", "--closed-loop", str(csv)])
    err = capsys.readouterr().err
    assert code == 2
    assert "no reference attitude" in err and "scenario:steps" in err and "no INPUT" in err
