"""(2.17) corrected and (2.18): gyro integration, and the gyro-only estimator."""
from __future__ import annotations

import numpy as np
import pytest

from _estim_sim import imu_from_quats
from estimators import kinematics as KI
from estimators import rotations as R
from estimators.gyro import Gyro


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_rate_about_one_axis_integrates_to_the_right_angle(axis):
    w = np.zeros(3)
    w[axis] = 0.5  # rad/s for 2 s: 1 rad
    gyr = np.tile(w, (200, 1))
    eul = KI.integrate_euler(gyr, 0.01)
    assert eul[-1, axis] == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(np.delete(eul[-1], axis), 0.0, atol=1e-12)
    q = KI.integrate_quat(gyr, 0.01)
    assert R.quat_angle(q[-1], R.quat_exp(w * 2.0)) < 1e-12


def test_constant_body_rate_about_any_axis_quaternion_is_exact():
    w = np.array([0.3, -0.7, 1.1])
    q0 = R.euler_to_quat([0.2, 0.1, -0.5])
    q = KI.integrate_quat(np.tile(w, (500, 1)), 0.01, q0)
    truth = R.quat_mul(q0, R.quat_exp(np.outer(np.arange(1, 501) * 0.01, w)))
    assert np.max(R.quat_angle(q, truth)) < 1e-11


def test_218_converges_to_the_exact_rotation_at_first_order():
    """(2.18) is forward Euler: the error of a 3-axis constant-rate rotation halves with dt."""
    w = np.array([0.3, -0.4, 0.6])
    q0 = R.euler_to_quat([0.2, 0.1, -0.5])
    errs = []
    for dt in (0.01, 0.005):
        n = int(round(2.0 / dt))
        eul = KI.integrate_euler(np.tile(w, (n, 1)), dt, R.quat_to_euler(q0))
        truth = R.quat_mul(q0, R.quat_exp(w * 2.0))
        errs.append(float(R.quat_angle(R.euler_to_quat(eul[-1]), truth)))
    assert errs[0] < 0.01
    assert errs[1] == pytest.approx(errs[0] / 2, rel=0.1)


def test_217_corrected_matches_the_derivative_of_a_true_motion():
    """Euler-angle rates of a real motion equal (2.17) as corrected; the printed form (roll and pitch rows
    exchanged) does not."""
    dt = 1e-5
    rng = np.random.default_rng(0)
    for _ in range(20):
        e0 = rng.uniform([-3, -1.2, -3], [3, 1.2, 3])
        w = rng.normal(size=3)
        q0 = R.euler_to_quat(e0)
        e1 = R.quat_to_euler(R.quat_mul(q0, R.quat_exp(w * dt)))
        num = ((e1 - e0 + np.pi) % (2 * np.pi) - np.pi) / dt
        assert np.allclose(KI.euler_rates(w, e0), num, atol=1e-4)
        p, q, r = w
        phi, th = e0[0], e0[1]
        printed = np.array([q * np.cos(th) - r * np.sin(th), p + np.tan(phi) * (q * np.sin(th) + r * np.cos(th)),
                            (q * np.sin(th) + r * np.cos(th)) / np.cos(phi)])
        assert not np.allclose(printed, num, atol=1e-2)


def test_217_is_bounded_at_90_deg_pitch():
    rates = KI.euler_rates([0.0, 0.0, 1.0], [0.3, np.pi / 2, 0.0], cos_pitch_min=1e-3)
    assert np.all(np.isfinite(rates)) and np.max(np.abs(rates)) <= 1.0 / 1e-3 + 1


def test_integration_skips_bad_samples():
    gyr = np.tile([0.5, 0.0, 0.0], (10, 1))
    gyr[3] = np.nan
    dt = np.full(10, 0.1)
    dt[5] = -1.0
    eul = KI.integrate_euler(gyr, dt)
    assert eul[-1, 0] == pytest.approx(0.4, abs=1e-12)
    q = KI.integrate_quat(gyr, dt)
    assert R.quat_angle(q[-1], R.quat_exp([0.4, 0, 0])) < 1e-12


@pytest.mark.parametrize("euler", [False, True])
def test_gyro_estimator_aligns_then_integrates(euler):
    n = 400
    w = np.array([0.2, -0.3, 0.5])
    q0 = R.euler_to_quat([0.3, -0.2, 1.0])
    truth = R.quat_mul(q0, R.quat_exp(np.outer(np.arange(n) * 0.01, w)))
    gyr, acc, mag = imu_from_quats(truth, 0.01)
    out = Gyro(euler_kinematics=euler).batch(gyr, acc, mag, 0.01)
    err = R.quat_angle(out.quat_wxyz, truth)
    assert err[0] < 1e-12
    assert np.max(err) < (1e-10 if not euler else 2e-2)  # (2.18): first-order error
