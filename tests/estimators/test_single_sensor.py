"""Chapter 2: attitude from gravity and field, (2.5), (2.10), (2.11), and the (2.16) switch near ±90° pitch."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from _estim_sim import MAG_NED, imu_from_quats
from estimators import rotations as R
from estimators import single_sensor as S
from estimators.accmag import AccMag

ROLLS = np.radians(np.arange(-180.0, 180.0, 30.0) + 7.0)
YAWS = np.radians(np.arange(-180.0, 180.0, 45.0) + 3.0)
PITCHES = np.radians([-90.0, -89.9, -89.0, -85.0, -60.0, -30.0, 0.0, 30.0, 60.0, 79.0, 81.0, 85.0, 89.0, 89.9, 90.0])


def grid():
    rpy = np.array(list(itertools.product(ROLLS, PITCHES, YAWS)))
    q = R.euler_to_quat(rpy)
    _, acc, mag = imu_from_quats(q, 0.01)
    return rpy, q, acc, mag


def test_every_static_orientation_is_recovered_exactly():
    rpy, q, acc, mag = grid()
    est, branch = S.accmag_euler(acc, mag, gimbal_switch_deg=80.0)
    # The rotation is exact everywhere, ±90° included (where the Euler triple itself is not unique).
    assert np.max(R.quat_angle(R.euler_to_quat(est), q)) < 1e-9
    # Away from exactly ±90°, every angle is exact on its own.
    off = np.abs(np.abs(rpy[:, 1]) - np.pi / 2) > 1e-6
    d = est[off] - rpy[off]
    d = (d + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(d)) < 1e-9


def test_gimbal_switch_engages_only_inside_the_band_and_roll_stays_correct():
    rpy, q, acc, mag = grid()
    est, branch = S.accmag_euler(acc, mag, gimbal_switch_deg=80.0)
    inside = np.abs(rpy[:, 1]) >= np.radians(80.0)
    assert np.all(branch[inside] == 1) and np.all(branch[~inside] == 0)
    near = inside & (np.abs(np.abs(rpy[:, 1]) - np.pi / 2) > 1e-6)
    roll16 = S.roll_from_acc_and_mag(acc[near], mag[near])
    d = (roll16 - rpy[near, 0] + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(d)) < 1e-9


def test_switch_band_is_configurable():
    q = R.euler_to_quat([[0.4, np.radians(70.0), 1.0]])
    _, acc, mag = imu_from_quats(q, 0.01)
    assert S.accmag_euler(acc, mag, gimbal_switch_deg=80.0)[1][0] == 0
    assert S.accmag_euler(acc, mag, gimbal_switch_deg=65.0)[1][0] == 1


def test_216_uses_the_field_and_is_no_noisier_than_211_near_90_deg():
    """At 89.5° pitch with a noisy accelerometer and a clean field of known inclination, (2.16)'s roll rests
    partly on the field: its error is measurably lower than (2.11)'s (it cannot be much lower: near ±90° the
    roll angle is ill-conditioned whatever the sensors, see estimators._kernels)."""
    rng = np.random.default_rng(0)
    n = 2000
    q = R.euler_to_quat(np.tile([0.5, np.radians(89.5), 0.2], (n, 1)))
    _, acc, mag = imu_from_quats(q, 0.01)
    acc = acc + 0.02 * rng.standard_normal((n, 3))
    roll11 = S.roll_pitch_from_acc(acc)[:, 0]
    roll16 = S.roll_from_acc_and_mag(acc, mag, roll_ref_rad=0.5, inclination_rad=np.radians(60.0))

    def err(r):
        return np.sqrt(np.mean(((r - 0.5 + np.pi) % (2 * np.pi) - np.pi) ** 2))

    assert err(roll16) < 0.95 * err(roll11)


def test_field_inclination_is_estimated_from_the_samples():
    rpy, q, acc, mag = grid()
    assert S.field_inclination(acc, mag) == pytest.approx(np.radians(60.0), abs=1e-12)


def test_heading_ignores_inclination_and_adds_declination():
    q = R.euler_to_quat([[0.2, -0.3, 1.0]])
    for incl_deg in (0.0, 45.0, 75.0, -60.0):
        m_ned = [np.cos(np.radians(incl_deg)), 0.0, np.sin(np.radians(incl_deg))]
        _, acc, mag = imu_from_quats(q, 0.01, mag_ned=m_ned)
        rp = S.roll_pitch_from_acc(acc)
        assert S.heading_from_mag(mag, rp[:, 0], rp[:, 1])[0] == pytest.approx(1.0, abs=1e-12)
        # A magnetic north rotated 0.1 rad east reads 0.1 rad less; the declination puts it back.
        m_decl = R.quat_rotate(R.quat_from_axis_angle([0, 0, 1], 0.1), m_ned)
        _, acc, mag = imu_from_quats(q, 0.01, mag_ned=m_decl)
        assert S.heading_from_mag(mag, rp[:, 0], rp[:, 1], declination_rad=0.1)[0] == pytest.approx(1.0, abs=1e-12)


def test_gravity_angles_of_a_level_frd_sensor():
    assert np.allclose(S.roll_pitch_from_acc([0.0, 0.0, -9.81]), [0.0, 0.0])
    # nose up 30°: gravity has a negative x component in the body... f_x = +g sin θ
    f = np.array([9.81 * np.sin(0.5), 0.0, -9.81 * np.cos(0.5)])
    assert np.allclose(S.roll_pitch_from_acc(f), [0.0, 0.5])


def test_quaternion_form_equals_the_euler_form():
    rpy, q, acc, mag = grid()
    assert np.max(R.quat_angle(S.accmag_quat(acc, mag), q)) < 1e-9


def test_invalid_samples_give_nan_in_the_analysis_functions():
    out, _ = S.accmag_euler([[np.nan, 0, -9.8], [0, 0, 0], [0, 0, -9.8]], [[1, 0, 1], [1, 0, 1], [0, 0, 0]])
    assert np.all(np.isnan(out[0])) and np.all(np.isnan(out[1]))
    assert np.isfinite(out[2, :2]).all() and np.isnan(out[2, 2])


def test_accmag_estimator_follows_the_grid_and_reports_the_branch():
    rpy, q, acc, mag = grid()
    est = AccMag(gimbal_switch_deg=80.0)
    out = est.batch(np.zeros_like(acc), acc, mag, 0.01)
    assert np.max(R.quat_angle(out.quat_wxyz, q)) < 1e-9
    e = AccMag()
    e.update([0, 0, 0], acc[-1], mag[-1], 0.01)
    want = int(abs(rpy[-1, 1]) >= np.radians(80.0))
    assert e.diagnostics()["gimbal_branch"] == want


def test_accmag_estimator_sweeps_through_90_deg_pitch_without_a_roll_jump():
    """Pitch sweeps 0 → 90 → 0 (over the top, so roll flips by 180° at the top, as Euler angles must)
    at roll 0.3: the (2.16) branch follows the previous roll and the rotation stays exact throughout."""
    th = np.radians(np.concatenate([np.linspace(0, 89.99, 300), np.linspace(89.99, 0, 300)]))
    q = R.euler_to_quat(np.column_stack([np.full_like(th, 0.3), th, np.full_like(th, -2.0)]))
    _, acc, mag = imu_from_quats(q, 0.01, mag_ned=MAG_NED)
    out = AccMag().batch(np.zeros_like(acc), acc, mag, 0.01)
    assert np.max(R.quat_angle(out.quat_wxyz, q)) < 1e-8
    assert np.allclose(out.euler_rpy_rad[:, 0], 0.3, atol=1e-8)


def test_accmag_estimator_learns_the_inclination_below_the_switch_only():
    level = R.euler_to_quat(np.tile([0.1, 0.2, 0.3], (200, 1)))
    steep = R.euler_to_quat(np.tile([0.1, np.radians(85.0), 0.3], (200, 1)))
    _, acc, mag = imu_from_quats(np.vstack([level, steep]), 0.01)
    acc[200:] += np.array([0.0, 0.3, 0.0])  # a biased accelerometer while steep must not teach it
    est = AccMag(gimbal_switch_deg=80.0)
    est.batch(np.zeros_like(acc), acc, mag, 0.01)
    assert est.diagnostics()["field_inclination_rad"] == pytest.approx(np.radians(60.0), abs=1e-9)
    assert est.diagnostics()["gimbal_branch"] == 1
