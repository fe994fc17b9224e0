"""``cf``, the compensated complementary filter alone (the Euler chain of chapter 4): exact static attitudes,
the ±90° switch, unwrapped yaw and roll through the seam, tracking, 6D, and the chain's flat response."""
from __future__ import annotations

import numpy as np
import pytest

from estimators import rotations as R
from estimators.cf import CF

from test_acf import MAG_NED, angle_deg, simulate, smooth_motion  # the shared motion simulator


def _static(rpy, n=200, dt=0.01):
    q = np.tile(R.euler_to_quat(np.asarray(rpy, dtype=float)), (n, 1))
    return q, simulate(q, dt)


@pytest.mark.parametrize("roll_deg", [-170, -90, -30, 0, 45, 120, 179])
@pytest.mark.parametrize("pitch_deg", [-75, -20, 0, 35, 70])
def test_static_attitudes_are_exact(roll_deg, pitch_deg):
    """Noiseless and still, the chain starts at steady state and stays on the accelerometer/magnetometer angles."""
    q, (gyr, acc, mag) = _static(np.radians([roll_deg, pitch_deg, 100.0]))
    out = CF().batch(gyr, acc, mag, 0.01)
    assert np.max(R.quat_angle(out.quat_wxyz, q)) < 1e-9


@pytest.mark.parametrize("pitch_deg", [85.0, -88.0, 89.9])
def test_switch_to_2_16_near_90_degrees_keeps_roll(pitch_deg):
    q, (gyr, acc, mag) = _static(np.radians([30.0, pitch_deg, 40.0]))
    est = CF()
    out = est.batch(gyr, acc, mag, 0.01)
    assert est.diagnostics()["gimbal_branch"] == (1 if pitch_deg > 0 else -1)
    assert np.max(angle_deg(out.quat_wxyz, q)) < 1e-4


def test_yaw_and_roll_are_filtered_unwrapped_across_the_seam():
    """A steady turn through ±180° of yaw and a roll through ±180°: no jump, the estimate follows."""
    dt = 0.01
    n = 3000
    t = np.arange(n) * dt
    rpy = np.stack([np.pi - 0.2 + 0.4 * t / t[-1], 0.1 * np.sin(t), np.pi - 1.0 + 0.8 * t], axis=1)
    q = R.euler_to_quat(rpy)
    gyr, acc, mag = simulate(q, dt)
    out = CF().batch(gyr, acc, mag, dt)
    assert np.max(angle_deg(out.quat_wxyz, q)) < 0.5


def test_tracks_a_smooth_motion_with_a_gyro_bias():
    """G_H's double zero at s = 0 rejects the ramp a constant bias puts into the integrated angle."""
    dt = 0.01
    q = smooth_motion(6000, dt, pitch_amp=0.4, roll_amp=0.4)
    gyr, acc, mag = simulate(q, dt, gyro_bias=(0.01, -0.008, 0.005), gyro_noise=0.002, acc_noise=0.02)
    out = CF().batch(gyr, acc, mag, dt)
    assert np.sqrt(np.mean(angle_deg(out.quat_wxyz[2000:], q[2000:]) ** 2)) < 1.0


def test_six_d_heading_from_the_gyro():
    dt = 0.01
    q = smooth_motion(2000, dt, yaw_rate=0.2)
    gyr, acc, mag = simulate(q, dt)
    out = CF().batch(gyr, acc, None, dt)
    yaw_change_true = np.unwrap(R.quat_to_euler(q)[:, 2])
    yaw_change_est = np.unwrap(out.euler_rpy_rad[:, 2])
    drift = (yaw_change_est - yaw_change_est[0]) - (yaw_change_true - yaw_change_true[0])
    assert np.max(np.abs(np.degrees(drift))) < 0.5


def test_sinusoid_passes_at_0_db():
    """The compensated chain is flat: a ±10° roll sine at 0.5 Hz (Fig. 6.x's single-axis test) keeps its amplitude
    within ±0.5 dB."""
    dt = 0.01
    t = np.arange(6000) * dt
    roll = np.radians(10.0) * np.sin(2 * np.pi * 0.5 * t)
    q = R.euler_to_quat(np.stack([roll, 0 * t, 0 * t + 0.3], 1))
    gyr, acc, mag = simulate(q, dt)
    out = CF().batch(gyr, acc, mag, dt)
    est = out.euler_rpy_rad[3000:, 0]
    ratio = np.ptp(est) / np.ptp(roll[3000:])
    assert abs(20 * np.log10(ratio)) < 0.5
    assert MAG_NED[1] == 0.0
