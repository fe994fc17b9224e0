"""sitl.harness.report: the pictures and the table say what happened (issue 13), on a real chain's series."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from estimators import rotations as rot
from sitl.harness import report
from sitl.loaders import load


def test_a_roll_through_180_degrees_breaks_the_line_instead_of_striking_the_axis():
    t = np.linspace(0.0, 2.0, 201)
    roll_deg = np.degrees(np.angle(np.exp(1j * np.radians(170.0 + 20.0 * t))))  # 170° → 210° = −150°, wrapped
    t_plot, a_plot = report.plot_angles_deg(t, roll_deg)
    assert np.isnan(a_plot).sum() == 1  # one break, at the wrap
    finite = np.isfinite(a_plot)
    segments = np.split(a_plot, np.flatnonzero(~finite))
    assert all(np.all(np.abs(np.diff(seg[np.isfinite(seg)])) < 1.0) for seg in segments)
    assert np.array_equal(t_plot[finite], t)  # no sample lost, none moved


def test_the_identity_sent_before_alignment_is_not_an_estimate():
    q = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [0.7391308, -0.0011719, 0.0059123, 0.6735349]])
    assert report.initialised_from(q) == 2
    assert report.initialised_from(q[2:]) == 0


def _comparison(events, window=8565, startup=6, lost=0):
    th = {}
    return SimpleNamespace(
        attitude_error_deg={"rmse": {"roll_pitch": 1.5, "heading": 1.5}, "max": {"roll_pitch": 2.4, "heading": 3.2}},
        details={"events": events, "window_samples": window, "startup_samples": startup, "thresholds": th},
        messages={"ATTITUDE_QUATERNION": 1500}, rate_hz=50.0, latency_ms={"p50": 0.3, "p99": 0.5},
        lost_samples=lost, passed=True, failures=[],
    )


def test_lost_samples_are_told_against_the_recording_and_end_of_stream_is_not_a_fault():
    after = "+15.10 s  daemon: MTi: no sample for 1.0 s" + report.AFTER_END
    text = report.replay_table("x", _comparison(["+0.06 s  daemon: MTi connected", after]), speed=2, rate_hz=50,
                               samples=8571)
    lost_line = next(line for line in text.splitlines() if "lost samples" in line)
    assert "0 of 8571" in lost_line
    assert "start-up samples" in text and " 6 " in text
    events, _, rest = text.partition("  after the end of the recording (expected, not faults)")
    assert "no sample for 1.0 s" not in events and "no sample for 1.0 s" in rest
    assert "MTi connected" in events


def test_replay_plots_of_a_recorded_series_are_written(tmp_path):
    """A series shaped as the chain delivers it (the bundled recording's reference as the estimate, its first
    message the pre-alignment identity): both PNGs are written and readable."""
    rec = load("default").slice(0, 14.0)
    idx = np.arange(0, len(rec), 6)
    ref_body = rot.quat_mul(rec.ref_quat_wxyz[idx], rot.quat_conj(rec.q_body_from_sensor))
    q_est = ref_body.copy()
    q_est[0] = [1.0, 0, 0, 0]
    t = rec.t_s[idx]
    use = np.isfinite(ref_body).all(axis=1) & (t > 2.0)
    series = {"msg_t_s": t, "q_est": q_est, "ref_body": ref_body, "use": use,
              "incl_err_deg": np.zeros(use.sum()), "head_err_deg": np.zeros(use.sum()), "heading_offset_deg": 0.0}
    paths = report.replay_plots(tmp_path, rec.name, SimpleNamespace(series=series))
    assert [p.name for p in paths] == ["attitude.png", "error.png"]
    import matplotlib.image

    for p in paths:
        assert matplotlib.image.imread(p).shape[0] > 300
