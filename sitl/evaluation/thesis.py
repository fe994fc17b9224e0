"""The thesis's chapter-6 experiments through each estimator, with the thesis's metrics per row.

Rows (each a simulated experiment of ``sitl.sim.scenarios``, with the truth as the reference):

- ``sine-<axis>-<f>hz`` (section 6.3, rotary table): ±10° single-axis sine about the platform's y (pitch) or
  x (roll) axis at several frequencies. Metric: the amplitude response ``20·log10(A_est / A_ref)`` in dB and
  the phase (deg) of the swept angle, by a least-squares sine fit at the known frequency over whole cycles
  after the start-up. Claim: within ±0.5 dB.
- ``dual-axis`` (section 6.4): tilted 20° about X, ±10° sine about Y. Claims: pitch amplitude error < 1°,
  roll standard deviation < 0.2°.
- ``steps-<axis>`` (section 6.5): steps of 10°, 20°, 30° and back, each held 4 s, moved in 0.2 s. Metrics per
  step: the settling time (from the start of the move until the estimate stays within 5 % of the step of its
  final value) and the steady-state error (mean over the hold's last second). Claims: settling < 1 s,
  steady-state error within ±0.5°.
- ``<experiment>/<tilt>/<angle>`` (section 6.6, tables 6.3–6.16): the seven external-acceleration
  experiments (rail sine 2.5 Hz, rail acceleration/deceleration, turntable R 10 cm at 60 °/s, R 20 cm at 30 and
  60 °/s, sinusoidal turntable 0.2 and 0.4 Hz), each over table 6.2's twenty tilt states. The tables are
  numbered here in the order section 6.6 presents the experiments, pitch then roll: 6.3/6.4 the rail sine,
  …, 6.15/6.16 the 0.4 Hz turntable (the seed's own numbering of each table is the authority where it differs).

Every row reports, for pitch and roll over the moving samples, the thesis's four numbers: cumulative error
``Σ|e|·Δt`` (deg·s, so that it does not depend on the sample rate), maximum ``max|e|`` (deg), mean error
(signed, deg) and standard deviation of the error (deg), with ``e`` the estimate minus the truth, in the
FRD body frame's ZYX Euler angles, wrapped to ±180°.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from estimators.angles import wrap_array  # the code base's one angle wrap
from sitl.evaluation.runner import run_tasks

log = logging.getLogger(__name__)

SINE_FREQS_HZ = (0.1, 0.2, 0.3, 0.5, 1.0, 2.0)  # 0.3 Hz: the frequency the seed names (Figs. 6.5, 6.11)
DUAL_FREQS_HZ = (0.1, 0.2, 0.3, 0.5, 1.0)      # Fig. 6.12: "±10° at different frequencies"
#: Length of the motion of each external-acceleration row, s. Tables 6.3/6.4 imply at least 27–39 s: in their
#: 0° rows (nominal angle 0) cumulative ÷ RMS error of the Xsens column (Σ|e|Δt ≤ T·RMS) is 27.3–38.9 s, and
#: cumulative ÷ mean |e| of a normal error with that mean and SD about 40 s. The other tables are assumed alike.
EXTACC_MOTION_S = 40.0
#: The thesis's corners (4.1), (4.2), (4.4) as estimator parameters; "defaults" keeps each estimator's own
#: (acf: BROAD-tuned G_H 0.05 rad/s, G_LM 0.1 rad/s).
CORNERS = {
    "thesis": {"lowpass_corner_rad_s": 1.0 / 0.3979, "highpass_corner_rad_s": 0.3, "lowpass_corner_mag_rad_s": 1.0 / 0.3979},
    "defaults": {},
}
#: The definitions used, printed with the tables.
DEFINITIONS = (
    "definitions: e = estimate − truth (ZYX Euler angles of the FRD body, deg, wrapped to ±180°), over the moving "
    "samples; cumulative = Σ|e|·Δt (deg·s); max = max|e|; mean = the mean estimated angle, to be compared with "
    "the initial (true, constant) angle as the seed does (section 6.6: 平均值以初始狀態之角度來做比較), printed "
    "beside it; SD = standard deviation of e. Amplitude response = 20·log10(A_est/A_true) of a least-squares sine "
    "at the known frequency over whole cycles after the ramp; phase > 0 = lead. Steps: settling = from the start "
    "of the move until the estimate stays within 5 % of the step of its final value; steady state = mean error "
    "over the hold's last second."
)
SINE_AMP_DEG = 10.0
SINE_CYCLES = 6  # after the one-cycle ramp; the fit uses the last four
STEP_BAND = 0.05  # settling band, fraction of the step
STEP_SS_WINDOW_S = 1.0
AXIS_ANGLE = {"x": 0, "y": 1}
# Beyond this pitch the ZYX roll angle is ill-defined (roll and yaw turn about the same axis at ±90°): such
# rows are flagged, and their roll errors left out of the summaries (the thesis's "pitch near 90°" rows).
GIMBAL_LOCK_PITCH_DEG = 85.0  # platform axis -> index of the body Euler angle it moves (roll, pitch)

CLAIMS = {
    "amplitude_db": 0.5,  # 6.3: within ±0.5 dB
    "settling_s": 1.0,  # 6.5: settling time < 1 s
    "steady_state_deg": 0.5,  # 6.5: within ±0.5°
    "dual_pitch_amplitude_deg": 1.0,  # 6.4: pitch amplitude error < 1°
    "dual_roll_std_deg": 0.2,  # 6.4: roll standard deviation < 0.2°
}

EXPERIMENT_TITLES = {
    "shake": "linear rail, 2.5 Hz sine",
    "accel-decel": "linear rail, constant acceleration/deceleration",
    "turntable-r10-v60": "turntable R = 10 cm, 60 °/s",
    "turntable-r20-v30": "turntable R = 20 cm, 30 °/s",
    "turntable-r20-v60": "turntable R = 20 cm, 60 °/s",
    "turntable-sine-0.2": "sinusoidal turntable R = 20 cm, 0.2 Hz",
    "turntable-sine-0.4": "sinusoidal turntable R = 20 cm, 0.4 Hz",
}


@dataclass(frozen=True)
class Row:
    key: str
    kind: str  # "sine", "dual", "steps", "extacc"
    table: str
    title: str
    spec: str
    info: dict = field(default_factory=dict, hash=False, compare=False)


def _spec(name: str, common: dict[str, Any], **params: Any) -> str:
    items = {**params, **common}
    return f"scenario:{name}?" + "&".join(f"{k}={v}" for k, v in items.items())


def list_rows(rate_hz: float = 100.0, imu: str = "mti", sensor_models: str = "ideal") -> list[Row]:
    """Every row of the evaluation, in the thesis's order."""
    from sitl.sim import scenarios

    common = {"rate_hz": f"{rate_hz:g}", "imu": imu, "sensor_models": sensor_models}
    rows: list[Row] = []
    for axis in ("y", "x"):
        for f in SINE_FREQS_HZ:
            duration = 2.0 + (1 + SINE_CYCLES) / f
            rows.append(Row(
                f"sine-{axis}-{f:g}hz", "sine", "6.3", f"single-axis sine ±{SINE_AMP_DEG:g}° about {axis} at {f:g} Hz",
                _spec("sine", common, axis=axis, freq_hz=f"{f:g}", amp_deg=f"{SINE_AMP_DEG:g}", duration_s=f"{duration:g}"),
                {"axis": axis, "freq_hz": f},
            ))
    for f in DUAL_FREQS_HZ:
        duration = 2.0 + (1 + SINE_CYCLES) / f
        rows.append(Row(f"dual-axis-{f:g}hz", "dual", "6.4",
                        f"dual-axis: tilted 20° about X, ±10° sine about Y at {f:g} Hz",
                        _spec("dual-axis", common, freq_hz=f"{f:g}", duration_s=f"{duration:g}"),
                        {"axis": "y", "freq_hz": f}))
    for axis in ("y", "x"):
        rows.append(Row(f"steps-{axis}", "steps", "6.5", f"steps of 10°, 20°, 30° about {axis} and back",
                        _spec("steps", common, axis=axis), {"axis": axis}))
    for i, name in enumerate(scenarios.EXTERNAL_ACCELERATION):
        for state in scenarios.TILT_STATES:
            for angle in scenarios.TILT_ANGLES_DEG:
                rows.append(Row(
                    f"{name}/{state}/{angle:g}", "extacc", f"6.{3 + 2 * i}/6.{4 + 2 * i}",
                    f"{EXPERIMENT_TITLES.get(name, name)}, tilt {state} at {angle:g}°",
                    _spec(name, common, tilt=state, tilt_deg=f"{angle:g}",
                          duration_s=f"{2.0 + EXTACC_MOTION_S:g}"),
                    {"experiment": name, "tilt": state, "tilt_deg": angle, "tables": (3 + 2 * i, 4 + 2 * i)},
                ))
    return rows


def select_rows(rows: list[Row], wanted: Sequence[str] | None) -> list[Row]:
    """Rows by key, key prefix (``sine``, ``steps``, ``shake/``) or kind (``rotary`` = sine, dual and steps)."""
    if not wanted:
        return rows
    out = []
    for w in wanted:
        if w == "rotary":
            hit = [r for r in rows if r.kind in ("sine", "dual", "steps")]
        elif w == "extacc":
            hit = [r for r in rows if r.kind == "extacc"]
        else:
            hit = [r for r in rows if r.key == w or r.key.startswith(w)]
        if not hit:
            raise ValueError(f"--rows {w!r} matches no row; see 'acf-bridge evaluate thesis --list'")
        out += [r for r in hit if r not in out]
    return out


# ---------------------------------------------------------------------------------------------- metrics

def error_stats(err_deg: np.ndarray, dt_s: np.ndarray) -> dict[str, float]:
    """The thesis's four numbers of one error signal (deg)."""
    good = np.isfinite(err_deg)
    if not good.any():
        return {"cumulative_deg_s": math.nan, "max_deg": math.nan, "mean_deg": math.nan, "std_deg": math.nan}
    e = err_deg[good]
    return {
        "cumulative_deg_s": float(np.sum(np.abs(e) * dt_s[good])),
        "max_deg": float(np.max(np.abs(e))),
        "mean_deg": float(np.mean(e)),
        "std_deg": float(np.std(e)),
    }


def sine_fit(t_s: np.ndarray, y: np.ndarray, freq_hz: float) -> tuple[float, float]:
    """Amplitude and phase (rad) of the component at freq_hz: least squares on a·sin + b·cos + c."""
    w = 2 * np.pi * freq_hz
    a = np.column_stack([np.sin(w * t_s), np.cos(w * t_s), np.ones_like(t_s)])
    (s, c, _), *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(np.hypot(s, c)), float(np.arctan2(c, s))


def amplitude_response(t_s, est_deg, ref_deg, freq_hz: float, start_s: float) -> dict[str, float]:
    """Gain (dB) and phase (deg, negative = lag) of the estimate relative to the truth over whole cycles from
    start_s to the end."""
    period = 1.0 / freq_hz
    cycles = math.floor((t_s[-1] - start_s) / period)
    if cycles < 1:
        raise ValueError(f"sine row at {freq_hz} Hz: less than one whole cycle after the start-up")
    sel = (t_s >= t_s[-1] - cycles * period) & np.isfinite(est_deg)
    a_est, p_est = sine_fit(t_s[sel], est_deg[sel], freq_hz)
    a_ref, p_ref = sine_fit(t_s[sel], ref_deg[sel], freq_hz)
    return {
        "amplitude_db": float(20 * np.log10(a_est / a_ref)),
        "phase_deg": float(wrap_array(np.degrees(p_est - p_ref), 180.0)),
        "amplitude_est_deg": a_est,
        "amplitude_ref_deg": a_ref,
    }


def step_response(t_s, est_deg, ref_deg, params: dict[str, Any]) -> list[dict[str, float]]:
    """Settling time and steady-state error of each complete step of the ``steps`` scenario."""
    rest, hold = float(params["rest_s"]), float(params["hold_s"])
    out = []
    level = float(np.mean(ref_deg[t_s < rest])) if np.any(t_s < rest) else 0.0
    k = 0
    while rest + (k + 1) * hold <= t_s[-1] + 1e-9:
        start, end = rest + k * hold, rest + (k + 1) * hold
        seg = (t_s >= start) & (t_s < end)
        tail = seg & (t_s >= end - STEP_SS_WINDOW_S)
        target = float(np.mean(ref_deg[tail]))
        step = target - level
        err = est_deg[seg] - target
        band = STEP_BAND * abs(step)
        outside = np.flatnonzero(~(np.abs(err) <= band))
        ts = t_s[seg]
        if outside.size == 0:
            settle = 0.0
        elif outside[-1] == len(ts) - 1:
            settle = math.inf  # still outside at the end of the hold: not settled
        else:
            settle = float(ts[outside[-1] + 1] - start)
        out.append({
            "start_s": start, "step_deg": step, "target_deg": target, "settling_s": settle,
            "steady_state_deg": float(np.mean(est_deg[tail] - ref_deg[tail])),
        })
        level, k = target, k + 1
    return out


@dataclass(frozen=True)
class RowTask:
    key: str
    kind: str
    spec: str
    info: tuple
    estimators: tuple[str, ...]
    params: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()


def run_row(task: RowTask) -> dict[str, Any]:
    """One row: generate the experiment once, run every estimator over it, compute the row's metrics."""
    from estimators import rotations
    from sitl.run_estimator import run_estimator
    from sitl.loaders import load

    rec = load(task.spec)
    info = dict(task.info)
    params = rec.meta.get("params", {})
    t = rec.t_s
    dt = rec.dt_s()
    move = rec.movement if rec.movement is not None else np.ones(len(t), bool)
    q_ref_body = rotations.quat_mul(rec.ref_quat_wxyz, rotations.quat_conj(rec.q_body_from_sensor))
    ref_deg = np.degrees(np.unwrap(rotations.quat_to_euler(q_ref_body), axis=0))
    est_params = {name: dict(p) for name, p in task.params}
    out: dict[str, Any] = {}
    for est in task.estimators:
        series = run_estimator(rec, est, est_params.get(est)).series
        est_deg = np.degrees(np.unwrap(series.euler_rpy_rad, axis=0))
        err = wrap_array(est_deg - ref_deg, 180.0)
        res: dict[str, Any] = {
            "pitch": error_stats(err[move, 1], dt[move]),
            "roll": error_stats(err[move, 0], dt[move]),
        }
        for angle, i in (("pitch", 1), ("roll", 0)):
            # the seed's "mean": the mean estimated angle, compared with the initial angle (section 6.6)
            first = int(np.argmax(move)) if move.any() else 0
            res[angle]["initial_deg"] = float(wrap_array(ref_deg[first, i], 180.0))
            res[angle]["mean_angle_deg"] = float(wrap_array(ref_deg[first, i], 180.0) + res[angle]["mean_deg"]) \
                if math.isfinite(res[angle]["mean_deg"]) else math.nan
        if task.kind in ("sine", "dual"):
            i = AXIS_ANGLE[info["axis"]]
            f = float(info["freq_hz"])
            start = float(params.get("rest_s", 0.0)) + (1 + 1) / f  # after the ramp cycle and one more
            # compare the estimate with the truth as continuous angles: offset by whole turns where unwrapped apart
            est_i = ref_deg[:, i] + err[:, i]
            res.update(amplitude_response(t, est_i, ref_deg[:, i], f, start))
            if task.kind == "dual":
                res["pitch_amplitude_error_deg"] = res["amplitude_est_deg"] - res["amplitude_ref_deg"]
                res["roll_std_deg"] = res["roll"]["std_deg"]
        elif task.kind == "steps":
            i = AXIS_ANGLE[info["axis"]]
            steps = step_response(t, ref_deg[:, i] + err[:, i], ref_deg[:, i], params)
            res["steps"] = steps
            res["settling_max_s"] = max(s["settling_s"] for s in steps)
            res["steady_state_max_deg"] = max(abs(s["steady_state_deg"]) for s in steps)
        out[est] = res
    pitch_max = float(np.max(np.abs(ref_deg[move, 1]))) if move.any() else math.nan
    return {"results": out, "reference": {"max_abs_pitch_deg": pitch_max,
                                          "gimbal_lock": bool(pitch_max > GIMBAL_LOCK_PITCH_DEG)}}


# ---------------------------------------------------------------------------------------------- the evaluation

def _estimator_params(est: str, sensor_models: str, corners: str = "defaults") -> dict[str, Any]:
    """Give the estimators that take sensor models the ones the experiment's IMU has, and (``corners="thesis"``)
    the thesis's corner frequencies to those that have them."""
    from sitl.evaluation.broad import make_estimator

    if corners not in CORNERS:
        raise ValueError(f"corners {corners!r}: give one of {', '.join(CORNERS)}")
    names = [item[0] for item in make_estimator(est).param_items()]
    out = {"sensor_models": sensor_models} if ("sensor_models" in names and sensor_models != "ideal") else {}
    out.update({k: v for k, v in CORNERS[corners].items() if k in names})
    return out


def check_estimators(estimators: Sequence[str], sensor_models: str, corners: str = "defaults") -> None:
    """Build each estimator with the parameters the evaluation gives it, before any row runs: sensor models its
    design cannot use (a DC gain other than 1, an unstable compensator with these corners) raise ValueError
    naming them, instead of failing in every task."""
    from sitl.evaluation.broad import make_estimator

    for est in estimators:
        params = _estimator_params(est, sensor_models, corners)
        if "sensor_models" not in params:
            continue
        try:
            make_estimator(est, params)
        except ValueError as exc:
            raise ValueError(f"--sensor-models {sensor_models} with --corners {corners}: {exc}; give models with "
                             "unit DC gains (estimators/design.py), e.g. a file written by 'acf-bridge identify'"
                             ) from None


def conditions(doc: dict[str, Any]) -> list[str]:
    """The run's conditions and assumptions, printed with its tables."""
    m = doc["meta"]
    lines = [f"conditions: simulated MTi at {m['rate_hz']:g} Hz, IMU errors {m['imu']!r} (noise and bias), sensor "
             f"dynamics {m['sensor_models']!r}, corners {m.get('corners', 'defaults')!r}"
             + (" (thesis: G_LA 2.513 rad/s, G_H 0.3 rad/s, G_LM 2.513 rad/s)" if m.get("corners") == "thesis"
                else " (each estimator's own defaults; acf: BROAD-tuned)")]
    if m["sensor_models"] == "ideal":
        lines.append("  with ideal sensor models F_low + F_high ≡ 1: this run tests noise, bias and sample timing "
                     "only, not the compensator (use --sensor-models thesis-mti for that)")
    elif m["sensor_models"] == "thesis-mti-rig":
        lines.append("  thesis-mti-rig: the simulated sensor carries (3.1)–(3.3) and the rig residual 1/D_AG on tilt "
                     "motions; the estimators apply D_AG (6.1) against it")
    else:
        lines.append(f"  the simulated sensor applies {m['sensor_models']!r} exactly; the estimators are designed "
                     f"for the same models")
    lines.append(f"  assumptions: external-acceleration rows move {EXTACC_MOTION_S:g} s (tables 6.3/6.4 imply "
                 f"≥ 27–39 s); the thesis's Xsens Kalman-filter column is not simulable: VQF (Laidig & Seel 2023), "
                 f"a KF-class filter, stands in its place where it is run")
    return lines


def versus(doc: dict[str, Any], est: str = "acf", baseline: str = "vqf") -> dict[str, Any] | None:
    """The tables' real claim, "the ACF beats the KF in most rows", measured row by row: per metric, in how
    many external-acceleration rows (pitch and roll tables, gimbal-lock roll left out) ``est`` has the smaller
    value than ``baseline`` (for the mean: the smaller |mean angle − initial angle|)."""
    if est not in doc["estimators"] or baseline not in doc["estimators"]:
        return None
    counts: dict[str, list[int]] = {}
    for r in doc["rows"].values():
        if r["kind"] != "extacc":
            continue
        for angle in ("pitch", "roll"):
            if angle == "roll" and r["reference"]["gimbal_lock"]:
                continue
            a, b = r["results"][est][angle], r["results"][baseline][angle]
            for metric, key in (("cumulative", "cumulative_deg_s"), ("max", "max_deg"), ("mean", "mean_deg"),
                                ("SD", "std_deg")):
                va, vb = abs(a[key]), abs(b[key])
                if not (math.isfinite(va) and math.isfinite(vb)):
                    continue
                c = counts.setdefault(metric, [0, 0])
                c[0] += int(va < vb)
                c[1] += 1
    if not counts:
        return None
    total = [sum(c[0] for c in counts.values()), sum(c[1] for c in counts.values())]
    return {"estimator": est, "baseline": baseline, "per_metric": counts, "all": total,
            "holds": total[0] > total[1] / 2}


def claims(doc: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The thesis's claims checked per estimator: the measured worst value, the bound, and whether it holds."""
    out: dict[str, list[dict[str, Any]]] = {}
    rows = doc["rows"]
    for est in doc["estimators"]:
        items = []
        sine = [r["results"][est]["amplitude_db"] for r in rows.values() if r["kind"] == "sine"]
        if sine:
            worst = max(sine, key=abs)
            items.append({"claim": "6.3 amplitude response within ±0.5 dB", "measured": worst,
                          "bound": CLAIMS["amplitude_db"], "holds": abs(worst) <= CLAIMS["amplitude_db"]})
        dual = [r["results"][est] for r in rows.values() if r["kind"] == "dual"]
        if dual:
            pe = max((d["pitch_amplitude_error_deg"] for d in dual), key=abs)
            rs = max(d["roll_std_deg"] for d in dual)
            items.append({"claim": "6.4 pitch amplitude error < 1°", "measured": pe,
                          "bound": CLAIMS["dual_pitch_amplitude_deg"], "holds": abs(pe) < CLAIMS["dual_pitch_amplitude_deg"]})
            items.append({"claim": "6.4 roll standard deviation < 0.2°", "measured": rs,
                          "bound": CLAIMS["dual_roll_std_deg"], "holds": rs < CLAIMS["dual_roll_std_deg"]})
        steps = [r["results"][est] for r in rows.values() if r["kind"] == "steps"]
        if steps:
            st = max(s["settling_max_s"] for s in steps)
            ss = max(s["steady_state_max_deg"] for s in steps)
            items.append({"claim": "6.5 settling time < 1 s", "measured": st,
                          "bound": CLAIMS["settling_s"], "holds": st < CLAIMS["settling_s"]})
            items.append({"claim": "6.5 steady-state error within ±0.5°", "measured": ss,
                          "bound": CLAIMS["steady_state_deg"], "holds": ss <= CLAIMS["steady_state_deg"]})
        out[est] = items
    return out


def evaluate(
    estimator_names: Sequence[str],
    *,
    rows: Sequence[str] | None = None,
    rate_hz: float = 100.0,
    imu: str = "mti",
    sensor_models: str = "ideal",
    corners: str = "defaults",
    jobs: int | None = None,
    scheduler: str | None = None,
) -> dict[str, Any]:
    """The chapter-6 evaluation as the JSON document of ``acf-bridge evaluate thesis``."""
    selected = select_rows(list_rows(rate_hz, imu, sensor_models), rows)
    est_params = tuple((e, tuple(sorted(_estimator_params(e, sensor_models, corners).items())))
                       for e in estimator_names)
    tasks = [RowTask(r.key, r.kind, r.spec, tuple(sorted(r.info.items())), tuple(estimator_names), est_params)
             for r in selected]
    log.info("thesis: %d rows x %d estimators", len(tasks), len(estimator_names))
    results = run_tasks(run_row, tasks, jobs=jobs, scheduler=scheduler, label="thesis")
    doc: dict[str, Any] = {
        "estimators": list(estimator_names),
        "rows": {
            r.key: {"kind": r.kind, "table": r.table, "title": r.title, "spec": r.spec,
                    "info": {k: list(v) if isinstance(v, tuple) else v for k, v in r.info.items()},
                    "reference": res["reference"], "results": res["results"]}
            for r, res in zip(selected, results)
        },
        "meta": {"rate_hz": rate_hz, "imu": imu, "sensor_models": sensor_models, "corners": corners,
                 "estimator_params": {e: dict(p) for e, p in est_params}},
    }
    doc["claims"] = claims(doc)
    doc["versus"] = versus(doc)
    return doc


# ---------------------------------------------------------------------------------------------- tables

def _cells(values: Sequence[str], width: int) -> str:
    return "  ".join(f"{v:>{width}}" for v in values)


def format_tables(doc: dict[str, Any]) -> str:
    ests = doc["estimators"]
    rows = doc["rows"]
    lines: list[str] = conditions(doc) + [DEFINITIONS, ""]
    w = max(max(len(e) for e in ests), 14)

    sine = {k: r for k, r in rows.items() if r["kind"] == "sine"}
    if sine:
        lines += ["6.3 rotary table, single-axis sine ±10°: amplitude response, dB (phase, deg)",
                  f"{'axis  f, Hz':<14}" + _cells(ests, w)]
        for r in sine.values():
            cells = [f"{r['results'][e]['amplitude_db']:+.2f} ({r['results'][e]['phase_deg']:+.1f})" for e in ests]
            lines.append(f"{r['info']['axis']:<6}{r['info']['freq_hz']:>6g}  " + _cells(cells, w))
        lines.append("")
    dual = {k: r for k, r in rows.items() if r["kind"] == "dual"}
    for r in dual.values():
        if r is next(iter(dual.values())):
            lines += ["6.4 dual-axis (20° about X, ±10° about Y): pitch amplitude error / roll std, deg",
                      f"{'f, Hz':<14}" + _cells(ests, w)]
        lines.append(f"{r['info']['freq_hz']:<14g}" + _cells([f"{r['results'][e]['pitch_amplitude_error_deg']:+.2f} / "
                                                             f"{r['results'][e]['roll_std_deg']:.2f}" for e in ests], w))
    if dual:
        lines.append("")
    steps = {k: r for k, r in rows.items() if r["kind"] == "steps"}
    for r in steps.values():
        lines += [f"6.5 steps about {r['info']['axis']}: settling time, s (5 % band) / steady-state error, deg",
                  f"{'step, deg':<14}" + _cells(ests, w)]
        for j, s in enumerate(r["results"][ests[0]]["steps"]):
            cells = []
            for e in ests:
                st = r["results"][e]["steps"][j]
                settle = "never" if not math.isfinite(st["settling_s"]) else f"{st['settling_s']:.2f}"
                cells.append(f"{settle} / {st['steady_state_deg']:+.2f}")
            lines.append(f"{s['step_deg']:+14.1f}" + "  " + _cells(cells, w))
        lines.append("")
    ext = {k: r for k, r in rows.items() if r["kind"] == "extacc"}
    if ext:
        by_exp: dict[str, list[dict]] = {}
        for r in ext.values():
            by_exp.setdefault(r["info"]["experiment"], []).append(r)
        cw = max(w, 27)
        for exp, group in by_exp.items():
            tables = group[0]["info"]["tables"]
            for angle, number in (("pitch", tables[0]), ("roll", tables[1])):
                lines += [f"table 6.{number}: {EXPERIMENT_TITLES.get(exp, exp)}, {angle}: "
                          "cumulative deg·s / max / mean angle (initial) / SD, deg",
                          f"{'tilt':<10}" + _cells(ests, cw + 8)]
                for r in group:
                    cells = []
                    for e in ests:
                        m = r["results"][e][angle]
                        cells.append(f"{m['cumulative_deg_s']:7.1f} {m['max_deg']:5.2f} "
                                     f"{m.get('mean_angle_deg', m['mean_deg']):+6.2f} ({m.get('initial_deg', 0.0):+4.0f}) "
                                     f"{m['std_deg']:5.2f}")
                    mark = "*" if r["reference"]["gimbal_lock"] else " "
                    lines.append(f"{r['info']['tilt']} {r['info']['tilt_deg']:>4g}°{mark} " + _cells(cells, cw + 8))
                lines.append("")
        lines += [f"* pitch beyond ±{GIMBAL_LOCK_PITCH_DEG:g}°: the ZYX roll is ill-defined there (gimbal lock)", ""]
    vs = doc.get("versus")
    if vs:
        per = ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in vs["per_metric"].items())
        lines += [f"\"the ACF beats the KF in most rows\" ({vs['baseline']} in the Xsens KF's place): {vs['estimator']} "
                  f"smaller in {vs['all'][0]} of {vs['all'][1]} row-metrics ({per}): "
                  f"{'holds' if vs['holds'] else 'DOES NOT HOLD'}", ""]
    if doc.get("claims"):
        lines.append("the thesis's claims, worst case over the rows run")
        for e, items in doc["claims"].items():
            for c in items:
                lines.append(f"  {e:<12} {c['claim']:<40} measured {c['measured']:+8.3f}  "
                             f"{'holds' if c['holds'] else 'DOES NOT HOLD'}")
    return "\n".join(lines)
