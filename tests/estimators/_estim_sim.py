"""Noiseless and noisy IMU samples of known motions, for the estimator tests (body FRD, earth NED)."""
from __future__ import annotations

import numpy as np

from estimators import rotations as R

G_NED = np.array([0.0, 0.0, 9.81])
# Earth field direction with a 60° inclination (down), any unit: µT.
MAG_NED = 50.0 * np.array([np.cos(np.radians(60.0)), 0.0, np.sin(np.radians(60.0))])


def imu_from_quats(q, dt, acc_ned=None, mag_ned=MAG_NED):
    """gyr, acc, mag (N, 3) of the orientation trajectory q (N, 4), NED from body.

    Sample k's gyro is the constant rate that takes q[k-1] to q[k] over dt (what the kernels integrate);
    sample 0's is that of sample 1. ``acc_ned`` (N, 3) is a linear acceleration in the earth frame.
    """
    q = np.asarray(q, float)
    n = len(q)
    gyr = np.zeros((n, 3))
    if n > 1:
        gyr[1:] = R.quat_log(R.quat_mul(R.quat_conj(q[:-1]), q[1:])) / dt
        gyr[0] = gyr[1]
    a = np.zeros((n, 3)) if acc_ned is None else np.asarray(acc_ned, float)
    qc = R.quat_conj(q)
    acc = R.quat_rotate(qc, a - G_NED)  # f = Rᵀ(a − g)
    mag = R.quat_rotate(qc, np.broadcast_to(mag_ned, (n, 3)))
    return gyr, acc, mag


def static_imu(q_true, n, seed=None, gyr_bias=(0.0, 0.0, 0.0), gyr_noise=0.0, acc_noise=0.0, mag_noise=0.0):
    """n samples of a sensor at rest in the orientation q_true, with optional white noise and gyro bias."""
    gyr, acc, mag = imu_from_quats(np.tile(q_true, (n, 1)), 0.01)
    rng = np.random.default_rng(seed)
    gyr = gyr + np.asarray(gyr_bias) + gyr_noise * rng.standard_normal((n, 3))
    acc = acc + acc_noise * rng.standard_normal((n, 3))
    mag = mag + mag_noise * rng.standard_normal((n, 3))
    return gyr, acc, mag


def tilt_error_rad(q_est, q_true):
    """Angle between the estimated and the true gravity direction in the body frame (heading-free)."""
    z = np.array([0.0, 0.0, 1.0])
    a = R.quat_rotate(R.quat_conj(q_est), z)
    b = R.quat_rotate(R.quat_conj(q_true), z)
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def wavy_motion(n, dt, seed=0, amp_rad=0.6):
    """A smooth random orientation trajectory (sum of sines per Euler angle), pitch within ±amp."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    rpy = np.zeros((n, 3))
    for k in range(3):
        for _ in range(3):
            f = rng.uniform(0.05, 0.8)
            rpy[:, k] += amp_rad / 3 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    rpy[:, 2] *= 3.0
    return R.euler_to_quat(rpy)
