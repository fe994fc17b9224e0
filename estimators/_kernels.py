"""Numba-compiled scalar helpers for the estimator kernels.

Quaternions are 4-tuples ``(w, x, y, z)`` and vectors 3-tuples of float64, so the helpers live on the
stack and inline into each estimator's step kernel. They mirror ``estimators.rotations`` (tested
against it) and add the single-sensor attitude of chapter 2 in scalar form:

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
"""
from __future__ import annotations

import math

import numba

#: The decorator of every kernel and helper: compiled, cached on disk, numpy error model (no exceptions
#: from a division in the hot path), GIL released.
#: FAST: LLVM may fuse multiply-adds, use reciprocals and reassociate sums; not the flags that assume no NaN or
#: infinity (``nnan``, ``ninf``: the bad-input checks rely on them) nor ``nsz`` (signed zeros reach atan2).
FAST = {"contract", "arcp", "reassoc"}
kernel = numba.njit(cache=True, error_model="numpy", nogil=True, fastmath=FAST)
#: The same, inlined into its callers by numba (not left to LLVM) — for the few large per-sample blocks that
#: take the state arrays: a real call makes numba count references to each array argument, two atomic
#: operations per array per call, measured at about a tenth of the ACF's step. Costs compile time.
inline_kernel = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always", fastmath=FAST)

TINY = 1e-12  # below this norm a vector carries no direction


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
def quat_from_two_vectors(a, b):
    """The shortest rotation taking unit vector ``a`` onto unit vector ``b`` (any 180° one if opposite)."""
    c = cross3(a, b)
    d = dot3(a, b)
    w = 1.0 + d
    if w < 1e-12:
        # Opposite: rotate 180° about any axis perpendicular to a.
        if abs(a[0]) < 0.9:
            p = cross3(a, (1.0, 0.0, 0.0))
        else:
            p = cross3(a, (0.0, 1.0, 0.0))
        return quat_normalize((0.0, p[0], p[1], p[2]))
    return quat_normalize((w, c[0], c[1], c[2]))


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


@kernel
def wrap_pi(a):
    """Angle wrapped to [−π, π)."""
    x = a + math.pi
    if 0.0 <= x < 2.0 * math.pi:
        return x - math.pi  # the same as below (x % 2π is x exactly here), without the modulo's call
    return x % (2.0 * math.pi) - math.pi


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


# --- the common state header and output of the estimator kernels (see estimators.base) ---------------

S_Q = 0        # state[0:4]: attitude quaternion, NED from FRD body
S_INIT = 4     # state[4]: 1.0 once aligned
S_BIAS = 5     # state[5:8]: gyro bias estimate, rad/s
S_RATES = 8    # state[8:11]: last bias-corrected body rates, rad/s (held over a bad gyro sample)
S_HEADER = 11  # estimator-specific state starts here

O_Q = 0        # out[0:4] quaternion
O_EUL = 4      # out[4:7] roll, pitch, yaw
O_RATES = 7    # out[7:10] body rates
O_SIZE = 10


@kernel
def state_quat(state):
    return (state[S_Q], state[S_Q + 1], state[S_Q + 2], state[S_Q + 3])


@kernel
def set_state_quat(state, q):
    state[S_Q] = q[0]
    state[S_Q + 1] = q[1]
    state[S_Q + 2] = q[2]
    state[S_Q + 3] = q[3]


@kernel
def write_output(state, out):
    """The header's attitude, its ZYX Euler angles and the held rates into ``out`` (O_SIZE,)."""
    q = state_quat(state)
    out[O_Q] = q[0]
    out[O_Q + 1] = q[1]
    out[O_Q + 2] = q[2]
    out[O_Q + 3] = q[3]
    e = quat_to_euler(q)
    out[O_EUL] = e[0]
    out[O_EUL + 1] = e[1]
    out[O_EUL + 2] = e[2]
    out[O_RATES] = state[S_RATES]
    out[O_RATES + 1] = state[S_RATES + 1]
    out[O_RATES + 2] = state[S_RATES + 2]



@kernel
def write_output_euler(state, e, out):
    """``write_output`` with the Euler angles ``e`` of the header's attitude already computed."""
    for j in range(4):
        out[O_Q + j] = state[S_Q + j]
    out[O_EUL] = e[0]
    out[O_EUL + 1] = e[1]
    out[O_EUL + 2] = e[2]
    for j in range(3):
        out[O_RATES + j] = state[S_RATES + j]


@kernel
def write_output_row(state, e, out, i):
    """``write_output_euler`` into row ``i`` of an (N, O_SIZE) output (no row view: no reference counting)."""
    for j in range(4):
        out[i, O_Q + j] = state[S_Q + j]
    out[i, O_EUL] = e[0]
    out[i, O_EUL + 1] = e[1]
    out[i, O_EUL + 2] = e[2]
    for j in range(3):
        out[i, O_RATES + j] = state[S_RATES + j]

GYRO_MAX_RAD_S = 1e3  # no gyro reads more (≈ 57 000 °/s): anything beyond is a corrupt sample


@kernel
def gyro_ok(gyr, dt):
    """True when the gyro sample and the interval allow a propagation (finite and below GYRO_MAX_RAD_S
    on every axis, dt > 0 and finite)."""
    return (abs(gyr[0]) < GYRO_MAX_RAD_S and abs(gyr[1]) < GYRO_MAX_RAD_S and abs(gyr[2]) < GYRO_MAX_RAD_S
            and dt > 0.0 and math.isfinite(dt))


@kernel
def corrected_rates(state, gyr):
    """Bias-corrected body rates ``ω − b̂``, stored as the held output rates."""
    w = (gyr[0] - state[S_BIAS], gyr[1] - state[S_BIAS + 1], gyr[2] - state[S_BIAS + 2])
    state[S_RATES] = w[0]
    state[S_RATES + 1] = w[1]
    state[S_RATES + 2] = w[2]
    return w


@kernel
def align(state, acc, mag, declination_rad):
    """Initial alignment ((2.10), (2.11), (2.5) through ``accmag_quat``) if the accelerometer is valid.

    Returns True when aligned (the header's S_INIT set).
    """
    q, ok_acc, ok_mag = accmag_quat(acc, mag, declination_rad)
    if not ok_acc:
        return False
    set_state_quat(state, q)
    state[S_INIT] = 1.0
    return True
