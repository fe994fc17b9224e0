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
import time
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

OURS = "acf-plus,acf,acf-euler,pcf,tsekf,cf,accmag,gyro"
PEERS = "vqf,vqf-offline,imufusion,madgwick,mahony"
#: The chapter-6 runs: ours that the tables concern, and VQF in the place of the thesis's Xsens Kalman filter.
THESIS_ESTIMATORS = "acf-plus,acf,acf-euler,pcf,tsekf,cf,vqf"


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


def _run(cmd: list[str]) -> float:
    """Run one command (stdout to the log), return its wall-clock time."""
    print("+", shlex.join(cmd), flush=True)
    start = time.monotonic()
    code = subprocess.run(cmd, cwd=ROOT, stdout=sys.stderr).returncode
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
    parser.add_argument("--only", choices=("thesis",),
                        help="rerun only these commands; the others' JSON (docs/results/) is kept from the last run")
    parser.add_argument("--reuse", action="store_true",
                        help="do not rerun: rewrite the Markdown from the JSON of the last run (docs/results/)")
    args = parser.parse_args(argv)

    from sitl.evaluation import report, thesis
    from sitl.evaluation.peers import PEER_NAMES, available

    names = [n for n in args.estimators.split(",") if n not in PEER_NAMES or available(n)]
    missing = [n for n in args.estimators.split(",") if n not in names]
    estimators = ",".join(names)
    assets = args.out.parent / "results"
    assets.mkdir(parents=True, exist_ok=True)
    exe = [str(Path(sys.executable).parent / "acf-bridge")]
    jobs = ["--jobs", str(args.jobs)] if args.jobs else []
    started = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    header = machine()

    def rel(p: Path) -> str:
        return os.path.relpath(p.resolve(), ROOT)

    commands: list[tuple[str, float]] = []
    if args.reuse:
        commands = [tuple(c) for c in json.loads((assets / "commands.json").read_text())]
        run_commands = False
    else:
        run_commands = True
    if args.only:
        # keep the other commands' records; the thesis ones are replaced as they run
        commands = [tuple(c) for c in json.loads((assets / "commands.json").read_text())
                    if " evaluate thesis " not in c[0]]
    thesis_ests = ",".join(n for n in THESIS_ESTIMATORS.split(",") if n in names)

    def run(cmd: list[str]) -> float:
        return _run(cmd) if run_commands else math.nan

    def shown(cmd: list[str]) -> str:
        text = shlex.join(["acf-bridge", *cmd[1:]])
        return text.replace(str(args.data), rel(args.data)).replace(str(ROOT) + "/", "")

    def record(item: tuple[str, float]) -> None:
        if run_commands:  # the code each command ran (others may commit while the script runs), saved as we go
            commands.append((*item, _commit()))
            (assets / "commands.json").write_text(json.dumps(commands, indent=1) + "\n")
            (assets / "machine.json").write_text(json.dumps({"started": started, "header": header}, indent=1) + "\n")

    thesis_cmd = [*exe, "evaluate", "thesis", "--estimators", thesis_ests, "--json", str(assets / "thesis.json"),
                  "--report", str(assets / "thesis"), *jobs]
    record((shown(thesis_cmd), run(thesis_cmd)))
    cond_cmd = [*exe, "evaluate", "thesis", "--estimators", thesis_ests, "--rate", "30",
                "--sensor-models", "thesis-mti", "--corners", "thesis",
                "--json", str(assets / "thesis_30hz_thesis_mti.json"),
                "--report", str(assets / "thesis_30hz_thesis_mti"), *jobs]
    record((shown(cond_cmd), run(cond_cmd)))
    rig_cmd = [*exe, "evaluate", "thesis", "--estimators", thesis_ests, "--rows", "rotary", "--rate", "30",
               "--sensor-models", "thesis-mti-rig", "--corners", "thesis",
               "--json", str(assets / "thesis_30hz_thesis_mti_rig.json"), *jobs]
    record((shown(rig_cmd), run(rig_cmd)))
    dflt_cmd = [*exe, "evaluate", "thesis", "--estimators", thesis_ests, "--rows", "rotary", "--rate", "30",
                "--sensor-models", "thesis-mti", "--corners", "defaults",
                "--json", str(assets / "thesis_30hz_thesis_mti_defaults.json"), *jobs]
    record((shown(dflt_cmd), run(dflt_cmd)))
    run_thesis_only = args.only == "thesis"
    if run_thesis_only:
        run_commands = False  # the BROAD commands below are not rerun: their JSON of the last run is used
    broad_cmd = [*exe, "evaluate", "broad", "--data", str(args.data), "--estimators", estimators,
                 "--json", str(assets / "broad.json"), "--report", str(assets / "broad"), *jobs]
    record((shown(broad_cmd), run(broad_cmd)))
    if args.grid:
        grid_cmd = [*exe, "evaluate", "broad", "--data", str(args.data), "--estimators", estimators,
                    "--grid", str(args.grid), "--json", str(assets / "broad_tagp.json"),
                    "--report", str(assets / "broad_tagp"), *jobs]
        record((shown(grid_cmd), run(grid_cmd)))
    if not run_commands and not run_thesis_only:
        saved = json.loads((assets / "machine.json").read_text())
        started, header = saved["started"], saved["header"]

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
        "Commands (wall-clock time on this machine):",
        "",
        *[f"    {c[0]}    # {c[1]:.0f} s, at commit {c[2] if len(c) > 2 else '?'}" for c in commands],
        "",
        *(["The code changed between these commands (other work was being committed meanwhile): where two "
           "sections disagree for the same parameters, the commits above are why.", ""]
          if len({c[2] for c in commands if len(c) > 2}) > 1 else []),
        "Metric (BROAD): with `e = q ⊗ r⁻¹`, total error `2·acos(|e_w|)`, heading `2·atan(|e_z/e_w|)`, inclination "
        "`2·acos(√(e_w² + e_z²))`, RMSE over the trial's movement samples with a reference; a group's figure is "
        "the mean over its trials.",
        "",
        "## BROAD, default parameters",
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
        "The same sensor with the rig's residual 1/D_AG on its tilt motions (what (6.1) was fitted to), and the "
        "estimators applying D_AG against it, as the thesis did.",
        "",
        report.thesis_markdown(rig_doc).strip(),
        "",
        "## The rotary-table rows at 30 Hz with thesis-mti and the BROAD-tuned defaults",
        "",
        "Each estimator's default corners (`acf`: G_H 0.05 rad/s, G_LM 0.1 rad/s), designed for thesis-mti.",
        "",
        report.thesis_markdown(dflt_doc).strip(),
        "",
        "## The chapter-6 experiments at 100 Hz with ideal sensor models (noise and timing only)",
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(md) + "\n")
    print(f"wrote {args.out}")
    write_readme_section(ROOT / "README.md", readme_summary(broad_doc, tagp, thesis_doc, cond_doc, started, n_trials))
    return 0


def _versus_lines(doc: dict) -> list[str]:
    vs = doc.get("versus")
    if not vs:
        return []
    per = ", ".join(f"{k} {v[0]} of {v[1]}" for k, v in vs["per_metric"].items())
    return [f"\"The ACF beats the KF in most rows\", measured row by row (`{vs['baseline']}` in the KF's place, "
            f"tables 6.3–6.16, gimbal-lock roll rows left out): `{vs['estimator']}` has the smaller value in "
            f"{vs['all'][0]} of {vs['all'][1]} row-metrics ({per}): {'holds' if vs['holds'] else 'does not hold'}.",
            ""]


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
