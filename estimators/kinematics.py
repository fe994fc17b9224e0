"""Gyro integration (thesis (2.17), (2.18)), vectorised over samples.

(2.17), corrected (the printed matrix swaps the roles of roll and pitch), maps body rates ``p, q, r`` to
ZYX Euler-angle rates:

    φ̇ = p + tanθ (q sinφ + r cosφ),   θ̇ = q cosφ − r sinφ,   ψ̇ = (q sinφ + r cosφ) / cosθ,

singular at θ = ±90°, where ``cosθ`` is floored (``cos_pitch_min``) to bound tanθ and 1/cosθ. (2.18)
integrates it by forward Euler, ``x_{k+1} = x_k + ẋ(x_k) ΔT``; its error is first order in ΔT.

``integrate_quat`` is the singularity-free alternative used by the estimators: ``q_{k+1} = q_k ⊗ Exp(ω ΔT)``,
exact for a body rate constant over each interval.
"""
from __future__ import annotations

import numpy as np

from . import _kernels as K
from ._kernels import kernel

__all__ = ["euler_rates", "integrate_euler", "integrate_quat"]


@kernel
def _rates(gyr, rpy, cmin, out):
    for i in range(gyr.shape[0]):
        a, b, c = K.euler_rates(gyr[i, 0], gyr[i, 1], gyr[i, 2], rpy[i, 0], rpy[i, 1], cmin)
        out[i, 0] = a
        out[i, 1] = b
        out[i, 2] = c


@kernel
def _int_euler(gyr, dt, rpy0, cmin, out):
    r, p, y = rpy0[0], rpy0[1], rpy0[2]
    for i in range(gyr.shape[0]):
        if K.gyro_ok(gyr[i], dt[i]):
            r, p, y = K.euler_step(r, p, y, gyr[i, 0], gyr[i, 1], gyr[i, 2], dt[i], cmin)  # (2.18)
        out[i, 0] = r
        out[i, 1] = p
        out[i, 2] = y


@kernel
def _int_quat(gyr, dt, q0, out):
    q = (q0[0], q0[1], q0[2], q0[3])
    for i in range(gyr.shape[0]):
        if K.gyro_ok(gyr[i], dt[i]):
            q = K.quat_integrate(q, gyr[i], dt[i])
        for j in range(4):
            out[i, j] = q[j]


def _prep(gyr_rad_s, dt_s):
    g = np.ascontiguousarray(gyr_rad_s, dtype=np.float64)
    if g.ndim != 2 or g.shape[1] != 3:
        raise ValueError(f"gyr_rad_s must be (N, 3), got {g.shape}")
    dt = np.asarray(dt_s, dtype=np.float64)
    dt = np.full(g.shape[0], float(dt)) if dt.ndim == 0 else np.ascontiguousarray(dt)
    if dt.shape != (g.shape[0],):
        raise ValueError(f"dt_s must be a float or (N,), got {dt.shape}")
    return g, dt


def euler_rates(gyr_rad_s, euler_rpy_rad, cos_pitch_min: float = 1e-3) -> np.ndarray:
    """(2.17) corrected: Euler-angle rates (N, 3) in rad/s from body rates and the current angles."""
    g = np.ascontiguousarray(gyr_rad_s, dtype=np.float64).reshape(-1, 3)
    e = np.ascontiguousarray(np.broadcast_to(np.asarray(euler_rpy_rad, np.float64), g.shape))
    out = np.empty_like(g)
    _rates(g, e, float(cos_pitch_min), out)
    return out.reshape(np.shape(gyr_rad_s))


def integrate_euler(gyr_rad_s, dt_s, euler0_rpy_rad=(0.0, 0.0, 0.0), cos_pitch_min: float = 1e-3) -> np.ndarray:
    """(2.18): Euler angles (N, 3) after each sample, unwrapped, from ``euler0_rpy_rad``. Samples with a
    non-finite gyro or dt ≤ 0 are skipped."""
    g, dt = _prep(gyr_rad_s, dt_s)
    out = np.empty_like(g)
    _int_euler(g, dt, np.asarray(euler0_rpy_rad, np.float64).reshape(3), float(cos_pitch_min), out)
    return out


def integrate_quat(gyr_rad_s, dt_s, q0_wxyz=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """Attitudes (N, 4) after each sample: ``q ⊗ Exp(ω ΔT)`` from ``q0_wxyz``."""
    g, dt = _prep(gyr_rad_s, dt_s)
    out = np.empty((g.shape[0], 4))
    _int_quat(g, dt, np.asarray(q0_wxyz, np.float64).reshape(4), out)
    return out
