"""Attitude from single sensors (thesis chapter 2), vectorised over samples.

- (2.10), (2.11): pitch and roll from the gravity direction ``ĝ = −f/|f|``:
  ``θ = asin(−ĝx)``, ``φ = atan2(ĝy, ĝz)``.
- (2.2)–(2.5): the tilt-compensated heading from the body-frame field ``m``; the magnetic inclination
  cancels, the declination (east positive) is added afterwards.
- (2.12)–(2.16): near ±90° pitch, where ĝy and ĝz vanish and (2.11) is ill-conditioned, the roll from
  gravity and field; used while |θ| ≥ ``gimbal_switch_deg`` (the switch of Fig. 4.4).
  (2.16) needs the field's inclination; by default it is estimated from the samples given
  (``field_inclination``). ``estimators._kernels`` explains why near ±90° no formula makes the roll angle
  well conditioned.

The math lives once, in the scalar kernels of ``estimators._kernels`` (their docstrings derive (2.16));
these functions loop over the samples in compiled code. Invalid samples (NaN, zero norm) give NaN here —
these are analysis functions; the estimators skip such samples instead.
"""
from __future__ import annotations

import math

import numpy as np

from . import _kernels as K
from ._kernels import kernel

__all__ = ["roll_pitch_from_acc", "heading_from_mag", "field_inclination", "roll_from_acc_and_mag", "accmag_euler",
           "accmag_quat"]


def _vec3(a, what: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape[-1:] != (3,):
        raise ValueError(f"{what}: expected shape (..., 3), got {a.shape}")
    return a.reshape(-1, 3)


@kernel
def _roll_pitch(acc, out):
    for i in range(acc.shape[0]):
        n = K.vec3_ok(acc[i])
        if n == 0.0:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
            continue
        r, p = K.roll_pitch_from_gravity(K.gravity_dir(acc[i], n))
        out[i, 0] = r
        out[i, 1] = p


@kernel
def _heading(mag, roll, pitch, decl, out):
    for i in range(mag.shape[0]):
        n = K.vec3_ok(mag[i])
        out[i] = np.nan if n == 0.0 else K.heading_from_mag(K.scale3(K.row3(mag[i]), 1.0 / n), roll[i],
                                                             pitch[i], decl)


@kernel
def _sin_incl(acc, mag, out):
    """m̂·ĝ per sample (the sine of the field's inclination), NaN where either is unusable."""
    for i in range(acc.shape[0]):
        an = K.vec3_ok(acc[i])
        mn = K.vec3_ok(mag[i])
        out[i] = np.nan if an == 0.0 or mn == 0.0 else K.dot3(K.gravity_dir(acc[i], an), mag[i]) / mn


@kernel
def _roll16(acc, mag, roll_ref, sin_incl, out):
    for i in range(acc.shape[0]):
        an = K.vec3_ok(acc[i])
        mn = K.vec3_ok(mag[i])
        out[i] = np.nan
        if an == 0.0 or mn == 0.0:
            continue
        r, ok = K.roll_from_gravity_and_field(K.gravity_dir(acc[i], an), K.scale3(K.row3(mag[i]), 1.0 / mn),
                                              roll_ref[i], sin_incl)
        if ok:
            out[i] = r


@kernel
def _accmag(acc, mag, decl, switch, sin_incl, out, branch):
    for i in range(acc.shape[0]):
        r, p, y, b, ok_a, ok_m = K.accmag_euler(acc[i], mag[i], decl, switch, 0.0, False, sin_incl)
        out[i, 0] = r if ok_a else np.nan
        out[i, 1] = p if ok_a else np.nan
        out[i, 2] = y if ok_m else np.nan
        branch[i] = b


@kernel
def _accmag_q(acc, mag, decl, out):
    for i in range(acc.shape[0]):
        q, ok_a, ok_m = K.accmag_quat(acc[i], mag[i], decl)
        for j in range(4):
            out[i, j] = q[j] if ok_a and ok_m else np.nan


def roll_pitch_from_acc(acc_m_s2) -> np.ndarray:
    """(2.10), (2.11): ``(roll, pitch)`` in rad, shape (..., 2), from body specific force (FRD)."""
    a = _vec3(acc_m_s2, "roll_pitch_from_acc")
    out = np.empty((a.shape[0], 2))
    _roll_pitch(a, out)
    return out.reshape(np.shape(acc_m_s2)[:-1] + (2,))


def heading_from_mag(mag, roll_rad, pitch_rad, declination_rad: float = 0.0) -> np.ndarray:
    """(2.5): true heading (yaw) in rad in [−π, π) from the body-frame field and the tilt."""
    m = _vec3(mag, "heading_from_mag")
    n = m.shape[0]
    r = np.ascontiguousarray(np.broadcast_to(np.asarray(roll_rad, np.float64).reshape(-1), (n,)))
    p = np.ascontiguousarray(np.broadcast_to(np.asarray(pitch_rad, np.float64).reshape(-1), (n,)))
    out = np.empty(n)
    _heading(m, r, p, float(declination_rad), out)
    return out.reshape(np.shape(mag)[:-1])


def field_inclination(acc_m_s2, mag) -> float:
    """The field's inclination in rad (down positive): the median over the samples of ``asin(m̂·ĝ)``."""
    a = _vec3(acc_m_s2, "field_inclination acc")
    m = _vec3(mag, "field_inclination mag")
    s = np.empty(a.shape[0])
    _sin_incl(a, m, s)
    s = s[np.isfinite(s)]
    if s.size == 0:
        raise ValueError("field_inclination: no sample has both a usable accelerometer and magnetometer")
    return float(np.arcsin(np.clip(np.median(s), -1.0, 1.0)))


def _sin_incl_or_estimate(a, m, inclination_rad) -> float:
    if inclination_rad is None:
        try:
            return math.sin(field_inclination(a, m))
        except ValueError:
            return math.nan
    return math.sin(float(inclination_rad))


def roll_from_acc_and_mag(acc_m_s2, mag, roll_ref_rad=None, inclination_rad=None) -> np.ndarray:
    """(2.16): roll in rad from gravity and field, on the branch nearest ``roll_ref_rad`` (default: the
    gravity roll (2.11)). ``inclination_rad``: the field's inclination, by default ``field_inclination`` of
    these samples. NaN where the field is parallel to gravity."""
    a = _vec3(acc_m_s2, "roll_from_acc_and_mag acc")
    m = _vec3(mag, "roll_from_acc_and_mag mag")
    if roll_ref_rad is None:
        ref = np.nan_to_num(roll_pitch_from_acc(a)[:, 0])
    else:
        ref = np.broadcast_to(np.asarray(roll_ref_rad, np.float64).reshape(-1), (a.shape[0],))
    out = np.empty(a.shape[0])
    _roll16(a, m, np.ascontiguousarray(ref), _sin_incl_or_estimate(a, m, inclination_rad), out)
    return out.reshape(np.shape(acc_m_s2)[:-1])


def accmag_euler(acc_m_s2, mag, declination_rad: float = 0.0, gimbal_switch_deg: float = 80.0,
                 inclination_rad=None):
    """Roll, pitch, yaw in rad (..., 3) from accelerometer and magnetometer, and the roll formula used
    per sample (..., int: 1 = (2.16), 0 = (2.11)). Yaw NaN where the field is unusable.
    ``inclination_rad`` as in ``roll_from_acc_and_mag``."""
    a = _vec3(acc_m_s2, "accmag_euler acc")
    m = _vec3(mag, "accmag_euler mag")
    if m.shape != a.shape:
        raise ValueError(f"accmag_euler: acc and mag must have the same shape, got {a.shape} and {m.shape}")
    out = np.empty((a.shape[0], 3))
    branch = np.empty(a.shape[0], dtype=np.int64)
    _accmag(a, m, float(declination_rad), math.radians(gimbal_switch_deg),
            _sin_incl_or_estimate(a, m, inclination_rad), out, branch)
    lead = np.shape(acc_m_s2)[:-1]
    return out.reshape(lead + (3,)), branch.reshape(lead)


def accmag_quat(acc_m_s2, mag, declination_rad: float = 0.0) -> np.ndarray:
    """The same attitude as ``accmag_euler`` as quaternions (..., 4), NED from body, exact at ±90° pitch."""
    a = _vec3(acc_m_s2, "accmag_quat acc")
    m = _vec3(mag, "accmag_quat mag")
    out = np.empty((a.shape[0], 4))
    _accmag_q(a, m, float(declination_rad), out)
    return out.reshape(np.shape(acc_m_s2)[:-1] + (4,))
