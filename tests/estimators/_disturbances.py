"""Synthetic disturbances for the robustness tests: a phone-like vibration and a stationary magnet."""
from __future__ import annotations

import numpy as np

from _estim_sim import MAG_NED, imu_from_quats, wavy_motion
from estimators import rotations as R


def vibration_imu(n, dt, seed=0, acc_amp_m_s2=8.0, gyr_amp_rad_s=0.5, freq_hz=(17.0, 31.0)):
    """Slow wavy motion under a vibration motor: sinusoidal specific force and rate at ``freq_hz`` on every
    axis (random phases and directions, amplitudes per axis), plus white sensor noise and a gyro bias."""
    rng = np.random.default_rng(seed)
    q = wavy_motion(n, dt, seed=seed, amp_rad=0.4)
    gyr, acc, mag = imu_from_quats(q, dt)
    t = np.arange(n) * dt
    for f in freq_hz:
        for k in range(3):
            ph = rng.uniform(0, 2 * np.pi, 2)
            acc[:, k] += acc_amp_m_s2 * np.sin(2 * np.pi * f * t + ph[0])
            gyr[:, k] += gyr_amp_rad_s * np.sin(2 * np.pi * f * t + ph[1])
    gyr += np.array([0.004, -0.003, 0.002]) + 0.003 * rng.standard_normal((n, 3))
    acc += 0.05 * rng.standard_normal((n, 3))
    mag += 0.3 * rng.standard_normal((n, 3))
    return q, gyr, acc, mag


def magnet_imu(n, dt, seed=0, start_s=20.0, stop_s=60.0, strength=1.5):
    """Wavy motion passing a stationary magnet between ``start_s`` and ``stop_s``: an earth-fixed field added to
    the Earth's that changes as the sensor moves near it (its size between 0.5 and 1.5 × ``strength`` × the
    horizontal field, its direction 120° ± 40° from north), fading in and out over 2 s."""
    rng = np.random.default_rng(seed)
    q = wavy_motion(n, dt, seed=seed)
    t = np.arange(n) * dt
    h = np.hypot(MAG_NED[0], MAG_NED[1])
    size = strength * h * (1.0 + 0.5 * np.sin(2 * np.pi * 0.13 * t))
    az = np.radians(120.0 + 40.0 * np.sin(2 * np.pi * 0.07 * t + 1.0))
    d = size[:, None] * np.stack([np.cos(az), np.sin(az), np.full(n, 0.3)], axis=1)
    fade = np.clip(np.minimum(t - start_s, stop_s - t) / 2.0, 0.0, 1.0)
    mag_ned = MAG_NED + fade[:, None] * d
    gyr, acc, mag = imu_from_quats(q, dt, mag_ned=mag_ned)
    gyr += np.array([0.004, -0.003, 0.002]) + 0.003 * rng.standard_normal((n, 3))
    acc += 0.05 * rng.standard_normal((n, 3))
    mag += 0.3 * rng.standard_normal((n, 3))
    return q, gyr, acc, mag, (start_s, stop_s)


def errors_deg(q_est, q_true):
    """Per-sample total and tilt error, degrees."""
    from _estim_sim import tilt_error_rad

    return np.degrees(R.quat_angle(q_est, q_true)), np.degrees(tilt_error_rad(q_est, q_true))
