"""`acf-bridge evaluate thesis` on the rotary-table rows: the thesis's claims for the ACF (section 6.3–6.5).

The bounds are the thesis's own and are never widened. Where a claim does not hold in a configuration, the
test is a strict xfail whose reason gives the measured number, so that it turns red the day it starts to hold
(and the marker must go), and docs/results.md reports the same numbers.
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


@pytest.fixture(scope="module")
def thesis_run():
    """The thesis's conditions: 30 Hz, the identified MTi dynamics (3.1)–(3.3) in the simulated sensor, and the
    ACF designed for the thesis-mti preset (which adds the rig correction D_AG (6.1))."""
    return thesis.evaluate(["acf"], rows=ROTARY, rate_hz=30.0, sensor_models="thesis-mti", jobs=1)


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


@pytest.mark.xfail(strict=True, reason="measured 2026-12-14 18:50: -1.65 dB at 0.5 Hz about y (30 Hz, thesis-mti); "
                   "the preset also compensates D_AG (6.1), which the simulated sensor lacks; without D_AG in the "
                   "design: -0.85 dB")
def test_acf_amplitude_response_in_the_thesis_conditions(thesis_run):
    amps = _amplitudes(thesis_run)
    worst = max(amps.items(), key=lambda kv: abs(kv[1]))
    assert abs(worst[1]) <= 0.5, f"{worst[0]}: {worst[1]:+.2f} dB"


@pytest.mark.xfail(strict=True, reason="measured 2026-12-14 18:50: settling up to 1.87 s, steady-state error up to 0.51° "
                   "(30 Hz, thesis-mti; without D_AG in the design: 1.40 s, 0.38°)")
def test_acf_steps_in_the_thesis_conditions(thesis_run):
    for s in _steps(thesis_run):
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
                "cumulative_deg_s", "max_deg", "mean_deg", "std_deg"}
    assert {p.name for p in (tmp_path / "report").iterdir()} == {
        "thesis.md", "thesis_amplitude.png", "thesis_external_acceleration.png"}
