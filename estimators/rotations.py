"""Rotations and frames, vectorised over leading axes (float64).

Conventions (docs/architecture.md): earth frame NED, body frame FRD; quaternions are ``(w, x, y, z)``
arrays with the Hamilton product, and a quaternion ``q`` rotates body vectors into the earth frame,
``v_ned = q ⊗ v_body ⊗ q*``, i.e. ``v_ned = R(q) v_body``. Euler angles are ZYX,
``R = Rz(yaw) · Ry(pitch) · Rx(roll)``, returned as ``(roll, pitch, yaw)``: the standard form of the
thesis's (2.1), whose printed matrix has sign and index typos.

Every frame change of the project goes through one of the named functions here: ``enu_to_ned_quat``
(earth ENU → NED: the rotation of 180° about the axis (1, 1, 0)/√2, which swaps x and y and negates z)
and ``sensor_to_body`` with a mounting quaternion ``q_body_from_sensor`` (``MOUNTING_Z_UP``: 180° about x,
for the z-up sensors of BROAD and the Xsens MTi).

The scalar, numba-compiled twins used inside the estimator kernels live in ``estimators._kernels`` and are
tested against these.
"""
from __future__ import annotations

import re

import numpy as np

__all__ = [
    "IDENTITY", "MOUNTING_Z_UP", "Q_NED_FROM_ENU",
    "quat_mul", "quat_conj", "quat_inv", "quat_normalize", "quat_canonical", "quat_to_matrix",
    "matrix_to_quat", "quat_to_euler", "euler_to_quat", "euler_to_matrix", "matrix_to_euler",
    "quat_rotate", "quat_exp", "quat_log", "quat_from_axis_angle", "quat_angle",
    "enu_to_ned_quat", "ned_to_enu_quat", "enu_to_ned", "ned_to_enu",
    "sensor_to_body", "body_to_sensor_quat", "parse_mounting",
]

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
#: Mounting of a z-up sensor (x forward, y left, z up: BROAD, Xsens MTi) in an FRD body: 180° about x.
MOUNTING_Z_UP = np.array([0.0, 1.0, 0.0, 0.0])
#: The earth-frame change ENU → NED as a quaternion: 180° about (1, 1, 0)/√2.
Q_NED_FROM_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])


def _f64(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def _check_last(a: np.ndarray, n: int, what: str) -> None:
    if a.shape[-1:] != (n,):
        raise ValueError(f"{what}: expected an array of shape (..., {n}), got {a.shape}")


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of quaternions (w, x, y, z)."""
    a, b = _f64(a), _f64(b)
    _check_last(a, 4, "quat_mul a")
    _check_last(b, 4, "quat_mul b")
    if (a.shape == (4,) and b.ndim == 2 and b.shape[0] > _MANY) or (b.shape == (4,) and a.ndim == 2
                                                                     and a.shape[0] > _MANY):
        return _quat_mul_one_by_many(a, b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def _quat_mul_one_by_many(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``quat_mul`` where one side is one quaternion and the other (N, 4): the same products and sums in the same
    order (so the same bits), on contiguous columns into two reused buffers instead of 28 fresh temporaries and a
    stack — half the general path's time for a million rows (a BROAD reference's ENU → NED change at load)."""
    n = (a if a.ndim == 2 else b).shape[0]
    aw, ax, ay, az = a if a.ndim == 1 else np.ascontiguousarray(a.T)
    bw, bx, by, bz = b if b.ndim == 1 else np.ascontiguousarray(b.T)
    out = np.empty((n, 4))
    acc, tmp = np.empty(n), np.empty(n)
    # (sign, left, right) of each term, in quat_mul's order
    rows = (((1, aw, bw), (-1, ax, bx), (-1, ay, by), (-1, az, bz)),
            ((1, aw, bx), (1, ax, bw), (1, ay, bz), (-1, az, by)),
            ((1, aw, by), (-1, ax, bz), (1, ay, bw), (1, az, bx)),
            ((1, aw, bz), (1, ax, by), (-1, ay, bx), (1, az, bw)))
    for k, terms in enumerate(rows):
        np.multiply(terms[0][1], terms[0][2], out=acc)
        for sign, u, v in terms[1:]:
            np.multiply(u, v, out=tmp)
            (np.add if sign > 0 else np.subtract)(acc, tmp, out=acc)
        out[:, k] = acc
    return out


def quat_conj(q) -> np.ndarray:
    """Conjugate ``q*``: the inverse of a unit quaternion."""
    q = _f64(q)
    _check_last(q, 4, "quat_conj")
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_inv(q) -> np.ndarray:
    """Inverse ``q⁻¹ = q* / |q|²`` (equals the conjugate for unit quaternions)."""
    q = _f64(q)
    return quat_conj(q) / np.sum(q * q, axis=-1, keepdims=True)


def quat_normalize(q) -> np.ndarray:
    """Unit quaternion ``q / |q|``; raises ValueError on a zero or non-finite quaternion."""
    q = _f64(q)
    _check_last(q, 4, "quat_normalize")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n == 0.0):
        raise ValueError("quat_normalize: zero or non-finite quaternion; pass (w, x, y, z) with |q| > 0")
    return q / n


def quat_canonical(q) -> np.ndarray:
    """The same rotation with ``w ≥ 0`` (q and −q are one rotation)."""
    q = _f64(q)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix ``R`` (…, 3, 3) with ``v_earth = R v_body`` of a (not necessarily unit) quaternion."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - w * z)
    r[..., 0, 2] = 2 * (x * z + w * y)
    r[..., 1, 0] = 2 * (x * y + w * z)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - w * x)
    r[..., 2, 0] = 2 * (x * z - w * y)
    r[..., 2, 1] = 2 * (y * z + w * x)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_to_quat(r) -> np.ndarray:
    """Unit quaternion (w ≥ 0) of a rotation matrix, by Shepperd's method (stable for every rotation)."""
    r = _f64(r)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_quat: expected shape (..., 3, 3), got {r.shape}")
    tr = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    # Four candidate forms; each is well conditioned where its own diagonal term is the largest.
    cand = np.stack([
        np.stack([1 + tr, r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1),
        np.stack([r[..., 2, 1] - r[..., 1, 2], 1 + 2 * r[..., 0, 0] - tr, r[..., 0, 1] + r[..., 1, 0],
                  r[..., 0, 2] + r[..., 2, 0]], -1),
        np.stack([r[..., 0, 2] - r[..., 2, 0], r[..., 0, 1] + r[..., 1, 0], 1 + 2 * r[..., 1, 1] - tr,
                  r[..., 1, 2] + r[..., 2, 1]], -1),
        np.stack([r[..., 1, 0] - r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0], r[..., 1, 2] + r[..., 2, 1],
                  1 + 2 * r[..., 2, 2] - tr], -1),
    ], axis=-2)
    pick = np.argmax(np.stack([tr, r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]], -1), axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    return quat_canonical(quat_normalize(q))


def quat_to_euler(q) -> np.ndarray:
    """ZYX Euler angles ``(roll, pitch, yaw)`` in rad (see ``matrix_to_euler``)."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return matrix_to_euler(quat_to_matrix(q))


def euler_to_quat(rpy) -> np.ndarray:
    """Unit quaternion of ZYX Euler angles ``(roll, pitch, yaw)`` in rad: ``q = qz(yaw) ⊗ qy(pitch) ⊗ qx(roll)``."""
    rpy = _f64(rpy)
    _check_last(rpy, 3, "euler_to_quat")
    h = 0.5 * rpy
    cr, cp, cy = np.cos(h[..., 0]), np.cos(h[..., 1]), np.cos(h[..., 2])
    sr, sp, sy = np.sin(h[..., 0]), np.sin(h[..., 1]), np.sin(h[..., 2])
    return np.stack([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ], -1)


def euler_to_matrix(rpy) -> np.ndarray:
    """(2.1), standard form: ``R = Rz(yaw) Ry(pitch) Rx(roll)``, body → earth."""
    rpy = _f64(rpy)
    _check_last(rpy, 3, "euler_to_matrix")
    cr, cp, cy = np.cos(rpy[..., 0]), np.cos(rpy[..., 1]), np.cos(rpy[..., 2])
    sr, sp, sy = np.sin(rpy[..., 0]), np.sin(rpy[..., 1]), np.sin(rpy[..., 2])
    r = np.empty(rpy.shape[:-1] + (3, 3))
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def matrix_to_euler(r) -> np.ndarray:
    """ZYX Euler angles ``(roll, pitch, yaw)`` of a rotation matrix; pitch by atan2 (accurate at ±90°)."""
    r = _f64(r)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"matrix_to_euler: expected shape (..., 3, 3), got {r.shape}")
    c = np.hypot(r[..., 2, 1], r[..., 2, 2])  # |cos pitch|
    # At the gimbal lock (cos pitch = 0) roll is undefined: take 0 there.
    roll = np.where(c < 1e-12, 0.0, np.arctan2(r[..., 2, 1], r[..., 2, 2]))
    pitch = np.arctan2(-r[..., 2, 0], c)
    # Yaw from the second column of R·Rx(roll)ᵀ = Rz(yaw)·Ry(pitch), which is (−sin yaw, cos yaw, 0) for every
    # pitch: consistent with the roll above, so the triple gives the right rotation even at ±90°.
    cr, sr = np.cos(roll), np.sin(roll)
    yaw = np.arctan2(-(r[..., 0, 1] * cr - r[..., 0, 2] * sr), r[..., 1, 1] * cr - r[..., 1, 2] * sr)
    return np.stack([roll, pitch, yaw], -1)


def quat_rotate(q, v) -> np.ndarray:
    """``q ⊗ v ⊗ q*``: a body vector ``v`` expressed in the earth frame (use ``quat_conj(q)`` for the inverse)."""
    q, v = _f64(q), _f64(v)
    _check_last(q, 4, "quat_rotate q")
    _check_last(v, 3, "quat_rotate v")
    w = q[..., :1]
    u = q[..., 1:]
    # v + 2w (u × v) + 2 u × (u × v), the expanded sandwich product for a unit quaternion.
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_exp(rotvec) -> np.ndarray:
    """Unit quaternion of a rotation vector (axis · angle in rad): ``Exp(v) = (cos|v|/2, sin(|v|/2) v/|v|)``."""
    v = _f64(rotvec)
    _check_last(v, 3, "quat_exp")
    a = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * a
    # sin(a/2)/a, with its Taylor series below 1e-4 rad so that zero maps to the identity exactly.
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(a < 1e-4, 0.5 - a * a / 48.0, np.sin(half) / np.where(a == 0, 1.0, a))
    return np.concatenate([np.cos(half), k * v], axis=-1)


def quat_log(q) -> np.ndarray:
    """Rotation vector (axis · angle, angle in [0, π]) of a quaternion: the inverse of ``quat_exp``."""
    q = quat_canonical(quat_normalize(q))
    w = q[..., :1]
    u = q[..., 1:]
    s = np.linalg.norm(u, axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(s, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s < 1e-12, 2.0 / w, ang / np.where(s == 0, 1.0, s))
    return k * u


def quat_from_axis_angle(axis, angle_rad) -> np.ndarray:
    """Unit quaternion of a rotation by ``angle_rad`` about ``axis`` (normalised here; must be non-zero)."""
    axis = _f64(axis)
    _check_last(axis, 3, "quat_from_axis_angle")
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(n == 0.0) or not np.all(np.isfinite(n)):
        raise ValueError("quat_from_axis_angle: the axis must be a finite non-zero 3-vector")
    half = 0.5 * _f64(angle_rad)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis / n], axis=-1)


def quat_angle(a, b) -> np.ndarray:
    """Angle in rad (in [0, π]) of the rotation between two orientations: ``2·acos(|⟨a, b⟩|)``, stable near 0."""
    a, b = quat_normalize(a), quat_normalize(b)
    e = quat_mul(a, quat_conj(b))
    return 2.0 * np.arctan2(np.linalg.norm(e[..., 1:], axis=-1), np.abs(e[..., 0]))


def enu_to_ned_quat(q_enu_from_sensor) -> np.ndarray:
    """An orientation relative to ENU re-expressed relative to NED: ``q_ned = Q_NED_FROM_ENU ⊗ q_enu``."""
    return quat_mul(Q_NED_FROM_ENU, q_enu_from_sensor)


def ned_to_enu_quat(q_ned_from_sensor) -> np.ndarray:
    """The inverse of ``enu_to_ned_quat`` (the frame change is its own inverse up to sign)."""
    return quat_mul(quat_conj(Q_NED_FROM_ENU), q_ned_from_sensor)


def enu_to_ned(v_enu) -> np.ndarray:
    """An earth vector from ENU components to NED components: ``(e, n, u) → (n, e, −u)``."""
    v = _f64(v_enu)
    _check_last(v, 3, "enu_to_ned")
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], -1)


def ned_to_enu(v_ned) -> np.ndarray:
    """An earth vector from NED components to ENU components (the same swap; it is an involution)."""
    return enu_to_ned(v_ned)


def sensor_to_body(v_sensor, q_body_from_sensor, out: np.ndarray | None = None) -> np.ndarray:
    """Sensor-frame vectors (…, 3) expressed in the body frame: ``v_body = q_bs ⊗ v_sensor ⊗ q_bs*``.

    ``out``: an (N, 3) float64 array to write the result into; it may be ``v_sensor`` itself (rotated in place:
    no second copy of a long recording)."""
    q, v = _f64(q_body_from_sensor), _f64(v_sensor)
    if q.shape == (4,) and v.ndim == 2 and v.shape[0] > _MANY:
        # One mounting for a whole recording: one 3×3 matrix, ``v_body = v R(q)ᵀ``.
        return _times_matrix(v, quat_to_matrix(q).T, out)
    if out is not None:
        out[...] = quat_rotate(q, v)
        return out
    return quat_rotate(q, v)


def body_to_sensor_quat(q_ned_from_body, q_body_from_sensor, out: np.ndarray | None = None) -> np.ndarray:
    """The sensor frame's orientation from the body frame's: ``q_ned_from_sensor = q_ned_from_body ⊗ q_bs``.

    ``out``: an (N, 4) float64 array to write the result into; it may be ``q_ned_from_body`` itself (no second
    array: for a million rows, 32 MB of fresh memory whose first touch took 0.07 s here)."""
    q, p = _f64(q_ned_from_body), _f64(q_body_from_sensor)
    if p.shape == (4,) and q.ndim == 2 and q.shape[0] > _MANY:
        # ``q ⊗ p`` for one p is linear in q: ``q @ M(p)``, M the right-multiplication matrix of p.
        w, x, y, z = p
        m = np.array([[w, x, y, z], [-x, w, -z, y], [-y, z, w, -x], [-z, -y, x, w]])
        return _times_matrix(q, m, out)
    if out is not None:
        out[...] = quat_mul(q, p)
        return out
    return quat_mul(q, p)


def _times_matrix(rows: np.ndarray, m: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``rows @ m`` for many rows and one small matrix, into ``out`` (which may be ``rows``: block by block,
    through a buffer of ``_BLOCK`` rows). An axis-aligned mounting (identity, z-up: the usual ones) makes ``m`` a
    signed permutation (one ±1 per column, to rounding): each output column is then an input column, negated or
    not — exact, and a fifth of the time of the product (measured on a million rows: numpy's einsum took 0.2 s
    for the 4×4 of ``body_to_sensor_quat``). Otherwise the product itself (einsum, not BLAS's matmul, whose
    threads spin on a busy machine)."""
    if out is None:
        out = np.empty((rows.shape[0], m.shape[1]))
    signed_permutation = ((np.count_nonzero(np.abs(m) > 1e-12, axis=0) == 1).all()
                          and np.allclose(np.abs(m).max(axis=0), 1.0, rtol=0.0, atol=1e-12))
    source = [int(np.argmax(np.abs(m[:, j]))) for j in range(m.shape[1])]
    buf = np.empty((min(_BLOCK, rows.shape[0]), m.shape[1]))
    for start in range(0, rows.shape[0], _BLOCK):
        part, b = rows[start:start + _BLOCK], buf[:min(_BLOCK, rows.shape[0] - start)]
        if signed_permutation:
            for j, i in enumerate(source):
                if m[i, j] > 0.0:
                    b[:, j] = part[:, i]
                else:
                    np.negative(part[:, i], out=b[:, j])
        else:
            np.einsum("ij,jk->ik", part, m, out=b)
        out[start:start + _BLOCK] = b
    return out


_BLOCK = 16384  # rows per block of _times_matrix: its buffer stays in the cache


_MANY = 64  # rows from which one matrix product beats the elementwise formulas


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def parse_mounting(text: str) -> np.ndarray:
    """A mounting quaternion ``q_body_from_sensor`` from configuration text.

    Accepted: ``"z-up"`` (``MOUNTING_Z_UP``), ``"identity"``, ``"roll,pitch,yaw deg"`` or
    ``"roll,pitch,yaw rad"`` (ZYX Euler angles of the sensor in the body) and ``"w,x,y,z"`` (normalised here).
    """
    s = str(text).strip().lower()
    if s in ("z-up", "zup", "z_up"):
        return MOUNTING_Z_UP.copy()
    if s in ("identity", "none", "frd"):
        return IDENTITY.copy()
    m = re.fullmatch(rf"\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*(deg|rad)\s*", s)
    if m:
        rpy = np.array([float(m.group(i)) for i in (1, 2, 3)])
        if m.group(4) == "deg":
            rpy = np.deg2rad(rpy)
        return euler_to_quat(rpy)
    m = re.fullmatch(rf"\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*,\s*({_NUM})\s*", s)
    if m:
        q = np.array([float(m.group(i)) for i in (1, 2, 3, 4)])
        if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
            raise ValueError(f"mounting {text!r}: a quaternion w,x,y,z must be finite and non-zero")
        return q / np.linalg.norm(q)
    raise ValueError(
        f"mounting {text!r} not understood; use 'z-up', 'identity', 'roll,pitch,yaw deg' (e.g. '180,0,0 deg') "
        f"or a quaternion 'w,x,y,z' (e.g. '0,1,0,0')")
