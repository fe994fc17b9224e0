"""`acf-bridge evaluate broad`: the benchmark's numbers per trial and group, repeatable on every runner."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from bridge.cli import main
from sitl.evaluation import broad, peers
from sitl.loaders import DEFAULT_RECORDING

TRIALS = ("07_undisturbed_fast_rotation_B", "33_disturbed_attached_magnet_2cm")
needs_vqf = pytest.mark.skipif(not peers.available("vqf"), reason="vqf absent: pip install 'acf-bridge[bench]'")


def _numbers(doc):
    for section in ("trials", "groups"):
        for row in doc[section].values():
            for est, metrics in row.items():
                for key in broad.METRICS:
                    yield section, est, key, metrics[key]


@pytest.fixture(scope="module")
def two_trials(shared_dir, tmp_path_factory):
    """The benchmark run twice on two shared trials: serially, then on two local processes."""
    out = tmp_path_factory.mktemp("broad")
    docs = []
    for jobs, name in (("1", "a.json"), ("2", "b.json")):
        code = main(["evaluate", "broad", "--data", str(shared_dir / "data" / "broad"), "--trials", ",".join(TRIALS),
                     "--estimators", "acf,vqf", "--json", str(out / name), "--jobs", jobs])
        assert code == 0
        docs.append(json.loads((out / name).read_text()))
    return docs


@pytest.mark.shared
@needs_vqf
def test_broad_numbers_are_sane_and_finite(two_trials):
    doc = two_trials[0]
    assert set(doc["trials"]) == set(TRIALS)
    for section, est, key, value in _numbers(doc):
        assert value is not None and math.isfinite(value), (section, est, key)
        # a frame mix-up (ENU/NED, sensor/body) shows as errors near 90-180°; a working filter stays far below
        assert 0.0 < value < 45.0, f"{section} {est} {key} = {value}"
    for row in doc["trials"].values():
        for m in row.values():
            # heading and inclination are parts of the total rotation: neither RMSE exceeds the total's
            assert m["heading_rmse_deg"] <= m["total_rmse_deg"] + 1e-9
            assert m["inclination_rmse_deg"] <= m["total_rmse_deg"] + 1e-9
    # VQF's published error on undisturbed BROAD trials is one to two degrees
    assert doc["trials"][TRIALS[0]]["vqf"]["total_rmse_deg"] < 3.0


@pytest.mark.shared
@needs_vqf
def test_broad_groups_are_means_of_their_trials(two_trials):
    doc = two_trials[0]
    assert {"all_trials", "undisturbed", "rotation", "fast", "no_breaks", "disturbed", "attached_magnet"} == set(doc["groups"])
    for est in ("acf", "vqf"):
        mean = np.mean([doc["trials"][t][est]["total_rmse_deg"] for t in TRIALS])
        assert doc["groups"]["all_trials"][est]["total_rmse_deg"] == pytest.approx(mean, rel=1e-12)
        assert doc["groups"]["attached_magnet"][est] == doc["trials"][TRIALS[1]][est]
    assert doc["params"]["vqf"]["tau_acc_s"] == 3.0


@pytest.mark.shared
@needs_vqf
def test_broad_gives_the_same_numbers_twice(two_trials):
    assert two_trials[0]["trials"] == two_trials[1]["trials"]
    assert two_trials[0]["groups"] == two_trials[1]["groups"]


@pytest.fixture(scope="module")
def excerpt_dir(tmp_path_factory):
    """The bundled 30 s BROAD excerpt as a one-trial data folder (no ../shared needed)."""
    d = tmp_path_factory.mktemp("excerpt")
    shutil.copy(DEFAULT_RECORDING, d / DEFAULT_RECORDING.name)
    return d


@needs_vqf
def test_grid_reports_the_common_set_with_the_lowest_mean_error(excerpt_dir):
    grid = {"vqf": {"tau_acc_s": [0.5, 3.0, 20.0]}}
    doc = broad.evaluate(excerpt_dir, ["vqf"], grid=grid, jobs=1)
    rows = doc["grid"]["vqf"]
    assert [r["params"]["tau_acc_s"] for r in rows] == [0.5, 3.0, 20.0]
    best = min(rows, key=lambda r: r["mean_total_rmse_deg"])
    assert doc["params"]["vqf"]["tau_acc_s"] == best["params"]["tau_acc_s"]
    # the reported trial numbers are the ones of that set, as a plain run with it gives
    plain = broad.evaluate(excerpt_dir, ["vqf"], grid={"vqf": {"tau_acc_s": best["params"]["tau_acc_s"]}}, jobs=1)
    assert doc["trials"] == plain["trials"]
    assert len({round(r["mean_total_rmse_deg"], 6) for r in rows}) == 3  # the parameter reaches the filter


def test_grid_file_in_toml(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text("[vqf]\ntau_acc_s = [1.0, 3.0]\ntau_mag_s = 9.0\n[acf]\n")
    grid = broad.load_grid(path)
    assert grid == {"vqf": {"tau_acc_s": [1.0, 3.0], "tau_mag_s": [9.0]}, "acf": {}}
    assert broad.grid_points(grid["vqf"]) == [(("tau_acc_s", 1.0), ("tau_mag_s", 9.0)),
                                              (("tau_acc_s", 3.0), ("tau_mag_s", 9.0))]


def test_groups_follow_broad_names_without_trials_json():
    assert broad.groups_of("13_undisturbed_slow_translation_with_breaks_A", None) == [
        "all_trials", "undisturbed", "translation", "slow", "with_breaks"]
    assert broad.groups_of("37_disturbed_office_A", None) == ["all_trials", "disturbed", "office_environment"]


def test_unknown_estimator_lists_the_names():
    with pytest.raises(ValueError, match="vqf-offline"):
        broad.parse_estimators("acf,vqff")


def test_a_failing_estimator_is_reported_not_fatal(excerpt_dir, monkeypatch):
    real = broad.run_estimator

    def flaky(recording, estimator, params=None):
        if estimator == "pcf":
            raise FloatingPointError("diverged")
        return real(recording, estimator, params)

    monkeypatch.setattr(broad, "run_estimator", flaky)
    doc = broad.evaluate(excerpt_dir, ["acf", "pcf"], jobs=1)
    (trial,) = doc["trials"]
    assert math.isfinite(doc["trials"][trial]["acf"]["total_rmse_deg"])
    assert math.isnan(doc["trials"][trial]["pcf"]["total_rmse_deg"])
    assert doc["meta"]["failures"] == [f"pcf {{}} on {trial}: FloatingPointError: diverged"]


def test_original_broad_layout_hdf5_and_mat_give_the_same_numbers(fixtures_dir, tmp_path):
    """BROAD as published: data_hdf5/ and data_mat/ folders, trials.json one level up."""
    name = "07_undisturbed_fast_rotation_B"
    (tmp_path / "trials.json").write_text(json.dumps({
        "groups": [{"name": "all_trials"}, {"name": "undisturbed"}, {"name": "fast"}],
        "trials": {name: {"groups": ["all_trials", "undisturbed", "fast"]}},
    }))
    docs = []
    for folder, suffix in (("data_hdf5", ".hdf5"), ("data_mat", ".mat")):
        (tmp_path / folder).mkdir()
        shutil.copy(fixtures_dir / "broad" / f"07_excerpt{suffix}", tmp_path / folder / f"{name}{suffix}")
        docs.append(broad.evaluate(tmp_path / folder, ["acf"], jobs=1))
    assert list(docs[0]["trials"]) == [name]
    assert list(docs[0]["groups"]) == ["all_trials", "undisturbed", "fast"]
    assert docs[0]["trials"] == docs[1]["trials"]
    assert math.isfinite(docs[0]["trials"][name]["acf"]["total_rmse_deg"])
