"""Chapter 2: the attitude from single sensors, as numba scalar helpers (tuples in, tuples out).

- (2.10), (2.11): pitch and roll from the gravity direction ``ĝ = −f/|f|`` of the specific force ``f``:
  ``θ = asin(−ĝx)`` (written ``atan2(−ĝx, √(ĝy² + ĝz²))``, the same angle, accurate near ±90°) and
  ``φ = atan2(ĝy, ĝz)``.
- (2.5): tilt-compensated heading from the body-frame field ``m``,
  ``ψ = atan2(−m_y cosφ + m_z sinφ, m_x cosθ + m_y sinθ sinφ + m_z sinθ cosφ)``; the magnetic inclination
  cancels, the declination is added afterwards.
- (2.12)–(2.16): roll from gravity *and* field near ±90° pitch. With ``X`` and ``Y`` the earth's north and
  east axes in body components (``X`` from the field with its gravity component removed, which is the
  thesis's ``M_X = m̂ / cos ω`` made exact for any inclination; ``Y = G × X``), (2.15) gives
  ``c_Yz + c_Xy = (sinθ − 1) sin(ψ + φ)``, ``c_Xz − c_Yy = (sinθ − 1) cos(ψ + φ)``,
  ``c_Yz − c_Xy = (sinθ + 1) sin(ψ − φ)``, ``c_Xz + c_Yy = (sinθ + 1) cos(ψ − φ)``, so with atan2 (dividing out
  the signs of ``sinθ ∓ 1``) ``A = ψ + φ``, ``B = ψ − φ`` and (2.16) ``φ = (A − B)/2``, defined up to π: the
  branch is chosen nearest a reference roll (gravity's (2.11) roll, or the filter's previous roll).
  At exactly ±90° only ``B`` (or ``A``) is defined, which is the gimbal lock itself; the heading (2.5) computed
  with whichever roll results still gives the right rotation.
  A measured limit of (2.16): near ±90° the roll *angle* is ill-conditioned whatever the sensors (moving roll
  and yaw together by δ rotates the body by only about ``δ·cosθ``), so any attitude error of ε shows up as a
  roll error of about ``ε/cosθ``. With the inclination known, (2.16)'s roll rests on the field as well as on
  gravity (≈10 % lower roll noise than (2.11) at 89.5° with a noisy accelerometer and a clean field, in our
  trials); with the inclination taken from the same sample it is algebraically (2.11)'s roll. The thesis's
  literal ``m̂ / cos ω`` (vertical part kept) is exact only at ±90° and biases the roll elsewhere in the band.

All helpers are total: they never divide by zero (``error_model="numpy"`` in any case) and callers check
inputs with ``vec3_ok`` before use.

All helpers are total: they never divide by zero and callers check inputs with ``vec3_ok`` before use.
"""
from __future__ import annotations

import math

from ._jit import kernel
from ._vecquat import (cross3, dot3, euler_to_quat, quat_mul, quat_rotate, scale3, vec3_ok, wrap_pi,
                       matrix_rows_to_quat)

__all__ = ["gravity_dir", "roll_pitch_from_gravity", "heading_from_mag", "earth_axes_in_body",
           "roll_from_gravity_and_field", "accmag_euler", "track_inclination", "accmag_quat", "accmag_quat_norms",
           "heading_error", "heading_error_sin"]


# --- chapter 2: attitude from single sensors ---------------------------------------------------------

@kernel
def gravity_dir(acc, acc_norm):
    """``ĝ = −f/|f|``: the direction of gravity (earth +z, down) in body components."""
    k = -1.0 / acc_norm
    return (acc[0] * k, acc[1] * k, acc[2] * k)


@kernel
def roll_pitch_from_gravity(g):
    """(2.10), (2.11): ``θ = asin(−ĝx)`` (as atan2, same angle) and ``φ = atan2(ĝy, ĝz)``."""
    pitch = math.atan2(-g[0], math.sqrt(g[1] * g[1] + g[2] * g[2]))
    roll = math.atan2(g[1], g[2])
    return roll, pitch


@kernel
def heading_from_mag(m, roll, pitch, declination_rad):
    """(2.5) tilt-compensated heading, plus the declination (true = magnetic + declination, east positive)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    num = -m[1] * cr + m[2] * sr
    den = m[0] * cp + m[1] * sp * sr + m[2] * sp * cr
    return wrap_pi(math.atan2(num, den) + declination_rad)


@kernel
def earth_axes_in_body(g, m, sin_incl=math.nan):
    """Earth north ``X`` and east ``Y`` axes in body components from ``ĝ`` and the unit field ``m``.

    ``m = cos ω X + sin ω ĝ`` for a field of inclination ω (down positive). With a known ``sin_incl``
    (``sin ω``, e.g. a filter's running estimate) ``X = (m − sin ω ĝ)/cos ω``: the thesis's
    ``M_X = m̂ / cos ω`` with the vertical part removed, so that it is exact at every pitch, not only at
    ±90°; X then carries the field's own information about the attitude. Without it (NaN) ``sin ω = m·ĝ`` of
    this very sample, which makes X the horizontal field exactly orthogonal to ĝ. ``Y = ĝ × X``
    (the thesis's ``F = G × M_X``), both normalised. Returns ``(X, Y, ok)``; ``ok`` is False when the field
    is (nearly) parallel to gravity and carries no heading.
    """
    d = dot3(m, g) if not math.isfinite(sin_incl) else sin_incl
    h = (m[0] - d * g[0], m[1] - d * g[1], m[2] - d * g[2])
    hn = vec3_ok(h)
    if hn <= 1e-6:
        return (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), False
    x = scale3(h, 1.0 / hn)
    y = cross3(g, x)
    yn = vec3_ok(y)
    if yn <= 1e-6:
        return (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), False
    return x, scale3(y, 1.0 / yn), True


@kernel
def roll_from_gravity_and_field(g, m, roll_ref, sin_incl=math.nan):
    """(2.16): roll from gravity and the unit field, on the branch nearest ``roll_ref``. Returns ``(roll, ok)``.

    From (2.15): ``A = atan2(−(c_Yz + c_Xy), −(c_Xz − c_Yy)) = ψ + φ`` (for sinθ < 1) and
    ``B = atan2(c_Yz − c_Xy, c_Xz + c_Yy) = ψ − φ`` (for sinθ > −1); ``φ = (A − B)/2`` modulo π.
    ``sin_incl``: see ``earth_axes_in_body`` (without it the result equals (2.11)'s roll exactly).
    """
    x, y, ok = earth_axes_in_body(g, m, sin_incl)
    if not ok:
        return roll_ref, False
    c_xy, c_xz = x[1], x[2]
    c_yy, c_yz = y[1], y[2]
    # |(2.15) left sides| are 1 − sinθ and 1 + sinθ: at exactly ±90° one of A, B is 0/0, the gimbal lock,
    # where roll and yaw are not separable; keep the reference roll then ((2.5) supplies the yaw).
    if math.hypot(c_yz + c_xy, c_xz - c_yy) < 1e-9 or math.hypot(c_yz - c_xy, c_xz + c_yy) < 1e-9:
        return roll_ref, True
    a = math.atan2(-(c_yz + c_xy), -(c_xz - c_yy))
    b = math.atan2(c_yz - c_xy, c_xz + c_yy)
    roll = 0.5 * (a - b)
    # The halving leaves φ and φ + π: take the one nearest the reference.
    d = wrap_pi(roll - roll_ref)
    if d > 0.5 * math.pi:
        roll -= math.pi
    elif d < -0.5 * math.pi:
        roll += math.pi
    return wrap_pi(roll), True


@kernel
def accmag_euler(acc, mag, declination_rad, switch_pitch_rad, roll_ref, use_ref, sin_incl=math.nan):
    """Roll, pitch, yaw from one accelerometer and magnetometer sample, and which roll formula was used.

    Returns ``(roll, pitch, yaw, branch, ok_acc, ok_mag)``: ``branch`` 1 when |pitch| ≥ ``switch_pitch_rad``
    and (2.16) gave the roll, else 0 ((2.11)). ``use_ref`` False takes gravity's (2.11) roll as the
    (2.16) branch reference, True takes ``roll_ref`` (a filter's previous roll). Without a valid field, yaw is
    0 and ``ok_mag`` False (6D); without a valid accelerometer nothing is defined (``ok_acc`` False).
    ``sin_incl``: the sine of the field's inclination if known (see ``earth_axes_in_body``).
    """
    an = vec3_ok(acc)
    if an == 0.0:
        return 0.0, 0.0, 0.0, 0, False, False
    g = gravity_dir(acc, an)
    roll, pitch = roll_pitch_from_gravity(g)  # (2.10), (2.11)
    mn = vec3_ok(mag)
    if mn == 0.0:
        return roll, pitch, 0.0, 0, True, False
    m = scale3(mag, 1.0 / mn)
    branch = 0
    if abs(pitch) >= switch_pitch_rad:
        ref = roll_ref if use_ref else roll
        r16, ok16 = roll_from_gravity_and_field(g, m, ref, sin_incl)  # (2.16) near ±90°
        if ok16:
            roll = r16
            branch = 1
    yaw = heading_from_mag(m, roll, pitch, declination_rad)  # (2.5)
    return roll, pitch, yaw, branch, True, True


@kernel
def track_inclination(state, i_sin, i_ok, acc, mag, pitch, switch_pitch_rad, dt, tau_s):
    """A running estimate of sin(field inclination) in ``state[i_sin]`` (``state[i_ok]`` 1 once set) for
    (2.16): ``m̂·ĝ`` low-passed with time constant ``tau_s``, learnt only while |pitch| is below the switch
    (where gravity alone is well conditioned), the first usable sample taken as is. Returns the estimate,
    or NaN while there is none (then (2.16) falls back to the sample's own ``m̂·ĝ``)."""
    an = vec3_ok(acc)
    mn = vec3_ok(mag)
    if an > 0.0 and mn > 0.0 and (abs(pitch) < switch_pitch_rad or state[i_ok] == 0.0):
        s_meas = dot3(gravity_dir(acc, an), mag) / mn
        if state[i_ok] == 0.0:
            state[i_sin] = s_meas
            state[i_ok] = 1.0
        elif dt > 0.0 and math.isfinite(dt):
            state[i_sin] += min(dt / tau_s, 1.0) * (s_meas - state[i_sin])
    return state[i_sin] if state[i_ok] != 0.0 else math.nan


@kernel
def accmag_quat(acc, mag, declination_rad):
    """The attitude ``R_y`` of acc and mag as a quaternion, singularity-free (for the PCF's (5.1)).

    The same rotation as (2.10), (2.11), (2.5) — tilt from gravity alone, heading from the horizontal
    field — built from the earth axes in body components (``R`` has rows X, Y, Z = ĝ), so it stays exact
    at ±90° pitch. Returns ``(q, ok_acc, ok_mag)``; without a valid field the heading is 0 (6D).
    """
    return accmag_quat_norms(acc, vec3_ok(acc), mag, vec3_ok(mag), declination_rad)


@kernel
def accmag_quat_norms(acc, an, mag, mn, declination_rad):
    """``accmag_quat`` with the samples' ``vec3_ok`` norms already known (``an``, ``mn``; 0.0: unusable)."""
    if an == 0.0:
        return (1.0, 0.0, 0.0, 0.0), False, False
    g = gravity_dir(acc, an)
    ok_mag = False
    if mn != 0.0:
        x, y, ok_mag = earth_axes_in_body(g, scale3(mag, 1.0 / mn))
    if not ok_mag:
        # Heading 0: X is the body x axis projected on the horizontal plane (or body z at ±90° pitch).
        roll, pitch = roll_pitch_from_gravity(g)
        return euler_to_quat(roll, pitch, 0.0), True, False
    q = matrix_rows_to_quat(x[0], x[1], x[2], y[0], y[1], y[2], g[0], g[1], g[2])
    if declination_rad != 0.0:
        q = quat_mul((math.cos(0.5 * declination_rad), 0.0, 0.0, math.sin(0.5 * declination_rad)), q)
    return q, True, True


@kernel
def heading_error(q, m_unit, declination_rad):
    """Heading error ``δψ`` (rad) of the attitude ``q`` against the unit field ``m_unit`` (body).

    The field seen in the estimated earth frame, ``R(q) m``, points at azimuth ``az``; the true field points
    at the declination, so rotating the estimate by ``δψ = declination − az`` about the earth vertical
    (body vector ``R(q)ᵀ e_z``) aligns them. Tilt errors do not enter. Returns ``(δψ, ok)``; ``ok`` False
    when the field is too close to vertical to carry a heading.
    """
    me = quat_rotate(q, m_unit)
    if me[0] * me[0] + me[1] * me[1] < 0.05 * 0.05:
        return 0.0, False
    return wrap_pi(declination_rad - math.atan2(me[1], me[0])), True


@kernel
def heading_error_sin(q, m_unit, declination_rad):
    """``sin δψ`` of ``heading_error`` (the same ``ok``), without the angle: with the field's azimuth in the
    estimated earth frame, ``sin(declination − az) = sin(decl)·cos(az) − cos(decl)·sin(az)``, no atan2 or
    wrapping (and no trigonometry at all for a zero declination). Returns ``(sin δψ, ok)``."""
    me = quat_rotate(q, m_unit)
    h2 = me[0] * me[0] + me[1] * me[1]
    if h2 < 0.05 * 0.05:
        return 0.0, False
    ih = 1.0 / math.sqrt(h2)
    if declination_rad == 0.0:
        return -me[1] * ih, True
    return (math.sin(declination_rad) * me[0] - math.cos(declination_rad) * me[1]) * ih, True
