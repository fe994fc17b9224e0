"""System identification of chapter 3: each sensor path's frequency response from a sine sweep.

The thesis swept a rotary table against an optical encoder and fitted, per sensor path, the transfer
function from the true angle to the angle computed from that sensor alone:

- (3.1) accelerometer attitude ``G_A(s) = (a·s + 1)(b·s + 1)``   (roll/pitch from gravity, (2.10), (2.11))
- (3.2) magnetometer heading   ``G_M(s) = ω_M / (s + ω_M)``     (tilt-compensated heading, (2.5))
- (3.3) gyroscope attitude     ``G_G(s) = (s + c) / s``          (the integrated body rate, (2.18))

Here, from one recording of a single-axis sweep (roll, pitch or yaw) with a reference angle:

1. the sensor angles are computed in the FRD body frame: A from the accelerometer, M from the magnetometer
   (tilt-compensated with A's roll and pitch), G by summing the body rate about the swept axis (each gyro
   sample is the mean rate over the interval before it: docs/architecture.md);
2. each path's response ``H(jω)``: for a stepped sine (the ``sweep`` scenario, or ``freqs_hz`` given:
   ``--freqs-hz``) by a
   least-squares sine fit of the reference and of the sensor angle at each known frequency over the whole
   cycles of its segment (offset and trend fitted away: a gyro bias ramp), so every frequency of the sweep is
   seen whatever its place in the recording; otherwise (a chirp) Welch's averaged cross-spectra, kept where
   the coherence is high and the reference moves;
3. the chapter-3 forms are fitted by weighted *linear* least squares on their polynomial coefficients, relative
   error ``Σ |H − G(jω)|² / |H|²``: ``G_A = a₂s² + a₁s + 1`` (``Re H − 1 = −a₂ω²``, ``Im H = a₁ω``), ``G_M = 1/(d₁s
   + 1)`` (``1/H − 1 = d₁·jω``), ``G_G = 1 + c/s`` (``H − 1 = c/(jω)``), well conditioned where the time
   constants of a product form are not (``τ₁, τ₂`` are reported from ``a₁, a₂`` when real). For the gyro without
   known frequencies c is fitted in time instead, ``G − ref = c·∫ref + bias ramp``.

The result is a ``SensorModels`` (``estimators.design``) written as a sensor-models file, which
``acf-bridge design`` and the daemon read. Paths the sweep does not excite (the magnetometer in a roll sweep,
the accelerometer in a yaw sweep) keep the model they had (ideal, or the one in ``base``).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import optimize, signal

log = logging.getLogger(__name__)

AXES = ("roll", "pitch", "yaw")


@dataclass
class PathResponse:
    """One sensor path's measured response and its fit."""

    model: str  # "G_A", "G_M" or "G_G"
    w_rad_s: np.ndarray
    h: np.ndarray  # complex, sensor angle / reference angle
    coherence: np.ndarray
    params: dict[str, float]
    fit: np.ndarray  # complex, the fitted model at w_rad_s
    rms_rel_error: float  # of the fit, relative to |H|


# ---------------------------------------------------------------------------------------------- angles

def accelerometer_angles(acc_body: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(2.10), (2.11): roll and pitch (rad) from the gravity direction ĝ = −f/|f|."""
    g = -acc_body / np.linalg.norm(acc_body, axis=1, keepdims=True)
    roll = np.arctan2(g[:, 1], g[:, 2])
    pitch = np.arcsin(np.clip(-g[:, 0], -1.0, 1.0))
    return roll, pitch


def magnetometer_heading(mag_body: np.ndarray, roll: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(2.2)–(2.5): tilt-compensated heading (rad), before declination."""
    mx, my, mz = mag_body[:, 0], mag_body[:, 1], mag_body[:, 2]
    sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
    return np.arctan2(-my * cr + mz * sr, mx * cp + my * sp * sr + mz * sp * cr)


def integrate_rate(rate_rad_s: np.ndarray, dt_s: np.ndarray, start_rad: float) -> np.ndarray:
    """The gyro path: the body rate about the swept axis summed over each sample's interval (sample k is the
    mean rate over (t_{k−1}, t_k]), from the reference's start."""
    inc = rate_rad_s[1:] * dt_s[1:]
    return start_rad + np.concatenate([[0.0], np.cumsum(inc)])


# ---------------------------------------------------------------------------------------------- response

def frequency_response(
    ref: np.ndarray, out: np.ndarray, rate_hz: float, segment_s: float, min_coherence: float = 0.9,
    min_power: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Welch H1 estimate of out/ref: (ω rad/s, H complex, coherence), only where the reference is excited (its
    power at least ``min_power`` times its peak: weaker bins hold mostly the segments' window effects) and the
    coherence is at least ``min_coherence``."""
    nperseg = int(min(len(ref), max(64, round(segment_s * rate_hz))))
    kw = dict(fs=rate_hz, nperseg=nperseg, detrend="linear", window="hann")
    f, p_rr = signal.welch(ref, **kw)
    _, p_ro = signal.csd(ref, out, **kw)
    _, coh = signal.coherence(ref, out, **kw)
    h = p_ro / np.where(p_rr > 0, p_rr, np.inf)
    # csd(x, y) = E[conj(X)·Y]: H = S_xy / S_xx is out/ref as wanted
    keep = (f > 0) & (p_rr >= min_power * p_rr.max()) & (coh >= min_coherence)
    return 2 * np.pi * f[keep], h[keep], coh[keep]


def stepped_sine_segments(t_s: np.ndarray, ref: np.ndarray, freqs_hz, min_cycles: int = 2) -> list[tuple[float, np.ndarray]]:
    """(f, mask) per frequency of a stepped sine: the stretch around the reference's largest amplitude at f
    (demodulated over two periods) where that amplitude is at least half the largest, less the first and last
    cycle (the ramps), cut to whole cycles.

    Two periods, not one: a neighbouring step at f' leaks into the demodulate at f as sinc((f' − f)·window),
    0.64 of its amplitude at f' = f/2 over one period (so the 1 Hz step counted as part of the 2 Hz one), 0 over
    two. And one stretch, not the first to the last sample above half: another step's leak never joins it."""
    out = []
    dt = float(np.median(np.diff(t_s)))
    for f in freqs_hz:
        w = 2 * np.pi * f
        n = max(int(round(2.0 / (f * dt))), 1)
        kernel = np.ones(n) / n
        z = np.convolve((ref - np.mean(ref)) * np.exp(-1j * w * t_s), kernel, mode="same")
        amp = np.abs(z)
        peak = int(np.argmax(amp))
        on = amp >= 0.5 * amp[peak]
        if not on.any():
            continue
        below = np.flatnonzero(~on)
        first = below[below < peak].max() + 1 if np.any(below < peak) else 0
        last = below[below > peak].min() - 1 if np.any(below > peak) else len(t_s) - 1
        start, end = t_s[first] + 1.0 / f, t_s[last] - 1.0 / f
        cycles = math.floor((end - start) * f)
        if cycles < min_cycles:
            log.warning("sweep frequency %g Hz: %d whole cycle(s) inside its segment; skipped", f, max(cycles, 0))
            continue
        mask = (t_s >= start) & (t_s < start + cycles / f)
        out.append((float(f), mask))
    return out


def schedule_segments(t_s: np.ndarray, sweep_params: dict) -> list[tuple[float, np.ndarray]]:
    """(f, mask) of each segment of the ``sweep`` scenario from its own schedule (sitl.sim.scenarios), less the
    first and last cycle (its ramps)."""
    from sitl.sim.scenarios import _sweep_segments

    out = []
    for start, length, f in _sweep_segments(sweep_params):
        cycles = math.floor(length * f + 1e-9) - 2
        if cycles < 1:
            continue
        a = start + 1.0 / f
        out.append((float(f), (t_s >= a) & (t_s < a + cycles / f)))
    return out


def sine_response(t_s: np.ndarray, ref: np.ndarray, out: np.ndarray, segments) -> tuple[np.ndarray, np.ndarray,
                                                                                       np.ndarray]:
    """(ω, H = out/ref, fit quality) from a sine fit (sin, cos, offset, trend) at each segment's frequency;
    the quality (the share of the sensor angle's variance the fit explains) stands in for the coherence."""
    ws, hs, qs = [], [], []
    for f, mask in segments:
        w = 2 * np.pi * f
        tt = t_s[mask] - t_s[mask].mean()
        basis = np.column_stack([np.sin(w * tt), np.cos(w * tt), np.ones_like(tt), tt])
        cr, *_ = np.linalg.lstsq(basis, ref[mask], rcond=None)
        co, res, *_ = np.linalg.lstsq(basis, out[mask], rcond=None)
        var = np.var(out[mask]) * mask.sum()
        ws.append(w)
        hs.append(complex(co[0], co[1]) / complex(cr[0], cr[1]))
        qs.append(1.0 - float(res[0]) / var if res.size and var > 0 else 1.0)
    return np.array(ws), np.array(hs), np.array(qs)


def _fit(model: str, w: np.ndarray, h: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
    """The chapter-3 form's polynomial coefficients by weighted linear least squares (module docstring, 3)."""
    s = 1j * w
    wt = 1.0 / np.abs(h)
    if model == "G_A":
        # H = 1 + a₁s + a₂s²: rows [s, s²]·[a₁, a₂] = H − 1, weighted by 1/|H|
        a = np.column_stack([s, s * s]) * wt[:, None]
        b = (h - 1.0) * wt
        coef, *_ = np.linalg.lstsq(np.vstack([a.real, a.imag]), np.concatenate([b.real, b.imag]), rcond=None)
        a1, a2 = float(coef[0]), float(coef[1])
        params = {"a1_s": a1, "a2_s2": a2}
        disc = a1 * a1 - 4 * a2
        if a2 > 0 and disc >= 0:
            r = np.sqrt(disc)
            params.update({"tau1_s": float((a1 + r) / 2), "tau2_s": float((a1 - r) / 2)})
        return params, 1.0 + a1 * s + a2 * s * s
    if model == "G_M":
        # 1/H = 1 + d₁s, weighted so that the residual is relative to H (|H|·|1/H − fit| ≈ |H − G|/|H|)
        a = (s * np.abs(h))[:, None]
        b = (1.0 / h - 1.0) * np.abs(h)
        coef, *_ = np.linalg.lstsq(np.vstack([a.real, a.imag]), np.concatenate([b.real, b.imag]), rcond=None)
        d1 = float(coef[0])
        return {"d1_s": d1, "corner_rad_s": 1.0 / d1}, 1.0 / (1.0 + d1 * s)
    # G_G: H − 1 = c/s
    a = (1.0 / s * wt)[:, None]
    b = (h - 1.0) * wt
    coef, *_ = np.linalg.lstsq(np.vstack([a.real, a.imag]), np.concatenate([b.real, b.imag]), rcond=None)
    c = float(max(coef[0], 0.0))
    return {"c_rad_s": c}, 1.0 + c / s


def fit_gyro_time_domain(ref: np.ndarray, gyro_angle: np.ndarray, dt_s: np.ndarray) -> float:
    """c of (3.3) by least squares on ``G − ref = c·∫(ref − mean ref) dt + b·t + d``; the ramp b·t absorbs a
    constant gyro bias (and c times the mean angle, which a bias cannot be told apart from)."""
    t = np.concatenate([[0.0], np.cumsum(dt_s[1:])])
    centred = ref - ref.mean()
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (centred[1:] + centred[:-1]) * dt_s[1:])])
    design_matrix = np.column_stack([integral, t, np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(design_matrix, gyro_angle - ref, rcond=None)
    return float(max(coef[0], 0.0))


def model_tf(model: str, params: dict[str, float]):
    """The fitted model as an ``estimators.design.TF``."""
    from estimators.design import TF

    if model == "G_A":
        return TF([params["a2_s2"], params["a1_s"], 1.0], [1.0])
    if model == "G_M":
        return TF([1.0], [params["d1_s"], 1.0])
    return TF([1.0, params["c_rad_s"]], [1.0, 0.0])


# ---------------------------------------------------------------------------------------------- recording

def reference_angles(recording) -> np.ndarray:
    """The reference (N, 3) roll, pitch, yaw (rad, unwrapped) of the body frame."""
    from estimators import rotations

    if recording.ref_quat_wxyz is None:
        raise ValueError(
            f"{recording.name}: no reference orientation; give --reference CSV with columns t_s,angle_deg "
            "(the rotary table's encoder)"
        )
    q_body = rotations.quat_mul(recording.ref_quat_wxyz, rotations.quat_conj(recording.q_body_from_sensor))
    return rotations.quat_to_euler(q_body)


def read_reference_csv(path: Path, t_s: np.ndarray) -> np.ndarray:
    """An encoder log ``t_s,angle_deg`` (header line, same clock as the recording) interpolated at ``t_s``,
    in rad."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    names = data.dtype.names or ()
    if "t_s" not in names or "angle_deg" not in names:
        raise ValueError(f"--reference {path}: expected a header 't_s,angle_deg' (got {', '.join(names)})")
    return np.radians(np.interp(t_s, data["t_s"], data["angle_deg"]))


def _unwrap_nan(a: np.ndarray) -> np.ndarray:
    good = np.isfinite(a)
    out = np.full_like(a, np.nan)
    out[good] = np.unwrap(a[good])
    return out


def identify(
    recording,
    *,
    axis: str | None = None,
    reference_rad: np.ndarray | None = None,
    segment_s: float = 20.0,
    min_coherence: float = 0.9,
    min_power: float = 1e-3,
    freqs_hz=None,
) -> dict[str, PathResponse]:
    """Fit the chapter-3 models of the paths a single-axis sweep excites: {"acc"|"mag"|"gyro": PathResponse}."""
    from estimators import rotations

    q_bs = recording.q_body_from_sensor
    gyr = rotations.sensor_to_body(recording.gyr_rad_s, q_bs)
    acc = rotations.sensor_to_body(recording.acc_m_s2, q_bs)
    mag = rotations.sensor_to_body(recording.mag, q_bs)
    dt = recording.dt_s()
    rate_hz = float(recording.rate_hz)
    ref_all = None if reference_rad is not None else reference_angles(recording)
    if axis is None:
        if ref_all is None:
            raise ValueError("--axis is needed with a --reference encoder log (roll, pitch or yaw)")
        spread = np.nanstd(np.column_stack([_unwrap_nan(ref_all[:, i]) for i in range(3)]), axis=0)
        axis = AXES[int(np.argmax(spread))]
        log.info("swept axis from the reference: %s (spread %s deg)", axis, np.round(np.degrees(spread), 2))
    if axis not in AXES:
        raise ValueError(f"axis {axis!r}: give one of {', '.join(AXES)}")
    i = AXES.index(axis)
    ref = reference_rad if reference_rad is not None else _unwrap_nan(ref_all[:, i])
    good = np.isfinite(ref)
    meta_params = (recording.meta or {}).get("params", {}) if isinstance(recording.meta, dict) else {}
    if freqs_hz is None and (recording.meta or {}).get("scenario") == "sweep":
        freqs_hz = tuple(meta_params.get("freqs_hz", ()))
    if not freqs_hz and good.sum() < 2 * segment_s * rate_hz:
        raise ValueError(f"{recording.name}: {good.sum()} samples with a reference angle; Welch needs at least "
                         f"two segments of {segment_s:g} s: record longer or lower --segment-s")
    if not good.all():  # interpolate short reference gaps: Welch needs a uniform series
        idx = np.arange(len(ref))
        ref = np.interp(idx, idx[good], ref[good])

    roll_a, pitch_a = accelerometer_angles(acc)
    sensor_angles: dict[str, tuple[str, np.ndarray]] = {}
    if axis in ("roll", "pitch"):
        sensor_angles["acc"] = ("G_A", np.unwrap(roll_a if axis == "roll" else pitch_a))
    elif recording.has_mag:
        heading = magnetometer_heading(mag, roll_a, pitch_a)
        sensor_angles["mag"] = ("G_M", np.unwrap(heading))
    else:
        log.warning("%s: yaw sweep without a magnetometer; only the gyro path is identified", recording.name)
    sensor_angles["gyro"] = ("G_G", integrate_rate(gyr[:, i], dt, float(ref[0])))

    if freqs_hz and (recording.meta or {}).get("scenario") == "sweep":
        segments = schedule_segments(recording.t_s, meta_params)   # the sweep's own schedule
    else:
        segments = stepped_sine_segments(recording.t_s, ref, freqs_hz) if freqs_hz else None
    if segments is not None:
        log.info("stepped sine: %d of %d frequencies fitted (%s Hz)", len(segments), len(freqs_hz),
                 ", ".join(f"{f:g}" for f, _ in segments))
    results: dict[str, PathResponse] = {}
    for path, (model, angle) in sensor_angles.items():
        if segments is not None:
            w, h, coh = sine_response(recording.t_s, ref, angle, segments)
        else:
            w, h, coh = frequency_response(ref, angle, rate_hz, segment_s, min_coherence, min_power)
        if w.size < 3:
            raise ValueError(
                f"{recording.name}: the {path} path has {w.size} usable frequencies (coherence ≥ {min_coherence}); "
                "sweep longer or wider, or lower --segment-s"
            )
        if model == "G_G" and segments is None:
            # (1 + c/s) shows only at the lowest frequencies, where Welch's detrended segments see little;
            # in time, G − ref = c·∫(ref − mean) + bias ramp + offset is linear in c: fit it there
            params = {"c_rad_s": fit_gyro_time_domain(ref, angle, dt)}
            fit = (1j * w + params["c_rad_s"]) / (1j * w)
        else:
            params, fit = _fit(model, w, h)
        rel = float(np.sqrt(np.mean(np.abs((h - fit) / h) ** 2)))
        results[path] = PathResponse(model, w, h, coh, params, fit, rel)
        log.info("%s path: %s %s over %.3g..%.3g rad/s, fit rms relative error %.3f",
                 path, model, params, w[0], w[-1], rel)
    return results


def sensor_models(results: dict[str, PathResponse], base=None, name: str = "identified"):
    """A ``SensorModels`` with the identified paths replaced in ``base`` (default ideal)."""
    from estimators.design import SensorModels

    base = base or SensorModels()
    parts = {"acc": base.acc, "mag": base.mag, "gyro": base.gyro}
    for path, res in results.items():
        parts[path] = model_tf(res.model, res.params)
    return SensorModels(acc=parts["acc"], mag=parts["mag"], gyro=parts["gyro"], correction=base.correction, name=name)


def as_json(results: dict[str, PathResponse]) -> dict[str, Any]:
    return {
        "paths": {
            path: {
                "model": r.model,
                "params": r.params,
                "rms_rel_error": r.rms_rel_error,
                "w_rad_s": r.w_rad_s.tolist(),
                "h_re": r.h.real.tolist(), "h_im": r.h.imag.tolist(),
                "fit_re": r.fit.real.tolist(), "fit_im": r.fit.imag.tolist(),
                "coherence": r.coherence.tolist(),
            }
            for path, r in results.items()
        }
    }


def format_results(results: dict[str, PathResponse]) -> str:
    forms = {"G_A": "a2·s² + a1·s + 1", "G_M": "1/(d1·s + 1)", "G_G": "(s + c)/s"}
    lines = []
    for path, r in results.items():
        params = ", ".join(f"{k} = {v:.5g}" for k, v in r.params.items())
        lines.append(
            f"{path:<5} {r.model} = {forms[r.model]}: {params}   "
            f"({r.w_rad_s.size} frequencies, {r.w_rad_s[0]:.3g}..{r.w_rad_s[-1]:.3g} rad/s, "
            f"fit error {100 * r.rms_rel_error:.1f} %)"
        )
        worst = np.max(np.abs(20 * np.log10(np.abs(r.h))))
        if not math.isfinite(worst):
            continue
        lines.append(f"      measured gain within ±{worst:.2f} dB, phase within "
                     f"±{np.max(np.abs(np.degrees(np.angle(r.h)))):.2f} deg")
    return "\n".join(lines)
