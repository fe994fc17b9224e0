"""Degenerate input never yields NaN or infinity and never poisons the state (every estimator)."""
from __future__ import annotations

import numpy as np
import pytest

import estimators
from _estim_sim import static_imu
from estimators import rotations as R

Q_TRUE = R.euler_to_quat([0.4, -0.3, 1.2])
NAN3 = np.full(3, np.nan)
BAD_VECTORS = [NAN3, np.zeros(3), np.array([np.inf, 0.0, 0.0]), np.array([1e300, 1e300, 1e300]),
               np.array([np.nan, 1.0, 1.0]), np.array([1e-300, 0.0, 0.0])]
BAD_DT = [0.0, -0.01, np.nan, np.inf, -np.inf]


def degenerate_stream(seed=0):
    """A static sensor whose middle third is a catalogue of every bad sample, then good samples again."""
    gyr, acc, mag = static_imu(Q_TRUE, 900, seed=seed, gyr_noise=0.002, acc_noise=0.02, mag_noise=0.2)
    dt = np.full(900, 0.01)
    rng = np.random.default_rng(seed)
    k = 300
    for g in BAD_VECTORS + [None]:
        for a in BAD_VECTORS + [None]:
            for m in BAD_VECTORS[:3] + [None]:
                if g is not None:
                    gyr[k] = g
                if a is not None:
                    acc[k] = a
                if m is not None:
                    mag[k] = m
                dt[k] = BAD_DT[rng.integers(len(BAD_DT))] if rng.random() < 0.5 else 0.01
                k += 1
    assert k < 600
    return gyr, acc, mag, dt


@pytest.mark.parametrize("name", estimators.NAMES)
def test_no_nan_or_inf_under_degenerate_input_and_recovery(name):
    gyr, acc, mag, dt = degenerate_stream()
    s = estimators.make(name).batch(gyr, acc, mag, dt)
    for a in (s.quat_wxyz, s.euler_rpy_rad, s.rates_rad_s):
        assert np.all(np.isfinite(a))
    assert np.allclose(np.linalg.norm(s.quat_wxyz, axis=1), 1.0, atol=1e-9)
    if name != "gyro":  # gyro integration has nothing to recover with; it only must stay finite
        assert np.degrees(R.quat_angle(s.quat_wxyz[-1], Q_TRUE)) < 3.0


@pytest.mark.parametrize("name", estimators.NAMES)
def test_bad_samples_before_the_first_good_one_output_finite_values(name):
    est = estimators.make(name)
    for g, a, m, dt in [(NAN3, NAN3, NAN3, np.nan), (np.zeros(3), np.zeros(3), np.zeros(3), 0.0),
                        (np.ones(3), NAN3, np.ones(3), 0.01)]:
        att = est.update(g, a, m, dt)
        assert np.all(np.isfinite(att.quat_wxyz)) and np.all(np.isfinite(att.euler_rpy_rad))
        assert np.all(np.isfinite(att.rates_rad_s))
    assert est.diagnostics()["initialised"] is False
    gyr, acc, mag = static_imu(Q_TRUE, 1)
    est.update(gyr[0], acc[0], mag[0], 0.01)
    assert est.diagnostics()["initialised"] is True


@pytest.mark.parametrize("name", ["pcf", "tsekf", "accmag", "gyro"])
def test_a_wholly_bad_sample_leaves_the_attitude_unchanged(name):
    gyr, acc, mag = static_imu(Q_TRUE, 50, seed=1, gyr_noise=0.01, acc_noise=0.1)
    est = estimators.make(name)
    est.batch(gyr, acc, mag, 0.01)
    q = est.state[0:4]
    est.update(NAN3, NAN3, NAN3, np.nan)
    est.update(NAN3, np.zeros(3), np.zeros(3), -1.0)
    assert np.array_equal(est.state[0:4], q)


@pytest.mark.parametrize("name", estimators.NAMES)
def test_all_nan_magnetometer_runs_6d(name):
    gyr, acc, _ = static_imu(Q_TRUE, 300, seed=2, gyr_noise=0.002, acc_noise=0.02)
    s = estimators.make(name).batch(gyr, acc, None, 0.01)
    assert np.all(np.isfinite(s.quat_wxyz))
    z = np.array([0.0, 0.0, 1.0])
    tilt = np.arccos(np.clip(np.sum(R.quat_rotate(R.quat_conj(s.quat_wxyz[-1]), z)
                                    * R.quat_rotate(R.quat_conj(Q_TRUE), z)), -1, 1))
    assert np.degrees(tilt) < 2.0


@pytest.mark.parametrize("name", estimators.NAMES)
def test_a_long_gap_does_not_blow_up(name):
    gyr, acc, mag = static_imu(Q_TRUE, 200, seed=3)
    dt = np.full(200, 0.01)
    dt[100] = 1e6  # a clock jump
    s = estimators.make(name).batch(gyr, acc, mag, dt)
    assert np.all(np.isfinite(s.quat_wxyz)) and np.all(np.isfinite(s.rates_rad_s))
