"""Rotation matrices for the reference implementations: the textbook formulas, nothing else.

``R`` maps body components to earth (NED) components, ``v_earth = R v_body``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimators.angles import wrap_pi

TINY = 1e-12  # below this norm a vector carries no direction (the kernels' bound)


@dataclass
class Series:
    """A reference run: one row per sample."""

    quat_wxyz: np.ndarray      # (N, 4) NED from FRD body, w ≥ 0
    euler_rpy_rad: np.ndarray  # (N, 3) ZYX
    rates_rad_s: np.ndarray    # (N, 3) bias-corrected body rates
    bias_rad_s: np.ndarray     # (N, 3) gyro bias estimate


def usable(v: np.ndarray) -> float:
    """|v| if the sample carries a direction (finite, non-zero norm), else 0.0."""
    n = math.sqrt(float(v @ v))
    return n if (n > TINY and math.isfinite(n)) else 0.0


def gyro_usable(gyr: np.ndarray) -> bool:
    """A gyro sample that can be integrated: finite and below 1000 rad/s on every axis."""
    return bool(np.all(np.abs(gyr) < 1e3))


def dt_usable(dt: float) -> bool:
    return dt > 0.0 and math.isfinite(dt)


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]×``: ``skew(a) @ b == a × b``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vex(m: np.ndarray) -> np.ndarray:
    """The inverse of ``skew`` (of the antisymmetric part)."""
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def pi_a(m: np.ndarray) -> np.ndarray:
    """``π_a(X) = (X − Xᵀ)/2`` of (5.1)."""
    return 0.5 * (m - m.T)


def exp_so3(v: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation by the rotation vector ``v`` (rad)."""
    a = math.sqrt(float(v @ v))
    if a < 1e-300:
        return np.eye(3)
    k = skew(v / a)
    return np.eye(3) + math.sin(a) * k + (1.0 - math.cos(a)) * (k @ k)


def log_so3(r: np.ndarray) -> np.ndarray:
    """The rotation vector (angle in [0, π]) of ``r``, through its quaternion (accurate at every angle)."""
    q = quat_from_matrix(r)
    s = math.sqrt(float(q[1:] @ q[1:]))
    if s == 0.0:
        return np.zeros(3)
    return 2.0 * math.atan2(s, q[0]) * q[1:] / s


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def orthonormalise(r: np.ndarray) -> np.ndarray:
    """The rotation nearest ``r`` (removes the rounding drift of repeated products)."""
    u, _, vt = np.linalg.svd(r)
    return u @ vt


def from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(2.1), the standard ZYX matrix ``Rz(ψ) Ry(θ) Rx(φ)``."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rot_z(yaw) @ ry @ rx


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)``, w ≥ 0, of a rotation matrix (Shepperd: the largest diagonal first)."""
    tr = np.trace(r)
    cands = [(1.0 + tr, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]),
             (r[2, 1] - r[1, 2], 1.0 + 2.0 * r[0, 0] - tr, r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]),
             (r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1.0 + 2.0 * r[1, 1] - tr, r[1, 2] + r[2, 1]),
             (r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1.0 + 2.0 * r[2, 2] - tr)]
    q = np.array(cands[int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def to_euler(r: np.ndarray) -> np.ndarray:
    """ZYX roll, pitch, yaw of ``r`` (pitch by atan2; at ±90° roll 0 and the yaw of the whole rotation)."""
    c = math.hypot(r[2, 1], r[2, 2])
    pitch = math.atan2(-r[2, 0], c)
    if c < 1e-12:
        return np.array([0.0, pitch, math.atan2(-r[0, 1], r[1, 1])])
    return np.array([math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])])


def accmag_matrix(acc: np.ndarray, mag: np.ndarray, declination_rad: float):
    """The attitude ``R_y`` measured by one accelerometer and magnetometer sample (chapter 2, (2.10), (2.11), (2.5)).

    Gravity's direction ``ĝ = −f/|f|`` is the earth's down axis in body components; the field with its vertical
    part removed is north, ``Y = ĝ × X`` east: ``R_yᵀ = [X Y ĝ]``, then the declination about down. Without a
    usable field the heading is 0: roll and pitch of (2.10), (2.11). Returns ``(R_y, ok_acc, ok_mag)``.
    """
    an, mn = usable(acc), usable(mag)
    if an == 0.0:
        return np.eye(3), False, False
    g = -acc / an
    if mn != 0.0:
        m = mag / mn
        h = m - (m @ g) * g
        hn = usable(h)
        if hn > 1e-6:
            x = h / hn
            y = np.cross(g, x)
            yn = usable(y)
            if yn > 1e-6:
                r = np.vstack([x, y / yn, g])  # rows: the earth axes in body components
                return rot_z(declination_rad) @ r, True, True
    roll = math.atan2(g[1], g[2])                                  # (2.11)
    pitch = math.atan2(-g[0], math.hypot(g[1], g[2]))              # (2.10), as atan2
    return from_euler(roll, pitch, 0.0), True, False


def heading_error(r: np.ndarray, m_unit: np.ndarray, declination_rad: float):
    """Heading error ``δψ`` of the attitude ``r`` against the unit field: the field seen in the estimated earth
    frame points at azimuth ``az``, the true field at the declination. Returns ``(δψ, ok)`` (ok False when the
    field is within ~3° of vertical)."""
    me = r @ m_unit
    if math.hypot(me[0], me[1]) < 0.05:
        return 0.0, False
    return wrap_pi(declination_rad - math.atan2(me[1], me[0])), True


def run_steps(state, step, output, p, gyr_rad_s, acc_m_s2, mag, dt_s) -> Series:
    """``step(state, p, gyr, acc, mag, dt)`` over N samples (``mag`` None: 6D; ``dt_s`` a float or (N,)), with
    ``output(state) -> (R, rates, bias)`` after each."""
    n = len(gyr_rad_s)
    mag = np.full((n, 3), np.nan) if mag is None else np.asarray(mag, float)
    dt = np.broadcast_to(np.asarray(dt_s, float), (n,))
    rows = []
    for i in range(n):
        step(state, p, np.asarray(gyr_rad_s[i], float), np.asarray(acc_m_s2[i], float), mag[i], float(dt[i]))
        rows.append(output(state))
    q = np.array([quat_from_matrix(r) for r, _, _ in rows]).reshape(-1, 4)
    e = np.array([to_euler(r) for r, _, _ in rows]).reshape(-1, 3)
    w = np.array([w for _, w, _ in rows]).reshape(-1, 3)
    b = np.array([b for _, _, b in rows]).reshape(-1, 3)
    return Series(q, e, w, b)
