"""Mahony's passive complementary filter (5.1): convergence, bias, 6D, and robustness to translation."""
from __future__ import annotations

import numpy as np
import pytest

from _estim_sim import imu_from_quats, static_imu, tilt_error_rad, wavy_motion
from estimators import rotations as R
from estimators.pcf import PCF

Q_TRUE = R.euler_to_quat([0.3, -0.4, 2.0])


@pytest.mark.parametrize("axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
def test_converges_from_a_90_deg_initial_error(axis):
    n = 1500  # 15 s at 100 Hz
    gyr, acc, mag = static_imu(Q_TRUE, n, seed=1, gyr_noise=0.005, acc_noise=0.05, mag_noise=0.5)
    est = PCF()
    est.set_attitude(R.quat_mul(Q_TRUE, R.quat_from_axis_angle(axis, np.pi / 2)))
    err = np.degrees(R.quat_angle(est.batch(gyr, acc, mag, 0.01).quat_wxyz, Q_TRUE))
    assert err[0] > 85.0
    t_settle = np.argmax(err < 2.0) * 0.01
    assert 0 < t_settle < 6.0  # k_P = 1/s: a few time constants
    assert np.max(err[-300:]) < 1.0


def test_estimates_a_constant_gyro_bias():
    bias = np.array([0.02, -0.015, 0.01])
    gyr, acc, mag = static_imu(Q_TRUE, 12000, seed=2, gyr_bias=bias, gyr_noise=0.003)
    est = PCF(ki_1_s2=0.05)
    out = est.batch(gyr, acc, mag, 0.01)
    assert np.allclose(est.diagnostics()["gyro_bias_rad_s"], bias, atol=2e-3)
    assert np.allclose(out.rates_rad_s[-1], 0.0, atol=0.015)
    assert np.degrees(R.quat_angle(out.quat_wxyz[-1], Q_TRUE)) < 0.5


def test_follows_a_rotating_motion():
    q = wavy_motion(3000, 0.01, seed=3)
    gyr, acc, mag = imu_from_quats(q, 0.01)
    out = PCF().batch(gyr, acc, mag, 0.01)
    assert np.max(np.degrees(R.quat_angle(out.quat_wxyz, q))) < 1e-6


def test_6d_corrects_tilt_and_leaves_heading_to_the_gyro():
    gyr, acc, _ = static_imu(Q_TRUE, 1500, seed=4, acc_noise=0.05)
    est = PCF()
    wrong = R.quat_mul(R.quat_from_axis_angle([1, 0, 0], 0.5), Q_TRUE)  # tilt error 0.5 rad (earth x)
    est.set_attitude(wrong)
    out = est.batch(gyr, acc, None, 0.01)
    assert np.degrees(tilt_error_rad(out.quat_wxyz[-1], Q_TRUE)) < 1.0
    assert est.diagnostics()["mag_used"] is False


def test_first_field_after_a_6d_alignment_sets_the_heading():
    gyr, acc, mag = static_imu(Q_TRUE, 20)
    est = PCF()
    mag6 = mag.copy()
    mag6[:10] = np.nan
    out = est.batch(gyr, acc, mag6, 0.01)
    assert np.degrees(R.quat_angle(out.quat_wxyz[5], Q_TRUE)) > 10.0  # heading 0 while 6D
    assert np.degrees(R.quat_angle(out.quat_wxyz[-1], Q_TRUE)) < 1e-6


@pytest.mark.parametrize("name", ["pcf", "tsekf"])
def test_rail_shake_moves_the_tilt_less_than_the_raw_accelerometer(name):
    """The thesis's finding for Mahony's PCF and Suh's filter: good under translation (a 2.5 Hz, ±2 m/s² rail
    shake here)."""
    import estimators
    from estimators.accmag import AccMag
    n = 2000
    t = np.arange(n) * 0.01
    q = np.tile(Q_TRUE, (n, 1))
    a = np.zeros((n, 3))
    a[:, 0] = 2.0 * np.sin(2 * np.pi * 2.5 * t)
    gyr, acc, mag = imu_from_quats(q, 0.01, acc_ned=a)
    out = estimators.make(name).batch(gyr, acc, mag, 0.01)
    raw = AccMag().batch(gyr, acc, mag, 0.01)
    assert np.mean(tilt_error_rad(out.quat_wxyz, q)) < 0.2 * np.mean(tilt_error_rad(raw.quat_wxyz, q))


@pytest.mark.parametrize("name", ["pcf", "tsekf", "accmag", "gyro"])
def test_declination_offsets_the_heading(name):
    """A field whose magnetic north lies 0.3 rad east of true north, with declination_rad = 0.3: true heading."""
    import estimators
    decl = 0.3
    m_ned = R.quat_rotate(R.quat_from_axis_angle([0, 0, 1], decl), [np.cos(1.0), 0.0, np.sin(1.0)])
    q = np.tile(Q_TRUE, (300, 1))
    gyr, acc, mag = imu_from_quats(q, 0.01, mag_ned=m_ned)
    out = estimators.make(name, declination_rad=decl).batch(gyr, acc, mag, 0.01)
    assert np.degrees(R.quat_angle(out.quat_wxyz[-1], Q_TRUE)) < 0.05
    plain = estimators.make(name).batch(gyr, acc, mag, 0.01)
    yaw_diff = (out.euler_rpy_rad[-1, 2] - plain.euler_rpy_rad[-1, 2] + np.pi) % (2 * np.pi) - np.pi
    assert yaw_diff == pytest.approx(decl, abs=1e-3)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _expm_so3(v):
    """Rodrigues: exp([v]×)."""
    a = np.linalg.norm(v)
    if a < 1e-12:
        return np.eye(3) + _skew(v)
    k = _skew(v / a)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def reference_pcf(gyr, acc, mag, dt, r0, kp, ki, windup, bias_max):
    """(5.1) literally on rotation matrices: R̂ ← R̂ exp([Ω Δt]×), R̃ = R̂ᵀ R_y, ω_mes = vex(π_a(R̃)),
    R̂ ← R̂ exp([k_P Δt ω_mes]×), b̂ ← b̂ − k_I Δt ω_mes. R_y has rows north, east, down in body components."""
    rh, b = r0.copy(), np.zeros(3)
    out = []
    for k in range(len(gyr)):
        rh = rh @ _expm_so3((gyr[k] - b) * dt)
        g = -acc[k] / np.linalg.norm(acc[k])
        m = mag[k] / np.linalg.norm(mag[k])
        x = m - (m @ g) * g
        x /= np.linalg.norm(x)
        ry = np.vstack([x, np.cross(g, x), g])
        rt = rh.T @ ry
        pa = 0.5 * (rt - rt.T)
        w_mes = np.array([pa[2, 1], pa[0, 2], pa[1, 0]])
        rh = rh @ _expm_so3(min(kp * dt, 1.0) * w_mes)
        if np.linalg.norm(w_mes) < windup:
            b = np.clip(b - ki * dt * w_mes, -bias_max, bias_max)
        out.append(rh)
    return np.array(out)


def test_quaternion_kernel_matches_the_rotation_matrix_form_of_51():
    q = wavy_motion(1500, 0.01, seed=7)
    gyr, acc, mag = imu_from_quats(q, 0.01)
    rng = np.random.default_rng(8)
    gyr = gyr + 0.02 + 0.01 * rng.standard_normal(gyr.shape)
    acc = acc + 0.2 * rng.standard_normal(acc.shape)
    q0 = R.quat_mul(q[0], R.quat_from_axis_angle([1, 2, 3], 1.0))
    est = PCF(kp_1_s=2.0, ki_1_s2=0.3)
    est.set_attitude(q0)
    got = R.quat_to_matrix(est.batch(gyr[1:], acc[1:], mag[1:], 0.01).quat_wxyz)
    p = est.params
    want = reference_pcf(gyr[1:], acc[1:], mag[1:], 0.01, R.quat_to_matrix(q0), p.kp_1_s, p.ki_1_s2,
                         p.bias_windup_rad, p.gyro_bias_max_rad_s)
    assert np.max(np.abs(got - want)) < 1e-9


def test_without_an_accelerometer_the_field_still_corrects_the_heading():
    gyr, acc, mag = static_imu(Q_TRUE, 800)
    est = PCF()
    est.batch(gyr[:1], acc[:1], mag[:1], 0.01)
    est.set_attitude(R.quat_mul(R.quat_from_axis_angle([0, 0, 1], 0.5), Q_TRUE))  # heading off by 0.5 rad
    out = est.batch(gyr[1:], np.full_like(acc[1:], np.nan), mag[1:], 0.01)
    assert np.degrees(R.quat_angle(out.quat_wxyz[-1], Q_TRUE)) < 0.5
    assert est.diagnostics()["acc_used"] is False and est.diagnostics()["mag_used"] is True
