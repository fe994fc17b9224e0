#!/usr/bin/env python3
"""Generate docs/results.md, the README's results section, from the evaluation commands. Never edit it by hand.

    .venv/bin/python scripts/make_results.py [--data ../shared/data/broad] [--grid scripts/broad_grid.toml]

It runs, as a user would:

    acf-bridge evaluate broad --data DATA --estimators LIST [--grid FILE] --json ... --report ...
    acf-bridge evaluate thesis --estimators THESIS_LIST --json ... --report ...          (100 Hz, ideal models)
    acf-bridge evaluate thesis --estimators THESIS_LIST --rate 30 --sensor-models thesis-mti --corners thesis ...
    acf-bridge evaluate thesis ... --rate 30 --sensor-models thesis-mti-rig --corners thesis --rows rotary ...
    acf-bridge evaluate thesis ... --rate 30 --sensor-models thesis-mti --corners defaults --rows rotary ...

(``--only thesis`` reruns the thesis commands alone and keeps the BROAD sections' JSON of the last run)

then writes the Markdown with the data, the machine, the commit and the exact commands, and keeps the JSON
and PNG files beside it (docs/results/). The numbers in docs/results.md are the JSON's, formatted.
"""
from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

OURS = "acf-plus,acf,acf-euler,pcf,tsekf,cf,accmag,gyro"
PEERS = "vqf,vqf-offline,imufusion,madgwick,mahony"
#: The chapter-6 runs: ours that the tables concern, and VQF in the place of the thesis's Xsens Kalman filter.
THESIS_ESTIMATORS = "acf-plus,acf,acf-euler,pcf,tsekf,cf,vqf"
#: The command groups ``--only`` names: the chapter-6 simulations, BROAD with every estimator, the two
#: cross-validations (scripts/tune_*.py) and tsekf's 'before' run from a clone of an older commit.
GROUPS = ("thesis", "broad", "cv", "before")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def _memory_gib() -> str:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return f"{int(line.split()[1]) / 2**20:.1f} GiB"
    except OSError:
        pass
    return "unknown"


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "absent"


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> list[str]:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:
        cores = os.cpu_count()
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    return [
        f"- machine: {_cpu()}, {cores} cores available, {_memory_gib()} RAM, {platform.system()} "
        f"{platform.release()}; load average at the start {load} (the machine was shared)",
        f"- Python {platform.python_version()}, numpy {_version('numpy')}, scipy {_version('scipy')}, "
        f"numba {_version('numba')}; peers: vqf {_version('vqf')}, imufusion {_version('imufusion')}, "
        f"ahrs {_version('ahrs')}",
        f"- acf-bridge commit {_git('rev-parse', '--short', 'HEAD')}"
        + (" (with uncommitted changes)" if _git("status", "--porcelain", "--untracked-files=no") else ""),
    ]


def _commit() -> str:
    # the code's state: the commands' own outputs (docs/, the README's results section) do not count
    dirty = _git("status", "--porcelain", "--untracked-files=no", "--", ".", ":!docs", ":!README.md")
    return _git("rev-parse", "--short", "HEAD") + ("+changes" if dirty else "")


def _run(cmd: list[str], stdout: Path | None = None, cwd: Path = ROOT) -> float:
    """Run one command (stdout to the log, or to ``stdout``), return its wall-clock time. In another checkout
    (``cwd``) the code is imported from there."""
    print("+", shlex.join(cmd), flush=True)
    env = dict(os.environ, PYTHONPATH=str(cwd)) if cwd != ROOT else None
    start = time.monotonic()
    with open(stdout, "w") if stdout else open(os.devnull, "w") as sink:
        code = subprocess.run(cmd, cwd=cwd, env=env, stdout=sink if stdout else sys.stderr).returncode
    if code not in (0, 1):  # 1: some tasks failed; their NaNs and the failures are in the JSON
        raise SystemExit(f"{shlex.join(cmd)} exited with {code}")
    return time.monotonic() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "broad")
    parser.add_argument("--grid", type=Path, help="also search this parameter grid (the benchmark's TAGP)")
    parser.add_argument("--estimators", default=f"{OURS},{PEERS}")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results.md")
    parser.add_argument("--jobs", type=int, default=None)
    parser.add_argument("--only", default=None,
                        help="comma-separated command groups to rerun (thesis, broad, cv, before); the others' "
                             "records and JSON (docs/results/) are kept from their last run")
    parser.add_argument("--reuse", action="store_true",
                        help="do not rerun: rewrite the Markdown from the JSON of the last run (docs/results/)")
    parser.add_argument("--before", default=None, metavar="COMMIT",
                        help="with group 'before': a clean clone of this commit runs tsekf on BROAD, for the "
                             "before/after table")
    args = parser.parse_args(argv)

    from sitl.evaluation import report, thesis
    from sitl.evaluation.peers import PEER_NAMES, available

    names = [n for n in args.estimators.split(",") if n not in PEER_NAMES or available(n)]
    missing = [n for n in args.estimators.split(",") if n not in names]
    estimators = ",".join(names)
    assets = args.out.parent / "results"
    assets.mkdir(parents=True, exist_ok=True)
    exe = [str(Path(sys.executable).parent / "acf-bridge")]
    py = [sys.executable]
    jobs = ["--jobs", str(args.jobs)] if args.jobs else []
    started = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    header = machine()
    groups = set(GROUPS) if args.only is None else {g.strip() for g in args.only.split(",") if g.strip()}
    if args.reuse:
        groups = set()
    unknown = groups - set(GROUPS)
    if unknown:
        raise SystemExit(f"--only {args.only}: unknown groups {sorted(unknown)}; give some of {', '.join(GROUPS)}")

    def rel(p: Path) -> str:
        return os.path.relpath(p.resolve(), ROOT)

    # one record per command: [shown command, seconds, commit, output JSON (relative), started (UTC)]; kept
    # across runs (records written before the start time was kept have four fields)
    records_path = assets / "commands.json"
    records = {r[3] if len(r) > 3 else r[0]: list(r) for r in
               (json.loads(records_path.read_text()) if records_path.is_file() else [])}
    thesis_ests = ",".join(n for n in THESIS_ESTIMATORS.split(",") if n in names)

    def shown(cmd: list[str]) -> str:
        text = shlex.join(["acf-bridge", *cmd[1:]] if cmd[0] == exe[0] else [".venv/bin/python", *cmd[1:]])
        return text.replace(str(args.data), rel(args.data)).replace(str(ROOT) + "/", "")

    def run(group: str, cmd: list[str], out: Path, stdout: Path | None = None, cwd: Path = ROOT,
            commit: str | None = None) -> None:
        """Run one command of ``group`` if that group is rerun, and record it (the code it ran) as we go."""
        if group not in groups:
            return
        at = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        seconds = _run(cmd, stdout, cwd)
        records[rel(out)] = [shown(cmd), seconds, commit or _commit(), rel(out), at]
        records_path.write_text(json.dumps(list(records.values()), indent=1) + "\n")
        (assets / "machine.json").write_text(json.dumps({"started": started, "header": header}, indent=1) + "\n")

    for rate, extra, name, report_too in (
            (None, [], "thesis", True),
            ("30", ["--sensor-models", "thesis-mti", "--corners", "thesis"], "thesis_30hz_thesis_mti", True),
            ("30", ["--rows", "rotary", "--sensor-models", "thesis-mti-rig", "--corners", "thesis"],
             "thesis_30hz_thesis_mti_rig", False),
            ("30", ["--rows", "rotary", "--sensor-models", "thesis-mti", "--corners", "defaults"],
             "thesis_30hz_thesis_mti_defaults", False)):
        cmd = [*exe, "evaluate", "thesis", "--estimators", thesis_ests, *extra, *(["--rate", rate] if rate else []),
               "--json", str(assets / f"{name}.json"),
               *(["--report", str(assets / name)] if report_too else []), *jobs]
        run("thesis", cmd, assets / f"{name}.json")
    run("broad", [*exe, "evaluate", "broad", "--data", str(args.data), "--estimators", estimators,
                  "--json", str(assets / "broad.json"), "--report", str(assets / "broad"), *jobs],
        assets / "broad.json")
    if args.grid:
        run("broad", [*exe, "evaluate", "broad", "--data", str(args.data), "--estimators", estimators,
                      "--grid", str(args.grid), "--json", str(assets / "broad_tagp.json"),
                      "--report", str(assets / "broad_tagp"), *jobs], assets / "broad_tagp.json")
    for est in ("acf_plus", "tsekf"):
        run("cv", [*py, str(ROOT / "scripts" / f"tune_{est}.py"), "--data", str(args.data),
                   "--json", str(assets / f"{est}_cv.json")], assets / f"{est}_cv.json",
            stdout=assets / f"{est}_cv.txt")
    if "before" in groups:
        if not args.before:
            raise SystemExit("group 'before' needs --before COMMIT (the commit whose tsekf is 'before')")
        clone = Path(tempfile.mkdtemp(prefix="make_results_before_"))
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        subprocess.run(["git", "checkout", "-q", args.before], cwd=clone, check=True)
        cmd = [*exe, "evaluate", "broad", "--data", str(args.data), "--estimators", "tsekf",
               "--json", str(assets / "broad_tsekf_before.json")]
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True,
                                text=True, check=True).stdout.strip()
        run("before", cmd, assets / "broad_tsekf_before.json", cwd=clone, commit=commit)
    if not groups or "thesis" not in groups:
        saved = json.loads((assets / "machine.json").read_text())
        started, header = saved["started"], saved["header"]

    def made_by(out: str) -> str:
        """The command that made ``docs/results/<out>``, its commit and wall time, for beside its tables."""
        r = records.get(f"docs/results/{out}")
        if r is None:
            raise SystemExit(f"docs/results/{out}: no record of the command that made it; rerun its group")
        return f"Made by `{r[0]}` at commit `{r[2]}` ({r[1]:.0f} s wall time on this machine)."

    broad_doc = json.loads((assets / "broad.json").read_text())
    thesis_doc = json.loads((assets / "thesis.json").read_text())
    cond_doc = json.loads((assets / "thesis_30hz_thesis_mti.json").read_text())
    rig_doc = json.loads((assets / "thesis_30hz_thesis_mti_rig.json").read_text())
    dflt_doc = json.loads((assets / "thesis_30hz_thesis_mti_defaults.json").read_text())
    n_trials = broad_doc["meta"]["n_trials"]

    md: list[str] = [
        "# Results",
        "",
        f"Generated by `scripts/make_results.py` on {started}; do not edit by hand, rerun the script.",
        "",
        "## Where and how",
        "",
        f"- data: BROAD (Laidig et al., Data 6(7), 2021, CC BY 4.0), the {n_trials} trials in `{rel(args.data)}` "
        "of the benchmark's 39: the figures are indicative, not the benchmark's full score; the chapter-6 "
        "experiments are simulated (`sitl.sim.scenarios`, MTi-class noise and bias, truth as the reference)",
        *header,
        "- parameters: every estimator with its defaults (one set for all trials), unless a TAGP section follows"
        + ("" if not missing else f"; not installed and left out: {', '.join(missing)}"),
        "",
        "Every table below names the command that made it and the commit it ran at (the commands run one "
        "after another, and the code may change between them: where two sections disagree for the same "
        "parameters, their commits are why).",
        "",
        "Metric (BROAD): with `e = q ⊗ r⁻¹`, total error `2·acos(|e_w|)`, heading `2·atan(|e_z/e_w|)`, inclination "
        "`2·acos(√(e_w² + e_z²))`, RMSE over the trial's movement samples with a reference; a group's figure is "
        "the mean over its trials.",
        "",
        "## BROAD, default parameters",
        "",
        made_by("broad.json"),
        "",
        *([f"Failed tasks (NaN in the tables): {'; '.join(broad_doc['meta']['failures'])}", ""]
          if broad_doc["meta"].get("failures") else []),
        report.broad_markdown(broad_doc).strip(),
        "",
        "![BROAD groups](results/broad/broad_groups.png)",
        "",
    ]
    tagp_path = assets / "broad_tagp.json"
    tagp = json.loads(tagp_path.read_text()) if args.grid and tagp_path.is_file() else None
    if tagp is not None:
        md += [
            f"## BROAD, best common parameters over the grid `{rel(args.grid)}` (TAGP)",
            "",
            made_by("broad_tagp.json"),
            "",
            "The parameter set with the lowest mean total RMSE over these trials, one set for all of them, per "
            "estimator (ours and the peers alike). With only part of BROAD, the choice is tuned to these trials.",
            "",
            report.broad_markdown(tagp).strip().split("\n\ntotal RMSE per trial")[0],
            "",
            "Chosen parameters:",
            "",
            *[f"- `{est}`: " + ", ".join(f"{k} = {tagp['params'][est][k]}" for k in rows[0]["params"])
              + f" (of {len(rows)} sets)"
              for est, rows in tagp.get("grid", {}).items()],
            "",
        ]
    md += [
        "## The thesis's chapter-6 experiments in the thesis's conditions (30 Hz, thesis-mti, the thesis's corners)",
        "",
        made_by("thesis_30hz_thesis_mti.json"),
        "",
        "The simulated MTi runs at the thesis's 30 Hz (table 3.1) with the identified dynamics (3.1)–(3.3) applied "
        "exactly to the motion's angle, MTi-class noise and bias; `acf`, `acf-euler` and `cf` are designed for "
        "the same models (no D_AG: the simulated sensor has no rig residual) with the thesis's corners (G_LA "
        "2.513 rad/s, G_H 0.3 rad/s, G_LM 2.513 rad/s). VQF stands in the place of the Xsens Kalman filter the "
        "thesis compared with (a KF-class filter; the MTi's own is not simulable). Each table's conditions, "
        "assumptions and definitions are the command's own, printed with its output:",
        "",
        *[f"    {line}" for line in thesis.conditions(cond_doc)],
        "",
        thesis.DEFINITIONS,
        "",
        report.thesis_markdown(cond_doc).strip(),
        "",
        *(_versus_lines(cond_doc)),
        "![amplitude response](results/thesis_30hz_thesis_mti/thesis_amplitude.png)",
        "",
        "## The rotary-table rows on the thesis's rig (30 Hz, thesis-mti-rig)",
        "",
        made_by("thesis_30hz_thesis_mti_rig.json"),
        "",
        "The same sensor with the rig's residual 1/D_AG on its tilt motions (what (6.1) was fitted to), and the "
        "estimators applying D_AG against it, as the thesis did.",
        "",
        report.thesis_markdown(rig_doc).strip(),
        "",
        "## The rotary-table rows at 30 Hz with thesis-mti and the BROAD-tuned defaults",
        "",
        made_by("thesis_30hz_thesis_mti_defaults.json"),
        "",
        "Each estimator's default corners (`acf`: G_H 0.05 rad/s, G_LM 0.1 rad/s), designed for thesis-mti.",
        "",
        report.thesis_markdown(dflt_doc).strip(),
        "",
        "## The chapter-6 experiments at 100 Hz with ideal sensor models (noise and timing only)",
        "",
        made_by("thesis.json"),
        "",
        "With ideal models F_low + F_high ≡ 1: this run does not test the compensator, only the sensors' noise "
        "and bias, the observer under external acceleration and the sample timing; BROAD-tuned defaults.",
        "",
        report.thesis_markdown(thesis_doc).strip(),
        "",
        *(_versus_lines(thesis_doc)),
        "![amplitude response](results/thesis/thesis_amplitude.png)",
        "",
    ]
    for est, title in (("acf_plus", "acf-plus"), ("tsekf", "tsekf")):
        cv_path = assets / f"{est}_cv.json"
        if cv_path.is_file():
            md += _cv_section(title, json.loads(cv_path.read_text()), made_by(f"{est}_cv.json"),
                              f"results/{est}_cv.txt")
    before_path = assets / "broad_tsekf_before.json"
    if before_path.is_file():
        md += _before_after_section(json.loads(before_path.read_text()), broad_doc,
                                    made_by("broad_tsekf_before.json"), made_by("broad.json"))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(md) + "\n")
    print(f"wrote {args.out}")
    # the BROAD line says when BROAD ran, not when this script last ran (an --only thesis run keeps BROAD's)
    broad_at = measured_at(records, rel(assets / "broad.json"), started)
    write_readme_section(ROOT / "README.md", readme_summary(broad_doc, tagp, thesis_doc, cond_doc, broad_at, n_trials))
    return 0


CV_ROWS = (("vqf", "VQF, defaults"), ("defaults", "{est}, defaults"),
           ("in_sample", "{est}, in-sample (the best point on all trials)"),
           ("held_out_ab", "{est}, **held out** (A→B, B→A)"),
           ("leave_one_group_out", "{est}, **held out** (leave one group out)"))


def _cv_section(est: str, cv: dict, made: str, printout: str) -> list[str]:
    """In-sample and held-out figures of one cross-validation (scripts/tune_*.py --json), with VQF's."""
    rows, folds = cv["rows"], cv["folds"]
    names = list(rows["vqf"])
    mean = lambda row, k: sum(row[n][k] for n in names) / len(names)

    def worst_excess(row):
        n = max(names, key=lambda t: row[t]["total_rmse_deg"] - rows["vqf"][t]["total_rmse_deg"])
        return f"{row[n]['total_rmse_deg'] - rows['vqf'][n]['total_rmse_deg']:+.2f} ({n.split('_')[0]})"

    tilt = cv.get("tilt_params") or []
    selection = (f"{', '.join(f'`{k}`' for k in tilt)} by the lowest mean inclination RMSE, then the others by the "
                 "lowest mean total RMSE" if tilt else "lowest mean total RMSE")
    fold_text = "; ".join(f"{f} = " + ", ".join(sorted(n.split("_")[0] for n in names if folds[n] == f))
                          for f in sorted(set(folds.values())))
    out = [
        f"## {est} on BROAD: defaults, in-sample and held out (cross-validation by group)",
        "",
        made,
        "",
        f"Grid `{cv['grid']}` of `scripts/tune_{est.replace('-', '_')}.py`, {len(cv['points'])} points over "
        + ", ".join(f"`{k}` {{{', '.join(str(v) for v in vals)}}}" for k, vals in _grid_values(cv['points']).items())
        + f"; folds by group: {fold_text}. *Held out*: each trial scored with the point chosen ({selection}) on "
        "the other fold; *leave one group out*: each motion group scored with the point chosen on the "
        f"others. Mean RMSE over movement samples, degrees, VQF from the same run. The full printout: "
        f"[{printout}]({printout}).",
        "",
        "| | total | heading | inclination | worst excess over VQF (total) |",
        "|---|---:|---:|---:|---|",
    ]
    for key, label in CV_ROWS:
        row = rows[key]
        out.append(f"| {label.format(est=est)} | {mean(row, 'total_rmse_deg'):.3f} | "
                   f"{mean(row, 'heading_rmse_deg'):.3f} | {mean(row, 'inclination_rmse_deg'):.3f} | "
                   + ("" if key == "vqf" else worst_excess(row)) + " |")
    out += ["", "Chosen: on all trials " + _point(cv["chosen_all"]) + "; "
            + "; ".join(f"on fold {f} {_point(pt)}" for f, pt in cv["chosen_fold"].items()) + "; "
            + "; ".join(f"without {g} {_point(pt)}" for g, pt in cv["chosen_without_group"].items()) + ".", "",
            "total RMSE per trial, deg", "",
            "| trial | fold | VQF | defaults | in-sample | held out (A/B) | held out (LOGO) |",
            "|---|---|---:|---:|---:|---:|---:|"]
    for n in names:
        out.append(f"| {n} | {folds[n]} | " + " | ".join(f"{rows[k][n]['total_rmse_deg']:.2f}" for k, _ in CV_ROWS)
                   + " |")
    return out + [""]


def _grid_values(points: list[dict]) -> dict:
    keys = list(points[0])
    return {k: sorted({pt[k] for pt in points}) for k in keys}


def _point(pt: dict) -> str:
    return "(" + ", ".join(f"{k} {v}" for k, v in pt.items()) + ")"


def _before_after_section(before: dict, after: dict, made_before: str, made_after: str) -> list[str]:
    """tsekf per trial, defaults: the older commit's run against the current BROAD run (and VQF's)."""
    names = list(after["trials"])
    cell = lambda doc, est, n, k="total_rmse_deg": doc["trials"][n][est][k]
    out = ["## tsekf before and after the field test (issue 10), defaults, per trial", "",
           f"Before: {made_before}", "", f"After and VQF: {made_after}", "",
           "total RMSE over movement samples, deg", "",
           "| | " + " | ".join(n.split("_")[0] for n in names) + " | mean |",
           "|---|" + "---:|" * (len(names) + 1)]
    for label, doc, est in (("tsekf before", before, "tsekf"), ("tsekf after", after, "tsekf"),
                            ("VQF", after, "vqf")):
        vals = [cell(doc, est, n) for n in names]
        out.append(f"| {label} | " + " | ".join(f"{v:.2f}" for v in vals) + f" | {sum(vals) / len(vals):.2f} |")
    for k, title in (("heading_rmse_deg", "heading"), ("inclination_rmse_deg", "inclination")):
        b = sum(cell(before, "tsekf", n, k) for n in names) / len(names)
        a = sum(cell(after, "tsekf", n, k) for n in names) / len(names)
        out.append("")
        out.append(f"Mean {title} RMSE: before {b:.2f}°, after {a:.2f}°.")
    return out + [""]


def _versus_lines(doc: dict) -> list[str]:
    vs = doc.get("versus")
    if not vs:
        return []
    per = ", ".join(f"{k} {v[0]} of {v[1]}" for k, v in vs["per_metric"].items())
    return [f"\"The ACF beats the KF in most rows\", measured row by row (`{vs['baseline']}` in the KF's place, "
            f"tables 6.3–6.16, gimbal-lock roll rows left out): `{vs['estimator']}` has the smaller value in "
            f"{vs['all'][0]} of {vs['all'][1]} row-metrics ({per}): {'holds' if vs['holds'] else 'does not hold'}.",
            ""]


def measured_at(records: dict, out: str, fallback: str) -> str:
    """When the command that wrote ``out`` started (its record's fifth field), else ``fallback``: the start of
    the last run that rewrote machine.json, which is when every group ran before the field was kept."""
    record = records.get(out) or []
    return record[4] if len(record) > 4 else fallback


README_BEGIN = "<!-- results: generated by scripts/make_results.py, do not edit -->"
README_END = "<!-- end of results -->"


def readme_summary(broad_doc: dict, tagp: dict | None, thesis_doc: dict, cond_doc: dict,
                   started: str, n_trials: int) -> list[str]:
    """The README's results section: the BROAD score per estimator and the thesis's claims, from the JSON."""
    overall = broad_doc["groups"]["all_trials"]
    best = {} if tagp is None else tagp["groups"]["all_trials"]
    order = sorted(overall, key=lambda e: overall[e]["total_rmse_deg"])
    lines = [
        f"BROAD, mean total RMSE over the {n_trials} trials in `../shared/data/broad` (indicative: the benchmark "
        f"has 39), one parameter set for all trials; measured {started}:",
        "",
        "| estimator | defaults, deg | best common set (TAGP), deg |",
        "|---|---:|---:|",
        *[f"| `{e}` | {overall[e]['total_rmse_deg']:.2f} | "
          + (f"{best[e]['total_rmse_deg']:.2f}" if e in best and e in (tagp or {}).get("grid", {}) else "")
          + " |" for e in order],
        "",
        "The thesis's chapter-6 claims for `acf`, simulated (100 Hz, ideal sensor dynamics, BROAD-tuned defaults / "
        "30 Hz with the thesis's identified MTi models and corners; docs/results.md):",
        "",
        "| claim | 100 Hz, ideal | 30 Hz, thesis-mti |",
        "|---|---:|---:|",
    ]
    cond = {c["claim"]: c for c in cond_doc.get("claims", {}).get("acf", [])}
    for c in thesis_doc.get("claims", {}).get("acf", []):
        other = cond.get(c["claim"])
        cell = lambda x: f"{x['measured']:+.2f} ({'holds' if x['holds'] else 'fails'})"
        lines.append(f"| {c['claim']} | {cell(c)} | {cell(other) if other else 'not run'} |")
    return lines


def write_readme_section(readme: Path, lines: list[str]) -> None:
    """Replace the text between the README's result markers (they must be there) with ``lines``."""
    text = readme.read_text()
    if README_BEGIN not in text or README_END not in text:
        raise SystemExit(f"{readme}: the markers {README_BEGIN!r} and {README_END!r} are missing: put them "
                         "where the results section belongs")
    head, rest = text.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    readme.write_text(head + README_BEGIN + "\n" + "\n".join(lines) + "\n" + README_END + tail)
    print(f"wrote the results section of {readme}")


if __name__ == "__main__":
    sys.exit(main())
