"""`acf-bridge evaluate thesis` on the rotary-table rows: the thesis's claims for the ACF (section 6.3–6.5).

The bounds are the thesis's own and are never widened. They hold for ``acf`` in our standard experiment (100 Hz,
ideal dynamics) and in the thesis's conditions (thesis-mti and thesis-mti-rig, 30 and 100 Hz, MTi noise, the
thesis's corners); docs/results.md reports the same numbers from ``acf-bridge evaluate thesis``.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.evaluation import thesis

ROTARY = ["sine", "steps"]


@pytest.fixture(scope="module")
def default_run():
    """Our standard experiment: MTi noise and bias, ideal sensor dynamics, 100 Hz."""
    return thesis.evaluate(["acf"], rows=ROTARY, jobs=1)


THESIS_CONDITIONS = [(rate, models) for models in ("thesis-mti", "thesis-mti-rig") for rate in (30.0, 100.0)]


@pytest.fixture(scope="module", params=THESIS_CONDITIONS, ids=lambda c: f"{c[1]}-{c[0]:g}hz")
def thesis_run(request):
    """The thesis's conditions: the identified MTi dynamics (3.1)–(3.3) in the simulated sensor (thesis-mti-rig:
    and the rig residual 1/D_AG, which the design's D_AG (6.1) corrects), MTi noise and bias, the thesis's corners,
    at the thesis's 30 Hz and at 100 Hz; the ACF designed for the same models."""
    rate, models = request.param
    # every rotary row at the thesis's 30 Hz; at 100 Hz (to keep the suite fast) the pitch rows and 0.3 Hz dual
    rows = ["rotary"] if rate == 30.0 else ["sine-y", "dual-axis-0.3hz", "steps-y"]
    return thesis.evaluate(["acf"], rows=rows, rate_hz=rate, sensor_models=models, corners="thesis", jobs=1)


def _amplitudes(doc):
    return {k: r["results"]["acf"]["amplitude_db"] for k, r in doc["rows"].items() if r["kind"] == "sine"}


def _steps(doc):
    return [s for r in doc["rows"].values() if r["kind"] == "steps" for s in r["results"]["acf"]["steps"]]


def test_acf_amplitude_response_within_half_a_decibel(default_run):
    amps = _amplitudes(default_run)
    assert len(amps) == 2 * len(thesis.SINE_FREQS_HZ)
    worst = max(amps.items(), key=lambda kv: abs(kv[1]))
    assert abs(worst[1]) <= 0.5, f"{worst[0]}: {worst[1]:+.2f} dB"


def test_acf_steps_settle_within_a_second_and_half_a_degree(default_run):
    steps = _steps(default_run)
    assert len(steps) == 12 and {abs(round(s["step_deg"])) for s in steps} == {10, 20, 30}
    for s in steps:
        assert s["settling_s"] < 1.0, s
        assert abs(s["steady_state_deg"]) <= 0.5, s


def test_every_chapter_6_claim_holds_for_acf_in_the_thesis_conditions(thesis_run):
    items = thesis.claims(thesis_run)["acf"]
    assert len(items) == 5  # amplitude, dual pitch, dual roll SD, settling, steady state
    axes = 2 if thesis_run["meta"]["rate_hz"] == 30.0 else 1
    assert len([r for r in thesis_run["rows"].values() if r["kind"] == "sine"]) == axes * len(thesis.SINE_FREQS_HZ)
    failing = [f"{c['claim']}: measured {c['measured']:+.3f}" for c in items if not c["holds"]]
    assert not failing, failing


def test_acf_amplitude_response_in_the_thesis_conditions(thesis_run):
    amps = _amplitudes(thesis_run)
    worst = max(amps.items(), key=lambda kv: abs(kv[1]))
    assert abs(worst[1]) <= 0.5, f"{worst[0]}: {worst[1]:+.2f} dB"


def test_acf_steps_in_the_thesis_conditions(thesis_run):
    steps = _steps(thesis_run)
    assert len(steps) == (12 if thesis_run["meta"]["rate_hz"] == 30.0 else 6)
    for s in steps:
        assert s["settling_s"] < 1.0, s
        assert abs(s["steady_state_deg"]) <= 0.5, s


def test_amplitude_response_measures_a_known_gain_and_lag():
    t = np.arange(0.0, 20.0, 0.01)
    ref = 10.0 * np.sin(2 * np.pi * 0.5 * t)
    est = 10.0 * 10 ** (-1.0 / 20) * np.sin(2 * np.pi * 0.5 * t - np.radians(12.0)) + 0.3
    out = thesis.amplitude_response(t, est, ref, 0.5, start_s=2.0)
    assert out["amplitude_db"] == pytest.approx(-1.0, abs=1e-6)
    assert out["phase_deg"] == pytest.approx(-12.0, abs=1e-6)


def test_step_response_finds_settling_and_steady_state():
    t = np.arange(0.0, 10.0, 0.01)
    ref = np.where(t >= 2.0, 10.0, 0.0)
    # a first-order response (τ = 0.2 s) towards 9.9°: within 0.5° (5 %) of the 10° target once
    # 9.9·(1 − e^(−t/τ)) ≥ 9.5, i.e. after τ·ln(9.9/0.4) = 0.642 s; it stays 0.1° low
    est = np.where(t >= 2.0, 9.9 * (1 - np.exp(-(t - 2.0) / 0.2)), 0.0)
    steps = thesis.step_response(t, est, ref, {"rest_s": 2.0, "hold_s": 7.0})
    assert len(steps) == 1
    assert steps[0]["step_deg"] == pytest.approx(10.0)
    assert steps[0]["settling_s"] == pytest.approx(0.2 * math.log(9.9 / 0.4), abs=0.011)
    assert steps[0]["steady_state_deg"] == pytest.approx(-0.1, abs=1e-3)


def test_error_stats_follow_the_definitions():
    e = np.array([1.0, -2.0, 3.0])
    s = thesis.error_stats(e, np.array([0.1, 0.1, 0.1]))
    assert s == pytest.approx({"cumulative_deg_s": 0.6, "max_deg": 3.0, "mean_deg": 2.0 / 3.0,
                               "std_deg": float(np.std(e))})


def test_rows_cover_tables_6_3_to_6_16():
    rows = thesis.list_rows()
    ext = [r for r in rows if r.kind == "extacc"]
    assert len(ext) == 7 * 20
    numbers = sorted({n for r in ext for n in r.info["tables"]})
    assert numbers == list(range(3, 17))


def test_cli_writes_json_tables_and_plots(tmp_path, capsys):
    import json

    from bridge.cli import main

    out = tmp_path / "thesis.json"
    assert main(["evaluate", "thesis", "--estimators", "acf,pcf", "--rows", "sine-y-0.5hz,shake/010/90",
                 "--json", str(out), "--report", str(tmp_path / "report"), "--jobs", "1"]) == 0
    printed = capsys.readouterr().out
    assert "6.3 rotary table" in printed and "table 6.3:" in printed and "table 6.4:" in printed
    doc = json.loads(out.read_text())
    assert set(doc["rows"]) == {"sine-y-0.5hz", "shake/010/90"}
    assert doc["rows"]["shake/010/90"]["reference"]["gimbal_lock"] is True  # tilted 90° about y
    for est in ("acf", "pcf"):
        for angle in ("pitch", "roll"):
            assert set(doc["rows"]["shake/010/90"]["results"][est][angle]) == {
                "cumulative_deg_s", "max_deg", "mean_deg", "std_deg", "initial_deg", "mean_angle_deg"}
    assert {p.name for p in (tmp_path / "report").iterdir()} == {
        "thesis.md", "thesis_amplitude.png", "thesis_external_acceleration.png"}


def test_versus_counts_rows_where_the_acf_is_better_than_the_baseline():
    def row(acf, vqf, lock=False):
        m = lambda v: {"cumulative_deg_s": v, "max_deg": v, "mean_deg": -v, "std_deg": v}  # noqa: E731
        return {"kind": "extacc", "reference": {"gimbal_lock": lock},
                "results": {"acf": {"pitch": m(acf), "roll": m(acf)}, "vqf": {"pitch": m(vqf), "roll": m(vqf)}}}
    doc = {"estimators": ["acf", "vqf"], "rows": {"a": row(1.0, 2.0), "b": row(3.0, 2.0, lock=True)}}
    vs = thesis.versus(doc)
    # row a: pitch and roll, 4 metrics each, acf better in all; row b: pitch only (roll at gimbal lock), acf worse
    assert vs["all"] == [8, 12] and vs["per_metric"]["mean"] == [2, 3] and vs["holds"] is True


def test_printed_tables_carry_their_conditions_and_definitions():
    doc = {"estimators": ["acf"], "rows": {}, "meta": {"rate_hz": 100.0, "imu": "mti", "sensor_models": "ideal",
                                                        "corners": "defaults"}}
    text = thesis.format_tables(doc)
    assert "tests noise, bias and sample timing only" in text and "cumulative = Σ|e|·Δt" in text
    assert "VQF" in text and "40 s" in text
