"""The thesis's chapter-6 experiments as simulated motions, returned as `Recording`s (``scenario:NAME?k=v&...``).

Each scenario is exact kinematics: the platform's attitude is an analytic function of time (a rotation about
one earth-fixed axis by an angle profile with analytic first and second derivatives, after a fixed initial
attitude), and so is the sensor's position. From them:

- body rates: for ``q_P(t) = Exp(a·θ(t)) ⊗ q_0``, the earth-frame rate is ``a·θ̇``, the body rate
  ``ω_P = R_Pᵀ a θ̇`` (exact, no differentiation);
- specific force ``f = Rᵀ(p̈ − g)``, ``g = (0, 0, +g)`` NED: the rail's linear acceleration, and on the
  turntable the centripetal ``−R ψ̇² e_r`` and tangential ``R ψ̈ e_ψ`` terms of (6-2);
- the magnetic field ``m = Rᵀ m_ned`` (strength, inclination, declination: ``sitl.sim.imu_model.field_ned``).

Frames: the platform P is FRD and level at rest, heading north (``yaw_deg`` turns the whole rig); the
sensor's body frame B is P tilted by a table-6.2 state (``tilt``, ``tilt_deg``, see ``tilt_quat``); the
sensor frame S is B through the mounting (``mounting``, default ``z-up``: an MTi, whose z points up, like
the thesis's sensor). The IMU arrays are in S, ``q_body_from_sensor`` is the mounting, and the reference is
the true ``q_ned_from_S``. Samples then go through ``sitl.sim.imu_model`` (noise, bias, drift, saturation,
optional sensor dynamics G_A, G_M, G_G, applied to the motion's angle, see ``sampled_signals``; each gyro
sample is the mean rate over the interval that ends at its time stamp). Motion starts after ``rest_s`` at
rest, so estimators can align first; ``movement`` marks the samples after it. Every value comes from the seed:
the same spec gives the same recording.

Common parameters (any scenario): ``duration_s``, ``rate_hz`` (100), ``seed`` (0), ``imu`` (``mti`` or
``ideal``), ``sensor_models`` (``ideal``, ``thesis-mti`` or a sensor-models file), ``tilt`` (``001``),
``tilt_deg`` (0), ``yaw_deg`` (0), ``mounting`` (``z-up``), ``rest_s`` (2), ``field_ut`` (50),
``inclination_deg`` (35), ``declination_deg`` (0), ``gravity_m_s2`` (9.81), ``oversample`` (10: the
refinement of the sample grid on which a sensor model's poles are integrated), and any
``sitl.sim.imu_model.ImuModel`` field (e.g. ``gyr_bias_rad_s=0``) to override the IMU preset.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any, Callable
from urllib.parse import parse_qsl

import numpy as np

from estimators.rotations import (
    euler_to_quat,
    parse_mounting,
    quat_conj,
    quat_exp,
    quat_from_axis_angle,
    quat_log,
    quat_mul,
    quat_rotate,
)
from sitl.sim import imu_model
from sitl.recording import Recording, RecordingError

log = logging.getLogger(__name__)

AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}
#: Table 6.2: tilt axis sets (x-y-z) and angles of the external-acceleration experiments.
TILT_STATES = ("001", "010", "011", "100", "101")
TILT_ANGLES_DEG = (0.0, 30.0, 60.0, 90.0)
EXTERNAL_ACCELERATION = (
    "shake", "accel-decel", "turntable-r10-v60", "turntable-r20-v30", "turntable-r20-v60",
    "turntable-sine-0.2", "turntable-sine-0.4",
)


def tilt_quat(state: str, angle_deg: float) -> np.ndarray:
    """The sensor body's tilt on the platform, table 6.2 (body axes, FRD; rotations intrinsic).

    ``001``/``010``/``100``: about the body z/y/x axis by the angle; ``011``/``101``: first 30° about body z,
    then about the (new) body y/x axis by the angle.
    """
    a = math.radians(angle_deg)
    if state == "001":
        return quat_from_axis_angle(AXES["z"], a)
    if state == "010":
        return quat_from_axis_angle(AXES["y"], a)
    if state == "100":
        return quat_from_axis_angle(AXES["x"], a)
    if state == "011":
        return quat_mul(quat_from_axis_angle(AXES["z"], math.radians(30.0)), quat_from_axis_angle(AXES["y"], a))
    if state == "101":
        return quat_mul(quat_from_axis_angle(AXES["z"], math.radians(30.0)), quat_from_axis_angle(AXES["x"], a))
    raise RecordingError(f"tilt={state!r}: table 6.2 has the states {', '.join(TILT_STATES)}")


# ------------------------------------------------------------------------------------------ angle profiles
# Each returns (value, first derivative, second derivative) as arrays over t.
def _rise(tau: np.ndarray, ramp_s: float):
    """Raised-cosine rise from 0 (τ ≤ 0) to 1 (τ ≥ ramp_s), with its derivatives."""
    tau = np.asarray(tau, dtype=np.float64)
    if ramp_s <= 0:
        r = (tau >= 0).astype(np.float64)
        return r, np.zeros_like(tau), np.zeros_like(tau)
    u = np.clip(tau / ramp_s, 0.0, 1.0)
    inside = (tau > 0) & (tau < ramp_s)
    r = 0.5 * (1.0 - np.cos(math.pi * u))
    r1 = np.where(inside, 0.5 * math.pi / ramp_s * np.sin(math.pi * u), 0.0)
    r2 = np.where(inside, 0.5 * (math.pi / ramp_s) ** 2 * np.cos(math.pi * u), 0.0)
    return r, r1, r2


def _window(tau: np.ndarray, length_s: float, ramp_s: float):
    """Rise over ramp_s from τ = 0, fall over ramp_s before τ = length_s (no fall for an infinite length)."""
    a, a1, a2 = _rise(tau, ramp_s)
    if not math.isfinite(length_s):
        return a, a1, a2
    b, b1, b2 = _rise(length_s - tau, ramp_s)  # d/dτ of b(L − τ) = −b'
    return a * b, a1 * b - a * b1, a2 * b - 2 * a1 * b1 + a * b2


def _windowed_sine(tau: np.ndarray, amp: float, freq_hz: float, length_s: float, ramp_s: float):
    w = 2.0 * math.pi * freq_hz
    e, e1, e2 = _window(tau, length_s, ramp_s)
    s, c = np.sin(w * tau), np.cos(w * tau)
    return amp * e * s, amp * (e1 * s + e * w * c), amp * (e2 * s + 2 * e1 * w * c - e * w * w * s)


def _ramped_rate(tau: np.ndarray, rate: float, ramp_s: float):
    """Angle of a constant rate reached by a raised-cosine spin-up over ramp_s: ψ, ψ̇, ψ̈."""
    tau = np.asarray(tau, dtype=np.float64)
    r, r1, _ = _rise(tau, ramp_s)
    if ramp_s > 0:
        tc = np.clip(tau, 0.0, ramp_s)
        during = 0.5 * (tc - ramp_s / math.pi * np.sin(math.pi * tc / ramp_s))
        angle = np.where(tau >= ramp_s, 0.5 * ramp_s + (tau - ramp_s), during)
    else:
        angle = np.clip(tau, 0.0, None)
    return rate * angle, rate * r, rate * r1


# ------------------------------------------------------------------------------------------ motions
@dataclass
class Motion:
    """Analytic platform motion: q_P = Exp(axis·θ) ⊗ q0; sensor position p and acceleration p̈ in NED."""

    axis: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    q0: np.ndarray
    pos_ned_m: np.ndarray
    acc_ned_m_s2: np.ndarray


def _still(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((t.shape[0], 3)), np.zeros((t.shape[0], 3))


def _axis(p: dict) -> np.ndarray:
    try:
        return AXES[str(p["axis"]).lower()]
    except KeyError:
        raise RecordingError(f"axis={p['axis']!r}: give x, y or z (the platform's level axes, FRD)") from None


def _static(t, p) -> Motion:
    q0 = euler_to_quat(np.radians([p["roll_deg"], p["pitch_deg"], 0.0]))
    pos, acc = _still(t)
    z = np.zeros_like(t)
    return Motion(AXES["z"], z, z, q0, pos, acc)


def _sine(t, p) -> Motion:
    ramp = p["ramp_cycles"] / p["freq_hz"]
    th, th1, _ = _windowed_sine(t - p["rest_s"], math.radians(p["amp_deg"]), p["freq_hz"], math.inf, ramp)
    pos, acc = _still(t)
    return Motion(_axis(p), th, th1, np.array([1.0, 0, 0, 0]), pos, acc)


def _sweep_segments(p) -> list[tuple[float, float, float]]:
    """(start_s, length_s, freq_hz) of each stepped-sine segment."""
    out, start = [], p["rest_s"]
    for f in p["freqs_hz"]:
        length = p["cycles"] / f
        out.append((start, length, f))
        start += length + p["gap_s"]
    return out


def _sweep(t, p) -> Motion:
    th = np.zeros_like(t)
    th1 = np.zeros_like(t)
    amp = math.radians(p["amp_deg"])
    for start, length, f in _sweep_segments(p):
        a, a1, _ = _windowed_sine(t - start, amp, f, length, 1.0 / f)
        inside = (t >= start) & (t <= start + length)
        th += np.where(inside, a, 0.0)
        th1 += np.where(inside, a1, 0.0)
    pos, acc = _still(t)
    return Motion(_axis(p), th, th1, np.array([1.0, 0, 0, 0]), pos, acc)


def _dual_axis(t, p) -> Motion:
    # Section 6.4: the sensor tilted 20° about the fixed X axis, the platform swinging ±10° about fixed Y.
    ramp = p["ramp_cycles"] / p["freq_hz"]
    th, th1, _ = _windowed_sine(t - p["rest_s"], math.radians(p["amp_deg"]), p["freq_hz"], math.inf, ramp)
    pos, acc = _still(t)
    q0 = quat_from_axis_angle(AXES["x"], math.radians(p["tilt_x_deg"]))
    return Motion(AXES["y"], th, th1, q0, pos, acc)


def _steps(t, p) -> Motion:
    # Section 6.5: steps of each amplitude and back to 0, each held hold_s, moved by the servo in rise_s.
    th = np.zeros_like(t)
    th1 = np.zeros_like(t)
    level, k, start = 0.0, 0, p["rest_s"]
    amps = [math.radians(a) for a in p["amps_deg"]]
    while start < t[-1] + 1.0 and amps:
        target = amps[(k // 2) % len(amps)] if k % 2 == 0 else 0.0
        r, r1, _ = _rise(t - start, p["rise_s"])
        th += (target - level) * r
        th1 += (target - level) * r1
        level, k, start = target, k + 1, start + p["hold_s"]
    pos, acc = _still(t)
    return Motion(_axis(p), th, th1, np.array([1.0, 0, 0, 0]), pos, acc)


def _shake(t, p) -> Motion:
    # Section 6.6.1: the rail's continuous 2.5 Hz sine along the fixed X axis (north).
    ramp = p["ramp_cycles"] / p["freq_hz"]
    x, _, x2 = _windowed_sine(t - p["rest_s"], p["amp_m"], p["freq_hz"], math.inf, ramp)
    z = np.zeros_like(t)
    pos = np.column_stack([x, z, z])
    acc = np.column_stack([x2, z, z])
    return Motion(AXES["z"], z, z, np.array([1.0, 0, 0, 0]), pos, acc)


def _accel_profile(p) -> list[tuple[float, float]]:
    """(duration_s, acceleration) segments of one out-and-back cycle on the rail."""
    a, ta, tc, td = p["accel_m_s2"], p["accel_s"], p["cruise_s"], p["dwell_s"]
    out = [(ta, a), (tc, 0.0), (ta, -a), (td, 0.0)]
    return out + [(d, -x) for d, x in out]


def _accel_decel(t, p) -> Motion:
    # Section 6.6.1: constant acceleration, cruise, constant deceleration, dwell; then back; repeated.
    segments = _accel_profile(p)
    starts, accs, x0s, v0s = [], [], [], []
    time, x, v = p["rest_s"], 0.0, 0.0
    while time < t[-1] + 1.0:
        for d, a in segments:
            starts.append(time)
            accs.append(a)
            x0s.append(x)
            v0s.append(v)
            x += v * d + 0.5 * a * d * d
            v += a * d
            time += d
    starts_a = np.array(starts)
    i = np.searchsorted(starts_a, t, side="right") - 1
    moving = i >= 0
    ii = np.clip(i, 0, None)
    tau = t - starts_a[ii]
    a_t = np.where(moving, np.array(accs)[ii], 0.0)
    x_t = np.where(moving, np.array(x0s)[ii] + np.array(v0s)[ii] * tau + 0.5 * a_t * tau**2, 0.0)
    z = np.zeros_like(t)
    return Motion(AXES["z"], z, z, np.array([1.0, 0, 0, 0]), np.column_stack([x_t, z, z]),
                  np.column_stack([a_t, z, z]))


def _on_turntable(t, psi, psi1, psi2, radius_m) -> Motion:
    # (6-2) with r constant: a = −r ψ̇² e_r + r ψ̈ e_ψ; the table turns about the down axis.
    c, s = np.cos(psi), np.sin(psi)
    z = np.zeros_like(t)
    pos = radius_m * np.column_stack([c, s, z])
    acc = radius_m * (psi2[:, None] * np.column_stack([-s, c, z]) - (psi1**2)[:, None] * np.column_stack([c, s, z]))
    return Motion(AXES["z"], psi, psi1, np.array([1.0, 0, 0, 0]), pos, acc)


def _turntable(t, p) -> Motion:
    psi, psi1, psi2 = _ramped_rate(t - p["rest_s"], math.radians(p["rate_deg_s"]), p["ramp_s"])
    return _on_turntable(t, psi, psi1, psi2, p["radius_m"])


def _turntable_sine(t, p) -> Motion:
    ramp = p["ramp_cycles"] / p["freq_hz"]
    psi, psi1, psi2 = _windowed_sine(t - p["rest_s"], math.radians(p["amp_deg"]), p["freq_hz"], math.inf, ramp)
    return _on_turntable(t, psi, psi1, psi2, p["radius_m"])


# ------------------------------------------------------------------------------------------ registry
@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    motion: Callable[[np.ndarray, dict], Motion]
    defaults: dict


COMMON: dict[str, Any] = {
    "duration_s": 20.0, "rate_hz": 100.0, "seed": 0, "imu": "mti", "sensor_models": "ideal",
    "tilt": "001", "tilt_deg": 0.0, "yaw_deg": 0.0, "mounting": "z-up", "rest_s": 2.0,
    "field_ut": 50.0, "inclination_deg": 35.0, "declination_deg": 0.0, "gravity_m_s2": 9.81, "oversample": 10,
}

SCENARIOS: dict[str, Scenario] = {}


def _register(name: str, description: str, motion, **defaults) -> None:
    SCENARIOS[name] = Scenario(name, description, motion, defaults)


_register("static", "the sensor at rest, at roll_deg/pitch_deg (and yaw_deg)", _static,
          roll_deg=0.0, pitch_deg=0.0, duration_s=10.0)
_register("sine", "6.3 single-axis sine: ±amp_deg at freq_hz about axis (rotary table)", _sine,
          axis="y", freq_hz=0.5, amp_deg=10.0, ramp_cycles=1.0)
_register("sweep", "6.3 stepped sine ±amp_deg over freqs_hz, `cycles` each (for identification)", _sweep,
          axis="y", freqs_hz=(0.1, 0.2, 0.3, 0.5, 1.0, 2.0), cycles=4.0, amp_deg=10.0, gap_s=1.0, duration_s=0.0)
_register("dual-axis", "6.4 dual-axis: tilted tilt_x_deg about fixed X, ±amp_deg sine about fixed Y", _dual_axis,
          tilt_x_deg=20.0, amp_deg=10.0, freq_hz=0.3, ramp_cycles=1.0)
_register("steps", "6.5 step rotations of amps_deg about axis and back, each held hold_s", _steps,
          axis="y", amps_deg=(10.0, 20.0, 30.0), hold_s=4.0, rise_s=0.2, duration_s=30.0)
_register("shake", "6.6.1 linear rail: 2.5 Hz sine of amp_m along X (vibration)", _shake,
          freq_hz=2.5, amp_m=0.02, ramp_cycles=2.0)
_register("accel-decel", "6.6.1 linear rail: constant acceleration, cruise, deceleration, and back", _accel_decel,
          accel_m_s2=2.0, accel_s=0.3, cruise_s=0.1, dwell_s=1.0, duration_s=20.0)
_register("turntable", "6.6.2 turntable at radius_m, constant rate_deg_s after a spin-up of ramp_s", _turntable,
          radius_m=0.1, rate_deg_s=60.0, ramp_s=1.0, duration_s=30.0)
_register("turntable-r10-v60", "6.6.2 turntable, R = 10 cm at 60 °/s", _turntable,
          radius_m=0.1, rate_deg_s=60.0, ramp_s=1.0, duration_s=30.0)
_register("turntable-r20-v30", "6.6.2 turntable, R = 20 cm at 30 °/s", _turntable,
          radius_m=0.2, rate_deg_s=30.0, ramp_s=1.0, duration_s=30.0)
_register("turntable-r20-v60", "6.6.2 turntable, R = 20 cm at 60 °/s", _turntable,
          radius_m=0.2, rate_deg_s=60.0, ramp_s=1.0, duration_s=30.0)
_register("turntable-sine", "6.6.2 sinusoidal turntable: ±amp_deg at freq_hz, radius_m", _turntable_sine,
          radius_m=0.2, freq_hz=0.2, amp_deg=90.0, ramp_cycles=1.0, duration_s=30.0)
_register("turntable-sine-0.2", "6.6.2 sinusoidal turntable, R = 20 cm at 0.2 Hz", _turntable_sine,
          radius_m=0.2, freq_hz=0.2, amp_deg=90.0, ramp_cycles=1.0, duration_s=30.0)
_register("turntable-sine-0.4", "6.6.2 sinusoidal turntable, R = 20 cm at 0.4 Hz", _turntable_sine,
          radius_m=0.2, freq_hz=0.4, amp_deg=90.0, ramp_cycles=1.0, duration_s=30.0)


def list_scenarios() -> list[tuple[str, str]]:
    """(name, one-line description) of every registered scenario."""
    return [(s.name, s.description) for s in SCENARIOS.values()]


def table_6_2(name: str, **params: Any) -> list[str]:
    """The inputs of one experiment over table 6.2's tilt states: ``scenario:NAME?tilt=..&tilt_deg=..``."""
    if name not in SCENARIOS:
        raise RecordingError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    extra = "".join(f"&{k}={_format(v)}" for k, v in params.items())
    return [f"scenario:{name}?tilt={s}&tilt_deg={a:g}{extra}" for s in TILT_STATES for a in TILT_ANGLES_DEG]


def _format(v: Any) -> str:
    return ",".join(f"{x:g}" for x in v) if isinstance(v, tuple) else str(v)


def _convert(key: str, text: str, default: Any, scenario: str) -> Any:
    try:
        if isinstance(default, bool):
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if isinstance(default, int):
            return int(text)
        if isinstance(default, float):
            return float(text)
        if isinstance(default, tuple):
            return tuple(float(x) for x in text.split(",") if x.strip())
        return text
    except ValueError:
        kind = "a list of numbers like 0.1,0.5" if isinstance(default, tuple) else type(default).__name__
        raise RecordingError(f"scenario {scenario}: {key}={text!r} is not {kind} (default {_format(default)})") from None


def parse_spec(spec: str) -> tuple[Scenario, dict, dict]:
    """``NAME?k=v&...`` → (scenario, its parameters, IMU-model overrides), with defaults filled in."""
    name, _, query = spec.partition("?")
    name = name.strip()
    if name not in SCENARIOS:
        raise RecordingError(
            f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)} (acf-bridge replay --list-scenarios)"
        )
    sc = SCENARIOS[name]
    params = {**COMMON, **sc.defaults}
    imu_fields = {f.name: f.default for f in dataclasses.fields(imu_model.ImuModel)}
    imu_overrides: dict[str, Any] = {}
    for key, text in parse_qsl(query.replace("&amp;", "&"), keep_blank_values=True, strict_parsing=False):
        if key in params:
            params[key] = _convert(key, text, params[key], name)
        elif key in imu_fields:
            imu_overrides[key] = _convert(key, text, imu_fields[key], name)
        else:
            raise RecordingError(
                f"scenario {name}: unknown parameter {key!r}; valid: {', '.join(sorted(params))}, "
                f"or an IMU-model field ({', '.join(sorted(imu_fields))})"
            )
    if params["rate_hz"] <= 0 or params["oversample"] < 1 or params["rest_s"] < 0:
        raise RecordingError(f"scenario {name}: rate_hz must be > 0, oversample ≥ 1 and rest_s ≥ 0")
    if name == "sweep" and params["duration_s"] <= 0:
        last_start, last_len, _ = _sweep_segments(params)[-1]
        params["duration_s"] = last_start + last_len + 1.0
    if params["duration_s"] <= 0:
        raise RecordingError(f"scenario {name}: duration_s must be > 0")
    return sc, params, imu_overrides


@dataclass
class Truth:
    q_ned_from_body: np.ndarray
    q_ned_from_sensor: np.ndarray
    gyr_sensor_rad_s: np.ndarray
    acc_sensor_m_s2: np.ndarray
    mag_sensor_ut: np.ndarray
    gyr_body_rad_s: np.ndarray
    pos_ned_m: np.ndarray
    acc_ned_m_s2: np.ndarray


def _sensor_quats(p: dict, axis: np.ndarray, theta: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """``q_ned_from_S`` for the platform angle ``theta`` (the rig's constant rotations: yaw, tilt, mounting)."""
    q_p = quat_mul(quat_exp(axis[None, :] * theta[:, None]), q0)
    q_p = quat_mul(quat_from_axis_angle(AXES["z"], math.radians(p["yaw_deg"])), q_p)
    q_b = quat_mul(q_p, tilt_quat(str(p["tilt"]), p["tilt_deg"]))
    return quat_mul(q_b, _mounting(p))


def _mounting(p: dict) -> np.ndarray:
    try:
        return parse_mounting(str(p["mounting"]))
    except ValueError as exc:
        raise RecordingError(f"mounting={p['mounting']!r}: {exc}") from exc


def true_signals(sc: Scenario, p: dict, t: np.ndarray) -> Truth:
    """The exact sensor signals (no IMU errors, instantaneous values) of scenario sc with parameters p at times t."""
    m = sc.motion(t, p)
    q_p = quat_mul(quat_exp(m.axis[None, :] * m.theta[:, None]), m.q0)
    w_p = quat_rotate(quat_conj(q_p), m.axis[None, :] * m.theta_dot[:, None])
    q_yaw = quat_from_axis_angle(AXES["z"], math.radians(p["yaw_deg"]))  # turns the whole rig
    q_p = quat_mul(q_yaw, q_p)
    pos = quat_rotate(q_yaw, m.pos_ned_m)
    acc = quat_rotate(q_yaw, m.acc_ned_m_s2)
    q_tilt = tilt_quat(str(p["tilt"]), p["tilt_deg"])
    q_b = quat_mul(q_p, q_tilt)
    w_b = quat_rotate(quat_conj(q_tilt), w_p)
    q_bs = _mounting(p)
    q_s = quat_mul(q_b, q_bs)
    w_s = quat_rotate(quat_conj(q_bs), w_b)
    g = np.array([0.0, 0.0, p["gravity_m_s2"]])
    f_s = quat_rotate(quat_conj(q_s), acc - g)  # specific force f = Rᵀ(a − g)
    m_ned = imu_model.field_ned(p["field_ut"], p["inclination_deg"], p["declination_deg"])
    m_s = quat_rotate(quat_conj(q_s), np.broadcast_to(m_ned, f_s.shape))
    return Truth(q_b, q_s, w_s, f_s, m_s, w_b, pos, acc)


def sampled_signals(sc: Scenario, p: dict, models, rate_hz: float, n: int) -> tuple[Truth, np.ndarray, np.ndarray,
                                                                                      np.ndarray]:
    """The truth at ``t_k = k/rate`` and the error-free samples ``(gyr, acc, mag)`` a sensor with ``models``
    (``estimators.design.SensorModels``) gives there.

    Sample timing (docs/architecture.md): the accelerometer and magnetometer sample the instant ``t_k``; the gyro
    sample ``k`` is the mean rate over ``(t_{k−1}, t_k]``, ``Log(q_{k−1}⁻¹ ⊗ q_k)/T`` of its path's attitude (exact
    for these single-axis motions, whose rate keeps its body direction), which is what the estimators integrate
    over the interval ending at sample k. Sensor dynamics act on the motion's angle θ (``imu_model.angle_through``):
    each sensor measures the attitude of its path's angle; on a tilt (horizontal-axis) motion a rig residual 1/D
    (the models' ``correction``) acts on θ before them. The reference stays the true θ."""
    t_ext = np.arange(-1, n) / rate_hz  # t_{−1} … t_{n−1}
    m = sc.motion(t_ext, p)
    truth = true_signals(sc, p, t_ext[1:])
    m_ned = imu_model.field_ned(p["field_ut"], p["inclination_deg"], p["declination_deg"])
    g = np.array([0.0, 0.0, p["gravity_m_s2"]])

    def theta_at(tt):
        mm = sc.motion(tt, p)
        return mm.theta, mm.theta_dot

    tilt_motion = abs(m.axis[2]) < 0.5
    residual = models.attitude_residual() if (tilt_motion and models.has_correction) else None

    def path(tf):
        tf = tf * residual if residual is not None else tf
        if tf.num.size == 1 and tf.den.size == 1 and tf.num[0] == tf.den[0]:
            return m.theta
        if not np.any(m.theta):
            return m.theta
        return imu_model.angle_through(tf, theta_at, t_ext, int(p["oversample"]))

    q_g = _sensor_quats(p, m.axis, path(models.gyro), m.q0)
    q_a = _sensor_quats(p, m.axis, path(models.acc)[1:], m.q0)
    q_m = _sensor_quats(p, m.axis, path(models.mag)[1:], m.q0)
    gyr = quat_log(quat_mul(quat_conj(q_g[:-1]), q_g[1:])) * rate_hz
    acc = quat_rotate(quat_conj(q_a), truth.acc_ned_m_s2 - g)
    mag = quat_rotate(quat_conj(q_m), np.broadcast_to(m_ned, acc.shape))
    return truth, gyr, acc, mag


def generate(spec: str) -> Recording:
    """The Recording of ``NAME?k=v&...`` (the part after ``scenario:``)."""
    sc, p, overrides = parse_spec(spec)
    try:
        model = imu_model.ImuModel.preset(str(p["imu"])).with_overrides(sensor_models=str(p["sensor_models"]), **overrides)
    except ValueError as exc:
        raise RecordingError(f"scenario {sc.name}: {exc}") from exc
    rate = float(p["rate_hz"])
    n = int(round(p["duration_s"] * rate))
    if n < 2:
        raise RecordingError(f"scenario {sc.name}: duration_s × rate_hz gives {n} samples; give at least 2")
    t = np.arange(n) / rate
    try:
        from estimators.design import load_sensor_models

        models = load_sensor_models(model.sensor_models)
        truth, gyr, acc, mag = sampled_signals(sc, p, models, rate, n)
    except ValueError as exc:
        raise RecordingError(f"scenario {sc.name}: sensor_models={model.sensor_models!r}: {exc}") from exc
    out = imu_model.measure(model, gyr, acc, mag, rate, np.random.default_rng(int(p["seed"])))
    if out.clipped.any():
        log.info("scenario %s: %d sample(s) at the sensor range", sc.name, int(out.clipped.sum()))
    name = "scenario-" + sc.name
    return Recording(
        name=name,
        t_s=t,
        gyr_rad_s=out.gyr_rad_s,
        acc_m_s2=out.acc_m_s2,
        mag=out.mag_ut,
        mag_unit="uT",
        q_body_from_sensor=parse_mounting(str(p["mounting"])),
        ref_quat_wxyz=truth.q_ned_from_sensor,
        movement=t >= p["rest_s"],
        rate_hz=rate,
        meta={
            "format": "scenario",
            "t0_s": 0.0,
            "scenario": sc.name,
            "spec": spec,
            "description": sc.description,
            "params": p,
            "imu_model": model.as_dict(),
            "reference": "truth",
            "clipped": out.clipped,
            "truth": {
                "q_ned_from_body": truth.q_ned_from_body,
                "gyr_body_rad_s": truth.gyr_body_rad_s,
                "pos_ned_m": truth.pos_ned_m,
                "acc_ned_m_s2": truth.acc_ned_m_s2,
                "gyr_bias_rad_s": out.gyr_bias_rad_s,
                "acc_bias_m_s2": out.acc_bias_m_s2,
            },
        },
    )
