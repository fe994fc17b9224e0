"""Vectors, quaternions and angles as numba scalar helpers; the rotation kinematics (2.17), (2.18).

Quaternions are 4-tuples ``(w, x, y, z)`` and vectors 3-tuples of float64, so the helpers live on the stack and
inline into each estimator's step kernel. They mirror ``estimators.rotations`` (the vectorised numpy versions,
tested against these in tests/estimators/test_rotations.py). ``wrap_pi`` is the code base's one angle wrap: the
kernels call it compiled here, Python code calls ``estimators.angles.wrap_pi`` (the same function, no numba).

All helpers are total: they never divide by zero (``error_model="numpy"`` in any case) and callers check inputs
with ``vec3_ok`` before use.
"""
from __future__ import annotations

import math

from . import angles as _angles
from ._jit import kernel

TINY = 1e-12  # below this norm a vector carries no direction

__all__ = ["TINY", "dot3", "cross3", "norm3", "scale3", "vec3_ok", "row3", "atan2_small", "quat_mul", "quat_conj", "quat_normalize",
           "quat_rotate", "quat_rotate_inv", "quat_exp", "quat_log", "quat_to_euler", "euler_to_quat",
           "matrix_rows_to_quat", "wrap_pi", "euler_rates", "euler_step", "quat_integrate"]


# --- vectors -----------------------------------------------------------------------------------------

@kernel
def dot3(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def cross3(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def norm3(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@kernel
def scale3(a, k):
    return (a[0] * k, a[1] * k, a[2] * k)


@kernel
def vec3_ok(v):
    """Norm of ``v`` if every component is finite and the norm is usable, else 0.0 (a bad sample)."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not (n > TINY) or not math.isfinite(n):  # NaN fails both comparisons
        return 0.0
    return n


@kernel
def atan2_small(y, x):
    """``atan2(y, x)``, by atan's Taylor series in ``t = y/x`` when ``x > 0`` and ``|t| < 0.06`` (a small angle:
    a per-sample correction, a converged heading error), else libm's ``atan2``. The series runs to t¹⁵; the
    first term left out, t¹⁷/17, is below 2e-22 of t there, under the last bit of a float64. Why: libm's
    atan2 took a sixth of acf-plus's step (perf, BROAD at 285.7 Hz), and these two calls nearly always see a
    small angle."""
    if x > 0.0:
        t = y / x
        t2 = t * t
        if t2 < 0.0036:
            return t * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0 - t2 * (
                1.0 / 11.0 - t2 * (1.0 / 13.0 - t2 * (1.0 / 15.0))))))))
    return math.atan2(y, x)


@kernel
def row3(a):
    """The first three entries of a 1-D array as a tuple."""
    return (a[0], a[1], a[2])


# --- quaternions ------------------------------------------------------------------------------------

@kernel
def quat_mul(a, b):
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@kernel
def quat_conj(q):
    return (q[0], -q[1], -q[2], -q[3])


@kernel
def quat_normalize(q):
    """``q/|q|``; the identity when ``q`` is zero or not finite (never propagates a NaN)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not (n > TINY) or not math.isfinite(n):
        return (1.0, 0.0, 0.0, 0.0)
    k = 1.0 / n
    return (q[0] * k, q[1] * k, q[2] * k, q[3] * k)


@kernel
def quat_rotate(q, v):
    """``q ⊗ v ⊗ q*`` for a unit ``q``: body → earth."""
    w = q[0]
    u = (q[1], q[2], q[3])
    t = scale3(cross3(u, v), 2.0)
    c = cross3(u, t)
    return (v[0] + w * t[0] + c[0], v[1] + w * t[1] + c[1], v[2] + w * t[2] + c[2])


@kernel
def quat_rotate_inv(q, v):
    """``q* ⊗ v ⊗ q`` for a unit ``q``: earth → body."""
    return quat_rotate(quat_conj(q), v)


@kernel
def quat_exp(v):
    """Unit quaternion of the rotation vector ``v`` (rad)."""
    a2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    if a2 < 0.01:
        # |v| < 0.1 (every gyro step and filter correction): Taylor series of cos(a/2) and sin(a/2)/a to
        # (a/2)⁸; the first term left out is below 3e-20 relative, under the last bit of a float64.
        h2 = 0.25 * a2
        c = 1.0 - h2 * (1.0 / 2.0 - h2 * (1.0 / 24.0 - h2 * (1.0 / 720.0 - h2 * (1.0 / 40320.0))))
        k = 0.5 * (1.0 - h2 * (1.0 / 6.0 - h2 * (1.0 / 120.0 - h2 * (1.0 / 5040.0 - h2 * (1.0 / 362880.0)))))
        return (c, k * v[0], k * v[1], k * v[2])
    a = math.sqrt(a2)
    half = 0.5 * a
    k = math.sin(half) / a
    return (math.cos(half), k * v[0], k * v[1], k * v[2])


@kernel
def quat_log(q):
    """Rotation vector (angle in [0, π]) of a unit quaternion."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s2 = x * x + y * y + z * z
    if s2 < 1e-4 * (w * w):
        # |tan(θ/2)| < 0.01 (the error form's per-sample differences): atan(t)/t = 1 − t²/3 + t⁴/5 − …, with
        # t = s/w, to t⁸; the first term left out is below 1e-21 relative. (Also covers s = 0 exactly.)
        iw = 1.0 / w
        t2 = s2 * iw * iw
        k = 2.0 * iw * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0 - t2 * (1.0 / 9.0)))))
        return (k * x, k * y, k * z)
    s = math.sqrt(s2)
    if s < 1e-12:
        k = 2.0 / w if w > 0.0 else 0.0
    else:
        k = 2.0 * math.atan2(s, w) / s
    return (k * x, k * y, k * z)


@kernel
def quat_to_euler(q):
    """ZYX ``(roll, pitch, yaw)`` of a unit quaternion (pitch by atan2: accurate at ±90°)."""
    w, x, y, z = q
    r21 = 2.0 * (y * z + w * x)
    r22 = 1.0 - 2.0 * (x * x + y * y)
    r20 = 2.0 * (x * z - w * y)
    c = math.sqrt(r21 * r21 + r22 * r22)
    if c < 1e-12:
        roll, cr, sr = 0.0, 1.0, 0.0
    else:
        ic = 1.0 / c
        roll, cr, sr = math.atan2(r21, r22), r22 * ic, r21 * ic
    pitch = math.atan2(-r20, c)
    # Yaw consistent with that roll (rotations.matrix_to_euler): exact rotation at ±90° too.
    r01 = 2.0 * (x * y - w * z)
    r02 = 2.0 * (x * z + w * y)
    r11 = 1.0 - 2.0 * (x * x + z * z)
    r12 = 2.0 * (y * z - w * x)
    yaw = math.atan2(-(r01 * cr - r02 * sr), r11 * cr - r12 * sr)
    return (roll, pitch, yaw)


@kernel
def euler_to_quat(roll, pitch, yaw):
    """``qz(yaw) ⊗ qy(pitch) ⊗ qx(roll)``."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr)


@kernel
def matrix_rows_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    """Unit quaternion (w ≥ 0) of the rotation matrix given by its entries (Shepperd's method)."""
    tr = r00 + r11 + r22
    if tr >= r00 and tr >= r11 and tr >= r22:
        q = (1.0 + tr, r21 - r12, r02 - r20, r10 - r01)
    elif r00 >= r11 and r00 >= r22:
        q = (r21 - r12, 1.0 + 2.0 * r00 - tr, r01 + r10, r02 + r20)
    elif r11 >= r22:
        q = (r02 - r20, r01 + r10, 1.0 + 2.0 * r11 - tr, r12 + r21)
    else:
        q = (r10 - r01, r02 + r20, r12 + r21, 1.0 + 2.0 * r22 - tr)
    q = quat_normalize(q)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


#: The one angle wrap ([−π, π)), compiled from ``estimators.angles.wrap_pi`` (its one definition).
wrap_pi = kernel(_angles.wrap_pi)


# --- (2.17), (2.18): Euler-rate kinematics -----------------------------------------------------------

@kernel
def euler_rates(p, q, r, roll, pitch, cos_pitch_min):
    """(2.17) corrected: ``φ̇ = p + tanθ (q sinφ + r cosφ)``, ``θ̇ = q cosφ − r sinφ``,
    ``ψ̇ = (q sinφ + r cosφ)/cosθ``, with |cosθ| floored at ``cos_pitch_min`` (bounds tanθ and 1/cosθ)."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    if abs(cp) < cos_pitch_min:
        cp = cos_pitch_min if cp >= 0.0 else -cos_pitch_min
    a = q * sr + r * cr
    return p + sp / cp * a, q * cr - r * sr, a / cp


@kernel
def euler_step(roll, pitch, yaw, p, q, r, dt, cos_pitch_min):
    """(2.18): one forward-Euler step of (2.17), ``x_{k+1} = x_k + ẋ(x_k)·ΔT``; angles left unwrapped."""
    dr, dp, dy = euler_rates(p, q, r, roll, pitch, cos_pitch_min)
    return roll + dr * dt, pitch + dp * dt, yaw + dy * dt


@kernel
def quat_integrate(q, w, dt):
    """Exact integration of a body rate ``w`` constant over ``dt``: ``q ⊗ Exp(w·dt)``, renormalised."""
    return quat_normalize(quat_mul(q, quat_exp((w[0] * dt, w[1] * dt, w[2] * dt))))
