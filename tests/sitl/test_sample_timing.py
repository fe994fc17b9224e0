"""Sample timing (docs/architecture.md): gyro samples are the mean rate over (t_{k−1}, t_k], accelerometer and
magnetometer samples the instant t_k, and every estimator's output at sample k is the attitude at t_k: no
estimator leads or lags the truth on a fast sine (issue 9: the instantaneous gyro samples made a +3.6° lead
at 2 Hz)."""
from __future__ import annotations

import numpy as np
import pytest

import estimators
from sitl.loaders import load


def _phase_deg(t, est, ref, f):
    w = 2 * np.pi * f
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    ce, *_ = np.linalg.lstsq(basis, est, rcond=None)
    cr, *_ = np.linalg.lstsq(basis, ref, rcond=None)
    return float(np.degrees(np.angle(complex(ce[0], ce[1]) / complex(cr[0], cr[1]))))


@pytest.fixture(scope="module")
def sine_2hz():
    return load("scenario:sine?imu=ideal&axis=y&freq_hz=2&amp_deg=10&duration_s=12&rate_hz=100&mounting=identity")


@pytest.mark.parametrize("name", estimators.NAMES)
def test_no_estimator_leads_or_lags_the_truth_at_2_hz(sine_2hz, name):
    rec = sine_2hz
    out = estimators.make(name).batch(rec.gyr_rad_s, rec.acc_m_s2, rec.mag, np.diff(rec.t_s, prepend=0.0))
    from estimators.rotations import quat_to_euler

    late = rec.t_s > 6.0
    ref = quat_to_euler(rec.ref_quat_wxyz)[late, 1]
    assert abs(_phase_deg(rec.t_s[late], out.euler_rpy_rad[late, 1], ref, 2.0)) < 0.1
