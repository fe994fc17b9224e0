"""acf-bridge replay: an estimator over a recording, the sensor-frame attitude out, the error against the reference."""
from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest

from bridge.cli import main
from estimators import NAMES
from estimators.rotations import MOUNTING_Z_UP, quat_angle, quat_conj, quat_mul, quat_to_euler
from sitl.loaders import load
from sitl.replay import replay

BROAD_NPZ = "broad/07_excerpt.npz"


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    code = main(["replay", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_replay_writes_the_contract_arrays_and_prints_the_broad_error(tmp_path, capsys, fixtures_dir):
    out = tmp_path / "acf.npz"
    code, text, _ = run_cli(capsys, fixtures_dir / BROAD_NPZ, "--estimator", "acf", "--output", out, "--score")
    assert code == 0
    with np.load(out) as d:
        n = 1429
        assert d["error_total_deg"].shape == (n,)
        assert d["t_s"].shape == (n,) and d["quat_wxyz"].shape == (n, 4) and d["euler_rpy_rad"].shape == (n, 3)
        assert np.isfinite(d["quat_wxyz"]).all()
        np.testing.assert_allclose(np.linalg.norm(d["quat_wxyz"], axis=1), 1.0, atol=1e-9)
        # quat_wxyz is the sensor frame; euler_rpy_rad the body frame: body = sensor ⊗ mounting⁻¹
        q_body = quat_mul(d["quat_wxyz"], quat_conj(MOUNTING_Z_UP))
        np.testing.assert_allclose(np.abs(np.sin(quat_to_euler(q_body) - d["euler_rpy_rad"])), 0.0, atol=1e-9)
        info = json.loads(str(d["info"]))
        total = info["rmse_deg"]["total_rmse_deg"]
    assert "total" in text and f"{total:.2f}°" in text and "movement" in text
    # a frame mix-up (ENU vs NED, sensor vs body) would be tens of degrees off
    assert total < 5.0


def test_replay_scores_only_when_asked_and_prints_the_wall_time_of_this_replay(tmp_path, capsys, fixtures_dir):
    out = tmp_path / "acf.npz"
    t0 = time.perf_counter()
    code, text, _ = run_cli(capsys, fixtures_dir / BROAD_NPZ, "--estimator", "acf", "--output", out)
    waited_s = time.perf_counter() - t0
    assert code == 0
    assert "add --score" in text and "RMSE" not in text
    # called in-process (this test's process is older than the call), the time is the call's, not the process's
    printed_s = float(re.search(r"([0-9.]+) s wall from start to written", text).group(1))
    assert printed_s <= waited_s + 0.01
    with np.load(out) as d:
        assert "error_total_deg" not in d.files and d["quat_wxyz"].shape == (1429, 4)
        assert json.loads(str(d["info"]))["rmse_deg"] is None


@pytest.mark.parametrize("estimator", ["acf-plus", "acf"])  # Euler angles filled beside the kernel, or by it
def test_the_pipelined_replay_writes_the_file_of_the_whole_recording_path(tmp_path, fixtures_dir, estimator):
    """replay_to_npz (the command without --score: chunks, a writer thread) against replay() then write_npz: the
    same members in the same order, the same bytes of every array (chunks of 500 rows: three and a short one)."""
    from estimators import make
    from sitl.replay import replay_to_npz, write_npz
    from sitl.run_estimator import body_samples

    path = str(fixtures_dir / BROAD_NPZ)
    whole = tmp_path / "whole.npz"
    write_npz(replay(load(path, reference=False), estimator, score=False), whole)
    rec = load(path, reference=False)
    streamed = tmp_path / "streamed.npz"
    est = make(estimator)
    if est.attitude_kernel is None:  # its kernel writes the angles: no second kernel (numba) for them
        est.fill_euler = lambda out: pytest.fail("fill_euler called though the kernel wrote the Euler angles")
    replay_to_npz(rec, estimator, {}, est, body_samples(rec), streamed, chunk_rows=500)
    with np.load(whole) as a, np.load(streamed) as b:
        assert a.files == b.files
        for name in a.files:
            assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name


def test_perfect_static_tilt_is_recovered_exactly_through_the_mounting(tmp_path, capsys):
    spec = "scenario:static?imu=ideal&roll_deg=25&pitch_deg=-40&yaw_deg=70&duration_s=2"
    rec = load(spec)
    res = replay(rec, "accmag")
    assert np.degrees(quat_angle(res.quat_wxyz, rec.ref_quat_wxyz)).max() < 1e-6
    np.testing.assert_allclose(np.degrees(res.euler_rpy_rad[-1]), [25.0, -40.0, 70.0], atol=1e-6)


def test_mounting_option_changes_the_body_frame_not_the_sensor_attitude(tmp_path, capsys):
    spec = "scenario:static?imu=ideal&roll_deg=10&pitch_deg=5&duration_s=2"
    default, flipped = tmp_path / "a.npz", tmp_path / "b.npz"
    assert run_cli(capsys, spec, "--estimator", "accmag", "-o", default)[0] == 0
    assert run_cli(capsys, spec, "--estimator", "accmag", "--mounting", "identity", "-o", flipped)[0] == 0
    with np.load(default) as a, np.load(flipped) as b:
        assert np.degrees(quat_angle(a["quat_wxyz"], b["quat_wxyz"])).max() < 1e-6
        np.testing.assert_allclose(np.degrees(a["euler_rpy_rad"][-1, :2]), [10.0, 5.0], atol=1e-6)
        # read as FRD, the z-up sensor is upside down: roll near ±180°
        assert abs(np.degrees(b["euler_rpy_rad"][-1, 0])) > 160.0
        np.testing.assert_array_equal(b["q_body_from_sensor"], [1.0, 0, 0, 0])


def test_replay_of_csv_and_mat_inputs(tmp_path, capsys, fixtures_dir):
    for name in ("csv/broad_07_excerpt.csv", "broad/07_excerpt.mat"):
        code, text, err = run_cli(capsys, fixtures_dir / name, "--estimator", "pcf", "-o", tmp_path / "o.npz",
                                  "--score")
        assert code == 0, err
        assert "error against" in text


def test_param_reaches_the_estimator(tmp_path, capsys, fixtures_dir):
    from estimators import make

    first = make("pcf").param_items()[0]
    res_default = replay(load(str(fixtures_dir / BROAD_NPZ)), "pcf")
    code, _, err = run_cli(capsys, fixtures_dir / BROAD_NPZ, "--estimator", "pcf",
                           "--param", f"{first.name}={(first.lo or 0) + 0.5 * (first.value - (first.lo or 0))}",
                           "-o", tmp_path / "p.npz")
    assert code == 0, err
    with np.load(tmp_path / "p.npz") as d:
        assert not np.allclose(d["quat_wxyz"], res_default.quat_wxyz)


def test_unknown_estimator_lists_the_valid_names(tmp_path, capsys, fixtures_dir):
    code, _, err = run_cli(capsys, fixtures_dir / BROAD_NPZ, "--estimator", "madgwick", "-o", tmp_path / "x.npz")
    assert code == 2
    assert "unknown estimator 'madgwick'" in err and all(n in err for n in NAMES)


def test_unknown_parameter_lists_the_valid_ones(tmp_path, capsys, fixtures_dir):
    from estimators import make

    code, _, err = run_cli(capsys, fixtures_dir / BROAD_NPZ, "--estimator", "pcf", "--param", "gain=3",
                           "-o", tmp_path / "x.npz")
    assert code == 2 and "gain" in err
    assert all(p.name in err for p in make("pcf").param_items())


def test_bad_param_syntax_and_missing_output_are_explained(capsys, fixtures_dir):
    code, _, err = run_cli(capsys, fixtures_dir / BROAD_NPZ, "--param", "oops")
    assert code == 2 and "KEY=VALUE" in err
    code, _, err = run_cli(capsys, fixtures_dir / BROAD_NPZ)
    assert code == 2 and "--output" in err


def test_list_scenarios(capsys):
    code, text, _ = run_cli(capsys, "--list-scenarios")
    assert code == 0 and "turntable-r20-v30" in text and "dual-axis" in text


@pytest.mark.shared
@pytest.mark.parametrize("estimator", NAMES)
def test_each_estimator_finishes_on_a_shared_broad_trial(shared_dir, tmp_path, capsys, estimator):
    trials = sorted((shared_dir / "data" / "broad").glob("*.npz"))
    trial = trials[list(NAMES).index(estimator) % len(trials)]  # a different trial for each estimator
    out = tmp_path / f"{estimator}.npz"
    code, text, err = run_cli(capsys, trial, "--estimator", estimator, "-o", out, "--score")
    assert code == 0, err
    with np.load(out) as d:
        assert np.isfinite(d["quat_wxyz"]).all() and np.isfinite(d["euler_rpy_rad"]).all()
        assert d["t_s"].shape[0] == load(str(trial)).t_s.shape[0]
    assert "error against optical motion capture" in text
