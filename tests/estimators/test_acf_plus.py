"""acf-plus's mechanisms, each on the property a user would notice (issue 10): heading recovery, rest bias,
the quasi-inertial low-pass against translation, magnetic rejection, 6D mode, free acceleration, and the
diagnostics the daemon reads."""
from __future__ import annotations

import numpy as np
import pytest

from _disturbances import errors_deg, magnet_imu, vibration_imu
from _estim_sim import G_NED, imu_from_quats, static_imu, tilt_error_rad, wavy_motion
from estimators import rotations as R
from estimators.acf_plus import ACFPlus

Q_TRUE = R.euler_to_quat([0.2, -0.3, 1.0])
DT = 0.01


def _heading_error_deg(q_est, q_true):
    e = R.quat_mul(q_est, R.quat_conj(q_true))
    return np.degrees(2.0 * np.arctan2(np.abs(e[..., 3]), np.abs(e[..., 0])))


def test_heading_recovers_from_a_90_deg_error_within_10_s():
    gyr, acc, mag = static_imu(Q_TRUE, 3000, seed=4, gyr_noise=0.003, acc_noise=0.05, mag_noise=0.3)
    est = ACFPlus()
    est.batch(gyr[:1000], acc[:1000], mag[:1000], DT)          # 10 s: aligned, field reference learnt
    resets = est.diagnostics()["reset_counter"]
    est.set_attitude(R.quat_mul(R.quat_from_axis_angle([0, 0, 1], np.pi / 2), Q_TRUE))
    assert est.diagnostics()["reset_counter"] == resets + 1
    out = est.batch(gyr[1000:2000], acc[1000:2000], mag[1000:2000], DT)   # the next 10 s
    err = _heading_error_deg(out.quat_wxyz, Q_TRUE)
    assert err[0] > 85.0
    assert err[-1] < 5.0, f"heading error after 10 s: {err[-1]:.1f}°"
    assert np.max(np.degrees(tilt_error_rad(out.quat_wxyz, Q_TRUE))) < 1.0  # the field never tilts it


def test_learns_the_gyro_bias_at_rest_and_reports_its_uncertainty():
    bias = np.array([0.01, -0.006, 0.004])
    gyr, acc, mag = static_imu(Q_TRUE, 800, seed=2, gyr_bias=bias, gyr_noise=0.003, acc_noise=0.03)
    est = ACFPlus()
    sd0 = est.params.bias_sd_init_rad_s
    est.batch(gyr, acc, mag, DT)
    d = est.diagnostics()
    assert d["at_rest"] is True
    assert np.allclose(d["gyro_bias_rad_s"], bias, atol=np.radians(0.05))
    assert d["gyro_bias_sd_rad_s"] < 0.2 * sd0


def test_rest_detection_stays_off_in_motion():
    q = wavy_motion(1500, DT, seed=1)
    gyr, acc, mag = imu_from_quats(q, DT)
    est = ACFPlus()
    for i in range(0, 1500, 100):
        est.batch(gyr[i:i + 100], acc[i:i + 100], mag[i:i + 100], DT)
        assert est.diagnostics()["at_rest"] is False


def test_zero_mean_translation_does_not_tilt_the_estimate():
    n = 6000
    t = np.arange(n) * DT
    a_ned = np.zeros((n, 3))
    a_ned[:, 0] = 5.0 * np.sin(2 * np.pi * 0.5 * t)           # ±5 m/s² back and forth, half a g
    a_ned[:, 1] = 3.0 * np.sin(2 * np.pi * 0.8 * t + 1.0)
    gyr, acc, mag = imu_from_quats(np.tile(Q_TRUE, (n, 1)), DT, acc_ned=a_ned)
    out = ACFPlus().batch(gyr, acc, mag, DT)
    tilt = np.degrees(tilt_error_rad(out.quat_wxyz[2000:], Q_TRUE))  # after the one-sample alignment settled
    assert np.max(tilt) < 1.0, f"tilt error up to {np.max(tilt):.2f}°"


def test_free_acceleration_is_the_linear_acceleration_in_ned():
    n = 3000
    a_ned = np.zeros((n, 3))
    a_ned[2000:, :] = [1.5, -0.8, 0.5]
    gyr, acc, mag = imu_from_quats(np.tile(Q_TRUE, (n, 1)), DT, acc_ned=a_ned)
    est = ACFPlus()
    _, free = est.batch_free_acc(gyr, acc, mag, DT)
    assert free.shape == (n, 3)
    assert np.allclose(free[1000:2000], 0.0, atol=0.05)
    assert np.allclose(free[2001:2030], [1.5, -0.8, 0.5], atol=0.1)  # before the low-pass leans into it
    assert np.allclose(est.diagnostics()["free_acc_earth_m_s2"], free[-1])


def test_six_d_mode_follows_the_tilt_and_its_heading_variance_grows():
    q = wavy_motion(4000, DT, seed=6)
    gyr, acc, _ = imu_from_quats(q, DT)
    est = ACFPlus()
    out = est.batch(gyr[:2000], acc[:2000], None, DT)
    v1 = est.diagnostics()["attitude_var_rad2"]
    out2 = est.batch(gyr[2000:], acc[2000:], None, DT)
    v2 = est.diagnostics()["attitude_var_rad2"]
    tilt = np.degrees(tilt_error_rad(np.vstack([out.quat_wxyz, out2.quat_wxyz]), q))
    assert np.max(tilt) < 1.0
    assert v2[2] > v1[2] and v2[0] < 0.01 < v1[2]   # tilt corrected and bounded, heading on the gyro alone


def test_a_stationary_magnet_does_not_turn_the_heading_and_never_the_tilt():
    q, gyr, acc, mag, (t0, t1) = magnet_imu(9000, DT, seed=1)
    est = ACFPlus()
    flagged = []
    tot, tilt = [], []
    for i in range(0, 9000, 100):
        out = est.batch(gyr[i:i + 100], acc[i:i + 100], mag[i:i + 100], DT)
        flagged.append(est.diagnostics()["mag_disturbed"])
        a, b = errors_deg(out.quat_wxyz, q[i:i + 100])
        tot.append(a)
        tilt.append(b)
    tot, tilt = np.concatenate(tot), np.concatenate(tilt)
    during = slice(int((t0 + 3) / DT) // 100, int((t1 - 3) / DT) // 100)
    assert np.mean(flagged[during]) > 0.8
    assert np.max(tot) < 10.0          # without rejection the magnet turns the heading by ~90°
    assert np.max(tilt) < 1.5
    assert np.max(tot[-1500:]) < 2.0   # back on the Earth's field


def test_vibration_does_not_lose_the_attitude():
    q, gyr, acc, mag = vibration_imu(6000, DT, seed=1)
    out = ACFPlus().batch(gyr, acc, mag, DT)
    tot, tilt = errors_deg(out.quat_wxyz, q)
    assert np.max(tilt[2000:]) < 5.0
    assert np.max(tot[-1000:]) < 5.0


def test_diagnostics_carry_the_daemon_contract():
    gyr, acc, mag = static_imu(Q_TRUE, 300, seed=3, gyr_noise=0.003, acc_noise=0.03)
    est = ACFPlus()
    est.batch(gyr, acc, mag, DT)
    d = est.diagnostics()
    for key, kind in (("initialised", bool), ("observer_disturbed", bool), ("external_acceleration", float),
                      ("at_rest", bool), ("mag_disturbed", bool), ("gyro_bias_sd_rad_s", float),
                      ("reset_counter", int)):
        assert isinstance(d[key], kind), key
    assert len(d["gyro_bias_rad_s"]) == 3 and len(d["attitude_var_rad2"]) == 3
    assert len(d["free_acc_earth_m_s2"]) == 3
    before = d["reset_counter"]
    est.reset()
    assert est.diagnostics()["reset_counter"] == before + 1
    assert est.diagnostics()["initialised"] is False


def test_registered_and_parameters_within_the_mavlink_id_length():
    import estimators
    from bridge.daemon.parameters import param_ids

    assert "acf-plus" in estimators.NAMES
    est = estimators.make("acf-plus")
    ids = param_ids([p.name for p in est.param_items()])
    assert all(len(v) <= 16 for v in ids.values()) and len(set(ids.values())) == len(ids)


def test_time_stamp_rounding_keeps_the_filters_and_a_real_rate_change_rediscretises_them():
    # Δt = diff(t) wanders by ulps of t (estimators.acf_plus.DT_REL_TOL): the filters keep the coefficients of the
    # first interval (the attitude moves only by the stamps' own 1e-10 of the gyro's integration), while a rate
    # that really changes (here halved) is taken at its first sample.
    from estimators.acf_plus import COEF

    q = wavy_motion(3000, DT, seed=3)
    gyr, acc, mag = imu_from_quats(q, DT)
    t = 1e4 + np.arange(3000) * DT  # a late stretch of a long log: t's ulp is 1.8e-12 s
    dt_stamps = np.diff(t, prepend=t[0] - DT)
    assert np.ptp(dt_stamps) > 0.0
    exact = ACFPlus().batch(gyr, acc, mag, DT)
    est = ACFPlus()
    first = est.batch(gyr[:2], acc[:2], mag[:2], dt_stamps[:2])  # aligned, then discretised for dt_stamps[1]
    k_ref = est._coeffs[COEF.k_ref]
    est._coeffs[COEF.k_ref] = k_ref * (1.0 + 1e-15)  # a mark that a rediscretisation would overwrite
    rest = est.batch(gyr[2:], acc[2:], mag[2:], dt_stamps[2:])
    assert est._coeffs[COEF.k_ref] == k_ref * (1.0 + 1e-15)
    stamped = np.vstack([first.quat_wxyz, rest.quat_wxyz])
    assert np.max(np.abs(stamped - exact.quat_wxyz)) < 1e-10
    est = ACFPlus()
    est.batch(gyr[:1500], acc[:1500], mag[:1500], DT)
    est.batch(gyr[1500:], acc[1500:], mag[1500:], 2.0 * DT)
    assert est._coeffs[COEF.dt] == 2.0 * DT
