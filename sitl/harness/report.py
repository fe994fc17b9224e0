"""The table the CLI prints, the JSON it writes, and the PNG plots of ``--report``.

Only formatting: every figure comes from ``compare.Comparison`` or ``closed_loop.ClosedLoopResult``.
matplotlib is imported only when plots are asked for, with the non-interactive Agg backend.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from estimators import rotations as rot
from sitl.extras import require
from sitl.harness.runner import AFTER_END  # the mark the runner puts on events after the stream's end


def _fmt(value, unit: str = "", digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}{unit}"


def replay_table(name: str, cmp, *, speed: float, rate_hz: float, samples: int | None = None) -> str:
    """The figures of a replay through the chain; ``samples``: the recording's length, the fixed total the
    lost samples are told against (the compared window starts at the daemon's first attitude, which varies)."""
    err = cmp.attitude_error_deg
    th = cmp.details.get("thresholds", {})
    chain = cmp.details.get("chain", "emulated MTi → acf-bridge run → MAVLink/UDP → receiver")
    lines = [
        f"acf-bridge sitl: {name}  (speed ×{speed:g}, ATTITUDE requested at {rate_hz:g} Hz)",
        f"  chain: {chain}",
        "",
        "  messages received",
    ]
    for kind, count in cmp.messages.items():
        lines.append(f"    {kind:<24}{count:>8}")
    rows = [
        ("rate (ATTITUDE_QUATERNION)", _fmt(cmp.rate_hz, " Hz", 1), f"±{th.get('rate_tolerance', 0.1):.0%}"),
        ("latency p50 / p99", f"{_fmt(cmp.latency_ms['p50'], ' ms')} / {_fmt(cmp.latency_ms['p99'], ' ms')}",
         f"p99 ≤ {th.get('latency_p99_ms', 50):g} ms"),
        ("roll/pitch error RMSE / max", f"{_fmt(err['rmse']['roll_pitch'], '°')} / {_fmt(err['max']['roll_pitch'], '°')}",
         f"≤ {th.get('tilt_rmse_deg', 3):g}° / {th.get('tilt_max_deg', 10):g}°"),
        ("heading error RMSE / max", f"{_fmt(err['rmse']['heading'], '°')} / {_fmt(err['max']['heading'], '°')}",
         f"≤ {th.get('heading_rmse_deg', 10):g}° / {th.get('heading_max_deg', 30):g}°"),
        ("lost samples", _lost_text(cmp, samples), f"≤ {th.get('lost_fraction', 0.01):.0%}"),
        ("longest silence", _fmt(cmp.details.get("max_gap_s"), " s", 3), f"≤ {th.get('max_gap_s', 0.5):g} s"),
    ]
    lines.append("")
    lines.append(f"  {'figure':<30}{'measured':<22}pass if")
    lines += [f"  {what:<30}{value:<22}{bound}" for what, value, bound in rows]
    lines += [
        f"  {'heading offset removed':<30}{_fmt(cmp.details.get('heading_offset_deg'), '°', 1)}",
        f"  {'lost datagrams (MAVLink seq)':<30}{cmp.details.get('lost_datagrams', 0)}",
        f"  {'start-up samples (not lost)':<30}{cmp.details.get('startup_samples', 0)} (before the daemon's first attitude after its start-up)",
        f"  {'compared messages':<30}{cmp.details.get('compared_messages', 0)} (after {cmp.details.get('warmup_s', 0):g} s of start-up)",
    ]
    events = [e for e in cmp.details.get("events") or [] if not e.endswith(AFTER_END)]
    after = [e[: -len(AFTER_END)] for e in cmp.details.get("events") or [] if e.endswith(AFTER_END)]
    if events:
        lines.append("")
        lines.append("  events")
        lines += [f"    {e}" for e in events]
    if after:
        lines.append("")
        lines.append("  after the end of the recording (expected, not faults)")
        lines += [f"    {e}" for e in after]
    lines.append("")
    lines.append(verdict_line(cmp.passed, cmp.failures))
    return "\n".join(lines)




def _lost_text(cmp, samples: int | None) -> str:
    window = cmp.details.get("window_samples")
    if samples is None:
        return f"{cmp.lost_samples} of {window if window is not None else '?'}"
    return f"{cmp.lost_samples} of {samples}"


def verdict_line(passed: bool, failures: list[str]) -> str:
    if passed:
        return "PASS: every figure within its threshold"
    return "FAIL: " + "; ".join(failures)


def write_json(path: str | Path, payload: dict) -> None:
    from sitl.jsonfile import write_json as write

    write(path, payload)


def _pyplot():
    require("matplotlib").use("Agg")
    return require("matplotlib.pyplot")


def plot_angles_deg(t_s: np.ndarray, angle_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One angle in (−180°, 180°] ready to plot: a NaN inserted where consecutive points wrap across ±180°,
    so that the line breaks there instead of drawing a vertical stroke through the whole axis."""
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(angle_deg, dtype=np.float64)
    wraps = np.flatnonzero(np.abs(np.diff(a)) > 180.0) + 1
    return np.insert(t, wraps, np.nan), np.insert(a, wraps, np.nan)


def initialised_from(q_wxyz: np.ndarray) -> int:
    """Index of the first attitude that is not the identity the daemon sends before its estimator has
    aligned (a 0° yaw that is no estimate)."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    identity = np.all(np.abs(q - np.array([1.0, 0.0, 0.0, 0.0])) < 1e-12, axis=1)
    not_identity = np.flatnonzero(~identity)
    return int(not_identity[0]) if not_identity.size else len(q)


def replay_plots(directory: str | Path, name: str, cmp, *, time_label: str = "recording time (s)") -> list[Path]:
    """attitude.png (roll, pitch, yaw of the daemon against the reference) and error.png; returns the paths.

    Angles are drawn in (−180°, 180°] with the line broken where they wrap; the daemon's attitudes before
    its estimator aligned (the identity) are left out and said in the legend."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    s = cmp.series
    if "ref_body" not in s:
        return []
    plt = _pyplot()
    t = s["msg_t_s"]
    first = initialised_from(s["q_est"])
    est = np.degrees(rot.quat_to_euler(s["q_est"]))
    ref = np.degrees(rot.quat_to_euler(np.where(np.isfinite(s["ref_body"]), s["ref_body"], [1.0, 0, 0, 0])))
    ref[~np.all(np.isfinite(s["ref_body"]), axis=1)] = np.nan
    order = np.argsort(np.where(np.isfinite(t), t, np.inf), kind="stable")  # by time; unmapped (NaN) last
    est_order = order[order >= first]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(10, 7.5), layout="constrained")
    skipped = f", {first} before alignment left out" if first else ""
    for i, label in enumerate(("roll", "pitch", "yaw")):
        axes[i].plot(*plot_angles_deg(t[order], ref[order, i]), lw=1.0, label="reference", color="k")
        axes[i].plot(*plot_angles_deg(t[est_order], est[est_order, i]), lw=0.8, label=f"daemon (MAVLink){skipped}",
                     color="tab:red")
        axes[i].set_ylabel(f"{label} (°)")
        axes[i].grid(alpha=0.3)
    for ax in (axes[0], axes[2]):  # roll and yaw span the circle: a fixed axis shows the wrap as a wrap
        lo, hi = ax.get_ylim()
        if hi - lo > 180:
            ax.set_ylim(-185, 185)
            ax.set_yticks([-180, -90, 0, 90, 180])
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{name}\nATTITUDE_QUATERNION received against the reference (body frame, NED)", fontsize=11)
    axes[-1].set_xlabel(time_label)
    paths = [out / "attitude.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    if "incl_err_deg" in s:
        use = s["use"]
        fig, ax = plt.subplots(figsize=(10, 4), layout="constrained")
        ax.plot(t[use], s["incl_err_deg"], lw=0.8, label="roll/pitch (inclination)")
        ax.plot(t[use], s["head_err_deg"], lw=0.8, label=f"heading (offset {s['heading_offset_deg']:.1f}° removed)")
        ax.set_xlabel(time_label)
        ax.set_ylabel("error (°)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
        fig.suptitle(f"{name}\nattitude error of the daemon's ATTITUDE_QUATERNION", fontsize=11)
        paths.append(out / "error.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def closed_loop_table(result, config) -> str:
    s = result.stream
    tr = result.tracking
    what = f"trajectory {tr['input']}" if tr else f"{'short' if config.short else 'full'} plan"
    lines = [
        f"acf-bridge sitl --closed-loop  ({what}, speed ×{config.speed:g}, "
        f"IMU {config.imu_rate_hz:g} Hz, daemon {config.output_rate_hz:g} Hz)",
        "",
    ]
    if tr:
        lines += [
            f"  tracking the input's reference attitude (true attitude vs setpoint, after {tr['warmup_s']:g} s)",
            f"    {'':<10}{'on the daemon':>14}{'on the truth':>14}{'bound':>10}",
            f"    {'RMSE':<10}{_fmt(tr['chain']['rmse_deg'], '°'):>14}{_fmt(tr['truth']['rmse_deg'], '°'):>14}"
            f"{_fmt(tr['bound_rmse_deg'], '°'):>10}",
            f"    {'max':<10}{_fmt(tr['chain']['max_deg'], '°'):>14}{_fmt(tr['truth']['max_deg'], '°'):>14}"
            f"{_fmt(tr['bound_max_deg'], '°'):>10}",
            f"    (bound: the truth flight's figure + {config.tracking_rmse_margin_deg:g}° RMSE, "
            f"+ {config.tracking_max_margin_deg:g}° max)",
            "",
        ]
    else:
        lines += [
            f"  20° steps: settle into ±2° within the bound {result.settling_bound_s:.2f} s (from the controller design)",
            f"    {'t (s)':>7}  {'target r,p,y (°)':<18}{'on the daemon':>14}{'on the truth':>14}",
        ]
        for st in result.steps:
            target = ",".join(f"{v:g}" for v in st["target_rpy_deg"])
            lines.append(f"    {st['t_s']:>7.2f}  {target:<18}{_fmt(st['settle_s'], ' s'):>14}{_fmt(st['truth_settle_s'], ' s'):>14}")
        lines += [
            "",
            f"  {'hold under gusts (max error)':<34}{_fmt(result.hold_max_deg['chain'], '°')} on the daemon, "
            f"{_fmt(result.hold_max_deg['truth'], '°')} on the truth (bound {result.hold_bound_deg:g}°)",
        ]
    if s:
        err = s.get("attitude_error_deg", {})
        lines += [
            f"  {'estimate vs truth RMSE / max':<34}roll/pitch {_fmt(err.get('rmse', {}).get('roll_pitch'), '°')} / "
            f"{_fmt(err.get('max', {}).get('roll_pitch'), '°')}, heading {_fmt(err.get('rmse', {}).get('heading'), '°')} / "
            f"{_fmt(err.get('max', {}).get('heading'), '°')}",
            f"  {'messages':<34}" + ", ".join(f"{k} {v}" for k, v in s.get("messages", {}).items()),
            f"  {'rate (ATTITUDE_QUATERNION)':<34}{_fmt(s.get('rate_hz'), ' Hz', 1)}",
            f"  {'latency p50 / p99':<34}{_fmt(s.get('latency_ms', {}).get('p50'), ' ms')} / "
            f"{_fmt(s.get('latency_ms', {}).get('p99'), ' ms')}",
            f"  {'lost samples':<34}{s.get('lost_samples')}",
        ]
    events = [e for e in result.events if not e.endswith(AFTER_END)]
    after = [e[: -len(AFTER_END)] for e in result.events if e.endswith(AFTER_END)]
    if events:
        lines += ["", "  events"] + [f"    {e}" for e in events]
    if after:
        lines += ["", "  after the end of the flight (expected, not faults)"] + [f"    {e}" for e in after]
    lines += ["", verdict_line(result.passed, result.failures)]
    return "\n".join(lines)


def closed_loop_plots(directory: str | Path, result) -> list[Path]:
    """closed_loop.png: roll, pitch, yaw of the vehicle flown on the daemon and on the truth, and the setpoint."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    plt = _pyplot()
    c, tr = result.chain, result.truth
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(10, 9))
    e_c, e_t, e_s = (np.degrees(rot.quat_to_euler(q)) for q in (c.q_true, tr.q_true, c.q_set))
    for i, label in enumerate(("roll", "pitch", "yaw")):
        axes[i].plot(c.t_s, e_s[:, i], color="k", lw=0.8, ls="--", label="setpoint")
        axes[i].plot(tr.t_s, e_t[:, i], color="tab:blue", lw=1.0, label="flown on the true attitude")
        axes[i].plot(c.t_s, e_c[:, i], color="tab:red", lw=1.0, label="flown on the daemon's ATTITUDE_QUATERNION")
        axes[i].set_ylabel(f"{label} (°)")
        axes[i].grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[3].plot(tr.t_s, tr.error_deg, color="tab:blue", lw=0.8)
    axes[3].plot(c.t_s, c.error_deg, color="tab:red", lw=0.8)
    axes[3].axhline(result.hold_bound_deg, color="gray", lw=0.6, ls=":")
    axes[3].set_ylabel("error to setpoint (°)")
    axes[3].set_xlabel("simulated time (s)")
    axes[3].grid(alpha=0.3)
    axes[0].set_title("closed loop: the vehicle's true attitude")
    fig.tight_layout()
    path = out / "closed_loop.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths = [path]
    if result.comparison is not None and "ref_body" in result.comparison.series:
        paths += replay_plots(out, "closed loop (estimate vs truth)", result.comparison,
                              time_label="simulated time (s)")
    return paths
