"""Choose acf-plus's parameters by cross-validation over the BROAD trials, and print in-sample and held-out
figures beside VQF's (defaults) from the same run.

The trials are split by *group* into two folds (never a trial of one group in both):

- fold A: rotation (02, 05, 07), tapping (24), attached magnet (33, 35);
- fold B: translation (10, 15, 18), combined (21), vibration (27), stationary magnet (30).

For every point of a small grid each trial is run once. *In-sample*: the point chosen on all trials, scored on
all of them. *Held out*: the point chosen on fold A scored on fold B's trials and the point chosen on fold B
scored on fold A's; the 12 held-out trial scores together give the held-out means.

The selection on a set of trials follows issue 10's order of targets: the *tilt* parameters (``TILT_PARAMS``:
the accelerometer's low-pass and the tilt lead; nothing else in the grid moves the inclination) are chosen by
the set's mean inclination RMSE, then, with those fixed, the rest (the heading's) by its mean total RMSE. Chosen
by total alone (until 2026-12-16) the tilt parameters followed the heading of one fast trial (21: a longer
low-pass shortened its heading error, 3.69° → 3.13°) and the held-out inclination tied VQF's (0.700° against
0.699°); chosen by inclination it is 0.675° held out.

Not in the grid: the magnetometer test's noise figures (``mag_norm_sd``, ``mag_dip_sd_rad``). They are
calibration figures, the spread of an undisturbed field over orientations, to be measured, not fitted to the
error: in the seven undisturbed trials the norm's relative 1σ is 1.8–4.3 %, 2.7 % on average, the default.
Tuned on the error they overfit to whether a fold holds the attached-magnet trials (2026-12-16, the grid
with ``mag_norm_sd`` {0.02, 0.027, 0.04} as well: fold B chose 0.02 and trial 33 scored 3.71° held out against
2.79° at the default; held-out means, A/B and leave one group out, 2.335° / 2.326° selected by total alone and
2.350° / 2.329° selected as here, against 2.215° / 2.215° without it in the grid. The τ_mag range matters too:
with {9, 13, 20, 30} s leave-one-group-out is 2.324°, groups without the stationary magnet choosing 20 s).
A second split, *leave one group out*: for each motion group (rotation, translation, combined, tapping,
vibration, stationary magnet, attached magnet) the point chosen on the other six groups' trials scores that
group's trials (seven choices, each trial held out once).

Usage (the small grid, 81 points: 6–10 min here on 2 shared cores, plus numba's first compile)::

    .venv/bin/python scripts/tune_acf_plus.py [--data ../shared/data/broad] [--grid small|wide] [--json out.json]
"""
from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from estimators import metrics  # noqa: E402
from sitl.evaluation import broad  # noqa: E402
from sitl.run_estimator import run_estimator  # noqa: E402

FOLD_GROUPS = {
    "A": ("rotation", "tapping", "attached_magnet"),
    "B": ("translation", "combined", "vibration", "stationary_magnet"),
}

GRIDS = {
    # the mechanisms' time constants and the two noise-model figures the prototype found sensitive
    "small": {
        "tau_acc_s": [2.0, 3.0, 4.5],
        "tilt_lead_rate_rad_s": [2.0, 4.0, 1e6],   # 1e6: no tilt lead
        "tau_mag_s": [6.0, 9.0, 13.0],
    },
    "wide": {
        "tau_acc_s": [1.5, 2.0, 3.0, 4.5, 6.0],
        "tau_mag_s": [3.0, 4.0, 6.0, 9.0, 13.0],
        "bias_sd_motion_rad_s": [0.0005, 0.0017, 0.005],
        "mag_norm_sd": [0.01, 0.02, 0.04],
        "mag_dip_sd_rad": [0.02, 0.035, 0.07],
    },
}

#: The parameters chosen by mean inclination before the others are chosen by mean total (module docstring).
TILT_PARAMS = ("tau_acc_s", "tilt_lead_rate_rad_s")


MOTION_GROUPS = ("rotation", "translation", "combined", "tapping", "vibration", "stationary_magnet",
                 "attached_magnet")


def motion_group_of(name: str, info) -> str:
    groups = [g for g in broad.groups_of(name, info) if g in MOTION_GROUPS]
    if len(groups) != 1:
        raise ValueError(f"trial {name}: motion groups {groups}; extend MOTION_GROUPS")
    return groups[0]


def fold_of(name: str, info) -> str:
    groups = set(broad.groups_of(name, info))
    folds = [f for f, gs in FOLD_GROUPS.items() if groups & set(gs)]
    if len(folds) != 1:
        raise ValueError(f"trial {name}: groups {sorted(groups)} put it in folds {folds}; extend FOLD_GROUPS")
    return folds[0]


def score(recording, estimator: str, params: dict) -> dict:
    q = run_estimator(recording, estimator, params).quat_wxyz
    mov = recording.movement if recording.movement is not None else np.ones(len(recording), bool)
    r = metrics.broad_rmse_deg(q, recording.ref_quat_wxyz, mov)
    return {k: float(r[k]) for k in broad.METRICS}


def summary(rows: dict[str, dict], names: list[str]) -> dict:
    out = {k: float(np.mean([rows[n][k] for n in names])) for k in broad.METRICS}
    worst = max(names, key=lambda n: rows[n]["total_rmse_deg"])
    out["worst_trial"] = worst
    out["worst_total_rmse_deg"] = rows[worst]["total_rmse_deg"]
    return out


def main(argv=None) -> int:
    return cross_validate("acf-plus", GRIDS, _defaults, __doc__, argv, tilt_params=TILT_PARAMS)


def cross_validate(estimator: str, grids: dict, defaults_of, doc: str, argv=None,
                   tilt_params: tuple[str, ...] = ()) -> int:
    """Run ``estimator`` over every point of a grid on every trial and print the in-sample and held-out
    figures (the module docstring says how); ``defaults_of(points)`` is the grid point equal to the defaults.
    ``tilt_params``: the grid's parameters chosen first, by mean inclination RMSE (none: every parameter by
    mean total RMSE)."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "broad")
    ap.add_argument("--grid", choices=sorted(grids), default="small")
    ap.add_argument("--json", type=Path, help="write every figure to this file too")
    args = ap.parse_args(argv)

    paths = broad.list_trials(args.data)
    info = broad.load_trial_info(args.data)
    from sitl.loaders import load

    recs = {broad.trial_name(p): load(str(p)) for p in paths}
    names = list(recs)
    folds = {n: fold_of(n, info) for n in names}
    grid = grids[args.grid]
    points = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())]
    t0 = time.perf_counter()
    vqf = {n: score(recs[n], "vqf", {}) for n in names}
    results = []
    for i, point in enumerate(points):
        results.append({n: score(recs[n], estimator, point) for n in names})
        if i == 0:
            print(f"first point {time.perf_counter() - t0:.0f} s (includes compilation)", file=sys.stderr)
    print(f"{len(points)} points x {len(names)} trials in {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    def lowest(candidates: list[int], on: list[str], metric: str) -> int:
        means = [float(np.mean([results[i][n][metric] for n in on])) for i in candidates]
        return candidates[int(np.argmin([m if math.isfinite(m) else math.inf for m in means]))]

    tilt = [k for k in tilt_params if k in grid]

    def best(on: list[str]) -> int:
        candidates = list(range(len(points)))
        if tilt:  # the tilt parameters by inclination, then the others by total among the points sharing them
            first = lowest(candidates, on, "inclination_rmse_deg")
            candidates = [i for i in candidates if all(points[i][k] == points[first][k] for k in tilt)]
        return lowest(candidates, on, "total_rmse_deg")

    i_all = best(names)
    chosen = {f: best([n for n in names if folds[n] == f]) for f in FOLD_GROUPS}
    held = {n: results[chosen["B" if folds[n] == "A" else "A"]][n] for n in names}
    in_sample = results[i_all]
    mgroup = {n: motion_group_of(n, info) for n in names}
    chosen_logo = {g: best([n for n in names if mgroup[n] != g]) for g in sorted(set(mgroup.values()))}
    logo = {n: results[chosen_logo[mgroup[n]]][n] for n in names}

    def line(label, rows, on):
        s = summary(rows, on)
        return (f"{label:<38} {s['total_rmse_deg']:6.3f} {s['heading_rmse_deg']:7.3f} {s['inclination_rmse_deg']:7.3f}"
                f"   worst {s['worst_trial']} {s['worst_total_rmse_deg']:.2f}")

    print(f"BROAD, {len(names)} trials in {args.data}, mean RMSE over movement samples, deg "
          f"(grid '{args.grid}', {len(points)} points)")
    print("selection: " + (f"{', '.join(tilt)} by mean inclination, then the rest by mean total" if tilt
                           else "every parameter by mean total"))
    print(f"{'':<38} {'total':>6} {'heading':>7} {'incl.':>7}")
    print(line("VQF defaults", vqf, names))
    defaults = (results[points.index(defaults_of(points))] if defaults_of(points) in points
                else {n: score(recs[n], estimator, {}) for n in names})
    print(line(f"{estimator} defaults", defaults, names))
    print(line(f"{estimator} in-sample (tuned on {len(names)})", in_sample, names))
    print(line(f"{estimator} held out (A->B, B->A)", held, names))
    print(line(f"{estimator} held out (leave 1 group out)", logo, names))
    for f in FOLD_GROUPS:
        on = [n for n in names if folds[n] == f]
        other = "B" if f == "A" else "A"
        print(line(f"  fold {f}: VQF", vqf, on))
        print(line(f"  fold {f}: held out (tuned on {other})", held, on))
        print(line(f"  fold {f}: in-sample (tuned on {f})", results[chosen[f]], on))
    print(f"chosen on all: {points[i_all]}")
    for f in FOLD_GROUPS:
        print(f"chosen on fold {f}: {points[chosen[f]]}")
    for g, i in chosen_logo.items():
        print(f"chosen without {g}: {points[i]}")
    print()
    print(f"total RMSE, deg; in brackets inclination (VQF, {estimator} defaults, held out A/B)")
    print(f"{'trial':<44} {'fold':>4} {'VQF':>6} {'dflt':>6} {'in-s.':>6} {'held':>6} {'LOGO':>6} {'held−VQF':>8}"
          f"   {'incl: VQF':>9} {'dflt':>6} {'held':>6}")
    for n in names:
        v, d, a = vqf[n]["total_rmse_deg"], defaults[n]["total_rmse_deg"], in_sample[n]["total_rmse_deg"]
        h, lg = held[n]["total_rmse_deg"], logo[n]["total_rmse_deg"]
        print(f"{n:<44} {folds[n]:>4} {v:6.2f} {d:6.2f} {a:6.2f} {h:6.2f} {lg:6.2f} {h - v:8.2f}"
              f"   {vqf[n]['inclination_rmse_deg']:9.3f} {defaults[n]['inclination_rmse_deg']:6.3f}"
              f" {held[n]['inclination_rmse_deg']:6.3f}")
    if args.json:
        args.json.write_text(json.dumps({"estimator": estimator, "grid": args.grid, "points": points,
                                         "results": results, "vqf": vqf, "folds": folds,
                                         "motion_groups": mgroup,
                                         "rows": {"vqf": vqf, "defaults": defaults, "in_sample": in_sample,
                                                  "held_out_ab": held, "leave_one_group_out": logo},
                                         "chosen_all": points[i_all], "tilt_params": tilt,
                                         "chosen_fold": {f: points[i] for f, i in chosen.items()},
                                         "chosen_without_group": {g: points[i] for g, i in chosen_logo.items()}},
                                        indent=1))
    return 0


def _defaults(points):
    """The grid point equal to acf-plus's defaults on the grid's parameters, if the grid holds it."""
    from estimators.acf_plus import ACFPlusParams

    d = ACFPlusParams()
    return {k: getattr(d, k) for k in points[0]}


if __name__ == "__main__":
    raise SystemExit(main())
