"""An IMU model for the simulated experiments: true motion in, the samples an MTi-class sensor would give out.

Per sensor (gyroscope, accelerometer, magnetometer), in this order:

1. sensor dynamics (optional): the chapter-3 models ``G_G`` (3.3), ``G_A`` (3.1), ``G_M`` (3.2) from
   ``estimators.design`` (a preset name such as ``"thesis-mti"`` or a sensor-models file). The thesis
   identified them on the angle each sensor path gives, so they are applied to the motion's angle
   (:func:`angle_through`, exactly, without far poles), and each sensor measures the attitude its path's angle
   gives (``sitl.sim.scenarios``): the accelerometer gravity and the linear acceleration in the frame of
   ``G_A·θ``, the magnetometer the field in that of ``G_M·θ``, the gyro the mean rate of ``G_G·θ`` over its
   interval. A rig residual 1/D (the ``[correction]`` of a sensor-models file, ``thesis-mti-rig``'s D_AG
   (6.1)) is applied to the angle of a tilt (horizontal-axis) motion before G_A and G_G;
2. a bias: a constant initial value (drawn per axis with the given standard deviation, from the seed) plus a
   random walk (bias instability), ``b_k = b_0 + Σ N(0, σ_w² Δt)``;
3. white noise with a density (per √Hz): per-sample standard deviation ``σ = N / √Δt``;
4. saturation at the measurement range (table 3.1: ±5 g, ±300 °/s, ±750 mGauss); clipped samples are flagged.

The earth's magnetic field in NED (``field_ned``) has a strength, an inclination (positive: pointing down,
northern hemisphere) and a declination (east of true north).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal

G_STANDARD = 9.80665  # m/s², for ranges given in g


def field_ned(strength_ut: float, inclination_deg: float, declination_deg: float = 0.0) -> np.ndarray:
    """The earth's magnetic field vector in NED, µT."""
    inc, dec = math.radians(inclination_deg), math.radians(declination_deg)
    return strength_ut * np.array([math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc)])


@dataclass
class ImuModel:
    """Noise, bias, drift, range and dynamics of the three sensors. Defaults: a perfect IMU (``preset("ideal")``)."""

    gyr_noise_rad_s_rthz: float = 0.0  # gyro white-noise density, rad/s/√Hz
    gyr_bias_rad_s: float = 0.0  # standard deviation of the initial gyro bias per axis, rad/s
    gyr_bias_walk_rad_s_rts: float = 0.0  # gyro bias random walk, rad/s/√s
    gyr_range_rad_s: float = math.inf  # ± measurement range, rad/s
    acc_noise_m_s2_rthz: float = 0.0  # accelerometer white-noise density, m/s²/√Hz
    acc_bias_m_s2: float = 0.0  # standard deviation of the initial accelerometer bias per axis, m/s²
    acc_bias_walk_m_s2_rts: float = 0.0  # accelerometer bias random walk, m/s²/√s
    acc_range_m_s2: float = math.inf  # ± measurement range, m/s²
    mag_noise_ut: float = 0.0  # magnetometer white noise per sample (standard deviation), µT
    mag_bias_ut: float = 0.0  # standard deviation of the constant (hard-iron) offset per axis, µT
    mag_range_ut: float = math.inf  # ± measurement range, µT
    sensor_models: str = "ideal"  # G_A, G_M, G_G: an estimators.design preset or a sensor-models file

    @classmethod
    def preset(cls, name: str) -> "ImuModel":
        """``"ideal"`` (a perfect sensor) or ``"mti"`` (MTi-class noise and bias, table 3.1's ranges, ideal dynamics)."""
        if name == "ideal":
            return cls()
        if name == "mti":
            return cls(
                gyr_noise_rad_s_rthz=math.radians(0.05),  # 0.05 °/s/√Hz (MTi datasheet order)
                gyr_bias_rad_s=math.radians(0.2),
                gyr_bias_walk_rad_s_rts=math.radians(0.005),
                gyr_range_rad_s=math.radians(300.0),  # table 3.1
                acc_noise_m_s2_rthz=0.002,
                acc_bias_m_s2=0.02,
                acc_bias_walk_m_s2_rts=0.0005,
                acc_range_m_s2=5.0 * G_STANDARD,  # table 3.1
                mag_noise_ut=0.05,  # 0.5 mGauss
                mag_bias_ut=0.0,
                mag_range_ut=75.0,  # ±750 mGauss, table 3.1
            )
        raise ValueError(f"IMU model preset {name!r}: give one of {PRESETS}")

    def with_overrides(self, **overrides: Any) -> "ImuModel":
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"IMU model has no field {', '.join(unknown)}; fields are {', '.join(sorted(names))}")
        return dataclasses.replace(self, **overrides)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def has_dynamics(self) -> bool:
        return self.sensor_models != "ideal"


PRESETS = ("ideal", "mti")


@dataclass
class ImuOutput:
    gyr_rad_s: np.ndarray
    acc_m_s2: np.ndarray
    mag_ut: np.ndarray
    clipped: np.ndarray  # (N,) bool: any axis of any sensor at its range
    gyr_bias_rad_s: np.ndarray  # (N, 3) the bias actually added
    acc_bias_m_s2: np.ndarray
    info: dict = field(default_factory=dict)


def angle_through(tf, theta_at, t_s: np.ndarray, oversample: int) -> np.ndarray:
    """The angle θ(t) seen through the sensor model ``tf`` (an ``estimators.design.TF``), at the times ``t_s``.

    Exact up to the integration of the model's strictly proper part: ``tf = Q(s) + R(s)/D(s)`` with a
    polynomial Q (G_A's two zeros) applied analytically, ``Σ q_i·θ^(i)`` (θ̇ from the motion, θ̈ by a central
    difference of θ̇ over ±1e-5 s), and R/D (G_M's pole, G_G's integrator, a rig residual) simulated with
    ``scipy.signal.lsim`` on the grid ``t_s`` refined ``oversample`` times, exact for an input linear between
    the points (no far poles, no bilinear warping). ``theta_at(t)`` returns ``(θ, θ̇)`` of the motion; ``t_s``
    must be evenly spaced. The model starts at rest (θ = 0 at the first time, as every scenario does), or in
    the steady state of θ(t_0) when R/D has one."""
    t_s = np.asarray(t_s, dtype=np.float64)
    q, r = np.polydiv(tf.num / tf.den[0], tf.den / tf.den[0])
    q = np.atleast_1d(q)
    th, th1 = theta_at(t_s)
    out = np.zeros_like(th)
    derivs = [th, th1]
    if q.size > 3:
        raise ValueError(f"sensor model {tf.num}/{tf.den}: numerator exceeds the denominator's degree by "
                         f"{q.size - 1}; at most 2 (as G_A (3.1)) is supported")
    if q.size == 3:
        h = 1e-5
        derivs.append((theta_at(t_s + h)[1] - theta_at(t_s - h)[1]) / (2 * h))
    for i, c in enumerate(q[::-1]):
        if c != 0.0:
            out += c * derivs[i]
    r = np.trim_zeros(np.atleast_1d(r), "f")
    if r.size and np.any(r != 0.0):
        den = tf.den / tf.den[0]
        n = t_s.size
        k = max(int(oversample), 1)
        dt = (t_s[-1] - t_s[0]) / (n - 1) if n > 1 else 1.0
        fine = t_s[0] + np.arange((n - 1) * k + 1) * (dt / k)
        u = theta_at(fine)[0]
        a, b, c_, d_ = signal.tf2ss(r, den)
        x0 = np.zeros(a.shape[0])
        if u[0] != 0.0 and abs(den[-1]) > 1e-12:
            x0 = -np.linalg.solve(a, b[:, 0] * u[0])
        _, y, _ = signal.lsim((a, b, c_, d_), u, fine - fine[0], X0=x0, interp=True)
        out += np.atleast_1d(y)[::k]
    return out


def _bias(rng: np.random.Generator, n: int, dt_s: float, sigma0: float, walk: float) -> np.ndarray:
    b0 = rng.normal(0.0, sigma0, size=3) if sigma0 > 0 else np.zeros(3)
    if walk > 0:
        steps = rng.normal(0.0, walk * math.sqrt(dt_s), size=(n, 3))
        steps[0] = 0.0
        return b0 + np.cumsum(steps, axis=0)
    return np.tile(b0, (n, 1))


def measure(model: ImuModel, gyr_rad_s: np.ndarray, acc_m_s2: np.ndarray, mag_ut: np.ndarray, rate_hz: float,
            rng: np.random.Generator) -> ImuOutput:
    """Bias, noise and saturation on true signals already sampled at rate_hz (dynamics come before, on the fine grid)."""
    n = gyr_rad_s.shape[0]
    dt = 1.0 / rate_hz
    bg = _bias(rng, n, dt, model.gyr_bias_rad_s, model.gyr_bias_walk_rad_s_rts)
    ba = _bias(rng, n, dt, model.acc_bias_m_s2, model.acc_bias_walk_m_s2_rts)
    bm = rng.normal(0.0, model.mag_bias_ut, size=3) if model.mag_bias_ut > 0 else np.zeros(3)

    def noise(density_or_sigma: float, per_sample: bool = False) -> np.ndarray:
        if density_or_sigma <= 0:
            return np.zeros((n, 3))
        sigma = density_or_sigma if per_sample else density_or_sigma / math.sqrt(dt)
        return rng.normal(0.0, sigma, size=(n, 3))

    gyr = gyr_rad_s + bg + noise(model.gyr_noise_rad_s_rthz)
    acc = acc_m_s2 + ba + noise(model.acc_noise_m_s2_rthz)
    mag = mag_ut + bm + noise(model.mag_noise_ut, per_sample=True)
    clipped = np.zeros(n, dtype=bool)
    for arr, limit in ((gyr, model.gyr_range_rad_s), (acc, model.acc_range_m_s2), (mag, model.mag_range_ut)):
        if math.isfinite(limit):
            clipped |= (np.abs(arr) >= limit).any(axis=1)
            np.clip(arr, -limit, limit, out=arr)
    return ImuOutput(gyr, acc, mag, clipped, bg, ba, info={"mag_bias_ut": bm})
