"""Suh's two-step EKF (5.2)–(5.7): convergence, the observer (5.3) and the adaptive covariance (5.4)/(5.5)."""
from __future__ import annotations

import numpy as np
import pytest

from _estim_sim import imu_from_quats, static_imu, tilt_error_rad, wavy_motion
from estimators import rotations as R
from estimators.accmag import AccMag
from estimators.tsekf import TSEKF

Q_TRUE = R.euler_to_quat([0.3, -0.4, 2.0])


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
def test_converges_from_a_90_deg_initial_error(axis):
    n = 2000
    gyr, acc, mag = static_imu(Q_TRUE, n, seed=1, gyr_noise=0.005, acc_noise=0.05, mag_noise=0.5)
    est = TSEKF()
    est.set_attitude(R.quat_mul(Q_TRUE, R.quat_from_axis_angle(axis, np.pi / 2)))
    assert np.degrees(R.quat_angle(est.state[0:4], Q_TRUE)) == pytest.approx(90.0)
    err = np.degrees(R.quat_angle(est.batch(gyr, acc, mag, 0.01).quat_wxyz, Q_TRUE))
    t_settle = np.argmax(err < 2.0) * 0.01
    assert 0 < t_settle < 10.0
    assert np.max(err[-300:]) < 1.0


def test_follows_a_rotating_motion():
    q = wavy_motion(3000, 0.01, seed=3)
    gyr, acc, mag = imu_from_quats(q, 0.01)
    out = TSEKF().batch(gyr, acc, mag, 0.01)
    assert np.max(np.degrees(R.quat_angle(out.quat_wxyz, q))) < 0.5


def test_estimates_the_gyro_bias_across_the_vertical_and_holds_the_attitude():
    bias = np.array([0.02, -0.015, 0.01])
    gyr, acc, mag = static_imu(Q_TRUE, 6000, seed=2, gyr_bias=bias, gyr_noise=0.003, acc_noise=0.02)
    est = TSEKF()
    out = est.batch(gyr, acc, mag, 0.01)
    # gravity shows the bias across the vertical; the field corrects the heading only (never the bias), so the
    # part along the vertical is not learnt, and the heading correction holds the drift it causes
    down = R.quat_to_matrix(Q_TRUE).T @ np.array([0.0, 0.0, 1.0])
    err = np.array(est.diagnostics()["gyro_bias_rad_s"]) - bias
    assert np.linalg.norm(err - (err @ down) * down) < 2e-3
    # the unlearnt vertical bias leaves a steady heading lag (its rate times the heading correction's time
    # constant): measured 1.06° with heading_noise_rad 0.5 (0.37° at 0.1, a correction five times faster)
    assert np.degrees(R.quat_angle(out.quat_wxyz[-1], Q_TRUE)) < 1.5


def test_observer_flags_external_acceleration_and_the_covariance_adapts():
    n = 1400
    q = np.tile(Q_TRUE, (n, 1))
    a = np.zeros((n, 3))
    a[200:400, 0] = 3.0  # 3 m/s² for 2 s: |f|²/g² − 1 ≈ 0.09 … well above δ = 0.05 here
    gyr, acc, mag = imu_from_quats(q, 0.01, acc_ned=a)
    est = TSEKF(observer_threshold_g2=0.05)
    nominal = est.params.acc_noise_g ** 2
    est.batch(gyr[:300], acc[:300], mag[:300], 0.01)
    d = est.diagnostics()
    assert d["observer_disturbed"] is True
    assert d["external_acceleration"] == pytest.approx(3.0, abs=0.5)  # m/s², as the ACF reports it
    assert min(d["acc_variance_g2"]) >= nominal and max(d["acc_variance_g2"]) > 5 * nominal  # (5.4)
    est.batch(gyr[300:], acc[300:], mag[300:], 0.01)
    d = est.diagnostics()
    assert d["observer_disturbed"] is False
    assert np.allclose(d["acc_variance_g2"], nominal, rtol=0.05)  # (5.5): back to nominal


def test_sustained_acceleration_moves_the_tilt_less_than_the_raw_accelerometer():
    n = 600
    q = np.tile(Q_TRUE, (n, 1))
    a = np.zeros((n, 3))
    a[100:, 0] = 3.0
    gyr, acc, mag = imu_from_quats(q, 0.01, acc_ned=a)
    out = TSEKF(observer_threshold_g2=0.05).batch(gyr, acc, mag, 0.01)
    raw = AccMag().batch(gyr, acc, mag, 0.01)
    assert np.max(tilt_error_rad(out.quat_wxyz[100:300], q[100:300])) < 0.3 * np.max(
        tilt_error_rad(raw.quat_wxyz[100:300], q[100:300]))


def test_recovers_the_tilt_under_heavy_vibration():
    """A vibration motor (8 m/s², 0.5 rad/s at 17 and 31 Hz on every axis) from the first sample: the one-sample
    alignment is tens of degrees off, and the adaptive variance (5.4), bounded, still lets the accelerometer
    take it out (unbounded, r grew on the filter's own error and the tilt stayed 40–52° off for the minute)."""
    from _disturbances import errors_deg, vibration_imu

    q, gyr, acc, mag = vibration_imu(6000, 0.01, seed=1)
    total, tilt = errors_deg(TSEKF().batch(gyr, acc, mag, 0.01).quat_wxyz, q)
    assert np.mean(tilt[3000:]) < 3.0  # measured 1.1–2.3° per 5 s
    assert np.mean(total[3000:]) < 3.5  # the heading too (the field test's dip sees the early tilt): 1.8°


def test_the_field_moves_the_heading_only_and_the_heading_recovers_after_a_magnet():
    """A stationary magnet passed between 20 and 60 s (3 × the horizontal field, its size and direction
    changing as the sensor moves): the field test rejects it, so the heading stays within a few degrees during
    the pass (without the test, weight 1: it followed the magnet, 125° off); the tilt never moves (the heading update's
    gain is kept to the heading) and the heading is back within 2° 10 s after it."""
    from _disturbances import errors_deg, magnet_imu

    q, gyr, acc, mag, (start_s, stop_s) = magnet_imu(8000, 0.01, seed=2, strength=3.0)
    total, tilt = errors_deg(TSEKF().batch(gyr, acc, mag, 0.01).quat_wxyz, q)
    assert np.max(tilt) < 1.0  # measured 0.2°
    assert np.max(total[int(start_s / 0.01):int(stop_s / 0.01)]) < 12.0  # measured 9.4° (while it fades in)
    assert np.max(total[int((stop_s + 10.0) / 0.01):]) < 2.0  # measured 0.2°


def _noisy(gyr, acc, mag, seed):
    """MTi-class white noise and a gyro bias on an ideal IMU's signals."""
    rng = np.random.default_rng(seed)
    return (gyr + np.array([0.004, -0.003, 0.002]) + 0.003 * rng.standard_normal(gyr.shape),
            acc + 0.05 * rng.standard_normal(acc.shape), mag + 0.3 * rng.standard_normal(mag.shape))


def test_a_stationary_magnet_that_appears_and_stays_is_rejected_then_taken_as_the_new_field():
    """An earth-fixed field offset (0.6 × the Earth's field, 120° from north, a little downwards) fades in at
    5 s and stays while the sensor turns in place: its norm (+24 %) and dip (+3.5°) fail the field test, so
    the heading runs on the gyro (without the test, weight 1: it followed the new field within seconds, 69° off). Turning
    in place, a steady field is indistinguishable from a new Earth field: after ``mag_new_s`` (20 s) it is
    accepted and the heading settles where the new field points, which is the test's documented limit; the
    attitude is never lost (the tilt stays, the heading error is at most the field's own turn)."""
    from _disturbances import errors_deg
    from _estim_sim import MAG_NED, imu_from_quats, wavy_motion

    n, dt = 3500, 0.01
    t = np.arange(n) * dt
    q = wavy_motion(n, dt, seed=5)
    offset = 30.0 * np.array([np.cos(np.radians(120.0)), np.sin(np.radians(120.0)), 0.4])
    field = MAG_NED + np.clip(t - 5.0, 0.0, 1.0)[:, None] * offset
    gyr, acc, mag = _noisy(*imu_from_quats(q, dt, mag_ned=field), seed=5)
    turn_deg = np.degrees(np.arctan2(field[-1, 1], field[-1, 0]))  # the new field's azimuth: 68.9°
    est = TSEKF()
    total, tilt = errors_deg(est.batch(gyr, acc, mag, dt).quat_wxyz, q)
    assert np.max(tilt) < 1.0  # measured 0.2°
    assert np.max(total[600:2400]) < 8.0  # rejected, 6–24 s: measured 5.8° (from before it was flagged)
    assert np.max(total) < turn_deg + 3.0
    assert abs(np.mean(total[-300:]) - turn_deg) < 3.0  # the new field, accepted: measured 68.4°
    assert est.diagnostics()["mag_disturbed"] is False


def test_an_attached_magnet_is_rejected_and_the_heading_runs_on_the_gyro():
    """A hard-iron offset fixed in the sensor frame (0.6 × the field's norm) appears at 5 s: as the sensor
    turns, the measured norm and dip change with the orientation, the field test rejects it, and the heading
    holds on the gyro for the 30 s (without the test, weight 1: 32° off)."""
    from _disturbances import errors_deg
    from _estim_sim import imu_from_quats, wavy_motion

    n, dt = 3500, 0.01
    t = np.arange(n) * dt
    q = wavy_motion(n, dt, seed=6)
    gyr, acc, mag = imu_from_quats(q, dt)
    hard_iron = 30.0 * np.array([1.0, -0.5, 0.3]) / np.linalg.norm([1.0, -0.5, 0.3])
    mag = mag + np.clip(t - 5.0, 0.0, 1.0)[:, None] * hard_iron
    gyr, acc, mag = _noisy(gyr, acc, mag, seed=6)
    est = TSEKF()
    total, tilt = errors_deg(est.batch(gyr, acc, mag, dt).quat_wxyz, q)
    assert np.max(tilt) < 1.0  # measured 0.5°
    assert np.max(total) < 5.0  # measured 3.4°
    assert est.diagnostics()["mag_disturbed"] is True
