"""Reports of the evaluation: PNG plots (matplotlib, headless) and Markdown tables.

Every function takes the results the commands compute (the JSON documents, a ``Design``) and returns the
paths it wrote, so a report is always a view of numbers that are also in the JSON.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sitl.extras import require


def _pyplot():
    require("matplotlib").use("Agg")
    return require("matplotlib.pyplot")


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]], digits: int = 2) -> str:
    """A GitHub Markdown table; numbers to ``digits`` decimals, NaN/None as a dash."""
    head = "| " + " | ".join(header) + " |"
    rule = "|" + "|".join("---" if i == 0 else "---:" for i in range(len(header))) + "|"
    body = ["| " + " | ".join(_fmt(v, digits) for v in row) + " |" for row in rows]
    return "\n".join([head, rule, *body])


# ---------------------------------------------------------------------------------------------- BROAD

def broad_markdown(doc: dict[str, Any]) -> str:
    """Per group: mean total RMSE per estimator (bold: the lowest), then heading and inclination."""
    groups = doc["groups"]
    ests = list(next(iter(groups.values())).keys()) if groups else []
    members = doc.get("meta", {}).get("group_members", {})
    parts = []
    for metric, title in (("total_rmse_deg", "total RMSE"), ("heading_rmse_deg", "heading RMSE"),
                          ("inclination_rmse_deg", "inclination RMSE")):
        rows = []
        for group, row in groups.items():
            values = [row[e][metric] for e in ests]
            finite = [v for v in values if v is not None and math.isfinite(v)]
            best = min(finite) if finite else None
            cells = [f"**{v:.2f}**" if best is not None and v == best else _fmt(v) for v in values]
            rows.append([f"{group} ({len(members.get(group, []))})", *cells])
        parts.append(f"{title}, deg (mean over the group's trials)\n\n" + markdown_table(["group (trials)", *ests], rows))
    trials = doc["trials"]
    rows = [[name, *[row[e]["total_rmse_deg"] for e in ests]] for name, row in trials.items()]
    parts.append("total RMSE per trial, deg\n\n" + markdown_table(["trial", *ests], rows))
    return "\n\n".join(parts) + "\n"


def broad_report(doc: dict[str, Any], out_dir: Path) -> list[Path]:
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    md = out_dir / "broad.md"
    md.write_text(broad_markdown(doc))
    written.append(md)

    groups = doc["groups"]
    ests = list(next(iter(groups.values())).keys()) if groups else []
    names = list(groups)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(names) * max(len(ests), 1) / 2), 4.0))
    width = 0.8 / max(len(ests), 1)
    x = np.arange(len(names))
    for i, est in enumerate(ests):
        vals = [groups[g][est]["total_rmse_deg"] for g in names]
        vals = [np.nan if v is None else v for v in vals]
        ax.bar(x + (i - (len(ests) - 1) / 2) * width, vals, width, label=est)
    ax.set_xticks(x, names, rotation=45, ha="right")
    ax.set_ylabel("total RMSE, deg")
    ax.set_title("BROAD: mean total RMSE per group of trials")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize="small", ncol=min(len(ests), 5))
    fig.tight_layout()
    path = out_dir / "broad_groups.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)

    for est, rows in doc.get("grid", {}).items():
        fig, ax = plt.subplots(figsize=(6, 3.5))
        scores = [r["mean_total_rmse_deg"] for r in rows]
        ax.plot(range(len(scores)), scores, "o-")
        ax.set_xticks(range(len(scores)), ["\n".join(f"{k}={v}" for k, v in r["params"].items()) for r in rows],
                      fontsize="x-small", rotation=90)
        ax.set_ylabel("mean total RMSE, deg")
        ax.set_title(f"BROAD grid search: {est}")
        fig.tight_layout()
        path = out_dir / f"broad_grid_{est}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


# ---------------------------------------------------------------------------------------------- design

def _bode(ax_mag, ax_phase, w, h, label):
    ax_mag.semilogx(w, 20 * np.log10(np.abs(h)), label=label)
    ax_phase.semilogx(w, np.degrees(np.unwrap(np.angle(h))), label=label)


def _bode_figure(plt, title: str, w: np.ndarray, curves: dict[str, np.ndarray], path: Path) -> Path:
    fig, (ax_mag, ax_phase) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
    for label, h in curves.items():
        _bode(ax_mag, ax_phase, w, h, label)
    ax_mag.set_ylabel("gain, dB")
    ax_phase.set_ylabel("phase, deg")
    ax_phase.set_xlabel("frequency, rad/s")
    ax_mag.set_title(title)
    for ax in (ax_mag, ax_phase):
        ax.grid(True, which="both", alpha=0.3)
    ax_mag.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def design_plots(design, rate_hz: float, out_dir: Path, form: str = "error") -> list[Path]:
    """Bode plots of the design: the filters, the paths P, the compensators, and the compensated chains
    (``Design.chain_response``, continuous and as run at ``rate_hz``: the definition ``acf-bridge design``
    prints), the chains drawn as their deviation from 0 dB / 0° on a fixed axis."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    w = np.logspace(-3, np.log10(0.45 * 2 * np.pi * rate_hz), 500)
    m = design.models
    comp = {"C_AG": design.c_ag.freqresp(w), "C_MG": design.c_mg.freqresp(w)}
    if m.has_correction:
        comp.update({"D_AG": design.d_ag.freqresp(w), "C'_AG = C_AG·D_AG": design.c_ag_final.freqresp(w)})
    else:
        comp["C_AG (= C'_AG: no D_AG)"] = comp.pop("C_AG")
    written = [
        _bode_figure(plt, "filters (4.1), (4.2), (4.4)", w,
                     {"G_LA": design.g_la.freqresp(w), "G_H": design.g_h.freqresp(w), "G_LM": design.g_lm.freqresp(w)},
                     out_dir / "bode_filters.png"),
        _bode_figure(plt, f"paths P (4.3), (4.5), models {m.name}", w,
                     {"P_AG": design.p_ag.freqresp(w), "P_MG": design.p_mg.freqresp(w)}, out_dir / "bode_paths.png"),
        _bode_figure(plt, "compensators (4.6), (4.7), (6.1)", w, comp, out_dir / "bode_compensators.png"),
    ]
    curves = {}
    for label in ("attitude", "heading"):
        curves[f"{label}, continuous"] = design.chain_response(w, path=label, form=form)
        curves[f"{label}, {rate_hz:g} Hz"] = design.chain_response(w, path=label, dt_s=1.0 / rate_hz, form=form)
    fig, (ax_mag, ax_phase) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
    gains = {k: 20 * np.log10(np.abs(h)) for k, h in curves.items()}
    phases = {k: np.degrees(np.angle(h)) for k, h in curves.items()}
    styles = ["-", "--", "-", "--"]
    for (k, g), ls in zip(gains.items(), styles):
        ax_mag.semilogx(w, np.where(np.abs(g) < 1e-9, 0.0, g), ls, label=k)   # rounding noise drawn as 0
    for (k, ph), ls in zip(phases.items(), styles):
        ax_phase.semilogx(w, np.where(np.abs(ph) < 1e-9, 0.0, ph), ls, label=k)
    g_lim = max(0.1, 1.1 * max(float(np.max(np.abs(g))) for g in gains.values()))
    p_lim = max(1.0, 1.1 * max(float(np.max(np.abs(p))) for p in phases.values()))
    ax_mag.set_ylim(-g_lim, g_lim)
    ax_phase.set_ylim(-p_lim, p_lim)
    for ax in (ax_mag, ax_phase):
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        ax.grid(True, which="both", alpha=0.3)
    ax_mag.set_ylabel("gain of O'/θ, dB")
    ax_phase.set_ylabel("phase of O'/θ, deg")
    ax_phase.set_xlabel("frequency, rad/s")
    ax_mag.set_title(f"compensated chain O'/θ for a sensor with models {m.name} (0 dB, 0° is exact)", fontsize="medium")
    ax_mag.legend(fontsize="small")
    fig.tight_layout()
    path = out_dir / "bode_chain.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    return written


def identify_plot(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Measured frequency responses of each sensor path with the fitted models."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for path_name, data in result["paths"].items():
        w = np.asarray(data["w_rad_s"])
        h = np.asarray(data["h_re"]) + 1j * np.asarray(data["h_im"])
        fit = np.asarray(data["fit_re"]) + 1j * np.asarray(data["fit_im"])
        fig, (ax_mag, ax_phase) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
        ax_mag.semilogx(w, 20 * np.log10(np.abs(h)), "o", ms=3, label="measured")
        ax_mag.semilogx(w, 20 * np.log10(np.abs(fit)), "-", label=f"fit {data['model']}")
        ax_phase.semilogx(w, np.degrees(np.angle(h)), "o", ms=3)
        ax_phase.semilogx(w, np.degrees(np.angle(fit)), "-")
        ax_mag.set_ylabel("gain, dB")
        ax_phase.set_ylabel("phase, deg")
        ax_phase.set_xlabel("frequency, rad/s")
        ax_mag.set_title(f"sensor path {path_name}: sensor angle / reference angle")
        ax_mag.legend(fontsize="small")
        for ax in (ax_mag, ax_phase):
            ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        p = out_dir / f"identify_{path_name}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    return written


# ---------------------------------------------------------------------------------------------- thesis

def thesis_markdown(doc: dict[str, Any]) -> str:
    """The rotary-table rows and the claims as Markdown; the external-acceleration tables as one summary per
    experiment (mean over the tilt states of the max and std of the pitch and roll errors)."""
    ests = doc["estimators"]
    rows = doc["rows"]
    parts = []
    sine = [r for r in rows.values() if r["kind"] == "sine"]
    if sine:
        body = [[f"{r['info']['axis']} {r['info']['freq_hz']:g} Hz",
                 *[f"{r['results'][e]['amplitude_db']:+.2f} dB ({r['results'][e]['phase_deg']:+.1f}°)" for e in ests]]
                for r in sine]
        parts.append("6.3 single-axis sine ±10°: amplitude response (phase)\n\n" + markdown_table(["axis, f", *ests], body))
    dual = [r for r in rows.values() if r["kind"] == "dual"]
    if dual:
        body = [[f"pitch amplitude error, deg, {r['info']['freq_hz']:g} Hz",
                 *[r["results"][e]["pitch_amplitude_error_deg"] for e in ests]] for r in dual]
        body += [[f"roll SD, deg, {r['info']['freq_hz']:g} Hz", *[r["results"][e]["roll_std_deg"] for e in ests]]
                 for r in dual]
        parts.append("6.4 dual-axis (20° about X, ±10° sine about Y)\n\n" + markdown_table(["", *ests], body, digits=3))
    steps = [r for r in rows.values() if r["kind"] == "steps"]
    for r in steps:
        body = []
        for j, s in enumerate(r["results"][ests[0]]["steps"]):
            cells = []
            for e in ests:
                st = r["results"][e]["steps"][j]
                settle = "never" if st["settling_s"] is None or not math.isfinite(st["settling_s"]) \
                    else f"{st['settling_s']:.2f} s"  # JSON keeps inf (not settled) as null
                cells.append(f"{settle} / {st['steady_state_deg']:+.2f}°")
            body.append([f"{s['step_deg']:+.0f}°", *cells])
        parts.append(f"6.5 steps about {r['info']['axis']}: settling time (5 % band) / steady-state error\n\n"
                     + markdown_table(["step", *ests], body))
    ext = [r for r in rows.values() if r["kind"] == "extacc"]
    if ext:
        by_exp: dict[str, list] = {}
        for r in ext:
            by_exp.setdefault(r["info"]["experiment"], []).append(r)
        body = []
        for exp, group in by_exp.items():
            t_pitch, t_roll = group[0]["info"]["tables"]
            for angle, number in (("pitch", t_pitch), ("roll", t_roll)):
                used = [g for g in group if angle == "pitch" or not g.get("reference", {}).get("gimbal_lock")]
                cells = []
                for e in ests:
                    if not used:
                        cells.append("–")
                        continue
                    mx = np.mean([g["results"][e][angle]["max_deg"] for g in used])
                    sd = np.mean([g["results"][e][angle]["std_deg"] for g in used])
                    cells.append(f"{mx:.2f} / {sd:.2f}")
                body.append([f"6.{number} {exp} {angle} ({len(used)})", *cells])
        parts.append("6.6 external acceleration (tables 6.3–6.16): max / std of the error, deg, mean over "
                     "table 6.2's tilt states (in brackets: how many; roll leaves out the states at 90° pitch, where "
                     "the ZYX roll is undefined)\n\n"
                     + markdown_table(["table, experiment, angle (tilts)", *ests], body))
    if doc.get("claims"):
        claim_names = list(dict.fromkeys(c["claim"] for items in doc["claims"].values() for c in items))
        body = []
        for name in claim_names:
            cells = []
            for e in ests:
                c = next((c for c in doc["claims"].get(e, []) if c["claim"] == name), None)
                if c is None:
                    cells.append("–")
                    continue
                measured = "never settles" if c["measured"] is None else f"{c['measured']:+.2f}"
                cells.append(f"{measured} {'holds' if c['holds'] else '**fails**'}")
            body.append([name, *cells])
        parts.append("the thesis's claims, worst case over the rows (dB, deg or s)\n\n"
                     + markdown_table(["claim", *ests], body))
    return "\n\n".join(parts) + "\n"


def thesis_report(doc: dict[str, Any], out_dir: Path) -> list[Path]:
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    md = out_dir / "thesis.md"
    md.write_text(thesis_markdown(doc))
    written.append(md)
    ests = doc["estimators"]
    sine = [r for r in doc["rows"].values() if r["kind"] == "sine"]
    if sine:
        fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True)
        for ax, axis in zip(axes, ("y", "x")):
            rows = [r for r in sine if r["info"]["axis"] == axis]
            f = [r["info"]["freq_hz"] for r in rows]
            for e in ests:
                ax.semilogx(f, [r["results"][e]["amplitude_db"] for r in rows], "o-", label=e)
            ax.axhspan(-0.5, 0.5, color="0.9", zorder=0, label="±0.5 dB (thesis)")
            ax.set_title(f"sine ±10° about {axis}")
            ax.set_xlabel("frequency, Hz")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylabel("amplitude response, dB")
        axes[0].legend(fontsize="small")
        fig.tight_layout()
        p = out_dir / "thesis_amplitude.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    ext = [r for r in doc["rows"].values() if r["kind"] == "extacc"]
    if ext:
        exps = list(dict.fromkeys(r["info"]["experiment"] for r in ext))
        fig, ax = plt.subplots(figsize=(9, 4))
        width = 0.8 / max(len(ests), 1)
        x = np.arange(len(exps))
        for i, e in enumerate(ests):
            vals = []
            for exp in exps:
                worst = [max(r["results"][e]["pitch"]["max_deg"], r["results"][e]["roll"]["max_deg"])
                         for r in ext if r["info"]["experiment"] == exp and not r.get("reference", {}).get("gimbal_lock")]
                vals.append(float(np.mean(worst)) if worst else np.nan)
            ax.bar(x + (i - (len(ests) - 1) / 2) * width, vals, width, label=e)
        ax.set_xticks(x, exps, rotation=30, ha="right")
        ax.set_ylabel("max pitch/roll error, deg\n(mean over tilts, 90° pitch left out)")
        ax.set_title("6.6 external acceleration")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize="small", ncol=min(len(ests), 5))
        fig.tight_layout()
        p = out_dir / "thesis_external_acceleration.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    return written
