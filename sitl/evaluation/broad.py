"""The BROAD benchmark (Laidig et al., Data 6(7), 2021) for the project's estimators and the peers.

Each estimator runs over each trial with one parameter set; the errors are the benchmark's (total, heading
and inclination RMSE over the ``movement`` samples, ``estimators.metrics``); a trial's score is its total
RMSE, a group's the mean over its trials (``trials.json``), a method's the mean over all trials. With a
parameter grid, the reported set is the one with the lowest mean total RMSE over all trials given: the
benchmark's TAGP (trial-agnostic, grid-searched parameters), one set for every trial.

Work is split into (trial, estimator, parameter set) tasks that ``sitl.evaluation.runner`` runs in this
process, on the local cores or on a Dask cluster, with the same numbers on every path.
"""
from __future__ import annotations

import functools
import itertools
import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from sitl.evaluation.runner import run_tasks
from sitl.run_estimator import make_estimator, run_estimator

log = logging.getLogger(__name__)

METRICS = ("total_rmse_deg", "heading_rmse_deg", "inclination_rmse_deg")
TRIAL_SUFFIXES = (".npz", ".hdf5", ".h5", ".mat")


# ---------------------------------------------------------------------------------------------- estimators

def plain(value: Any) -> Any:
    """A parameter value as JSON: numbers, booleans, strings and lists of them."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value if isinstance(value, str) else str(value)


def estimator_params(name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Every parameter of an estimator with ``overrides`` applied, as JSON values."""
    return {item[0]: plain(item[1]) for item in make_estimator(name, overrides).param_items()}


def parse_estimators(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError("--estimators is empty: give a comma-separated list such as acf,vqf")
    from sitl.evaluation import peers

    for name in names:
        make_estimator(name)  # fails early, with the list of names, on a typo
        if name in peers.PEER_NAMES and not peers.available(name):
            from sitl.extras import MissingExtra

            raise MissingExtra(peers.MODULES[name], "bench", f"the peer estimator {name!r} and the other peers")
    return names


# ---------------------------------------------------------------------------------------------- one trial

@functools.lru_cache(maxsize=2)
def _load(path: str):
    from sitl.loaders import load

    return load(path)


@dataclass(frozen=True)
class TrialTask:
    """One (trial, estimator, parameter set): small and picklable, for any runner."""

    path: str
    estimator: str
    params: tuple[tuple[str, Any], ...] = ()


def run_trial(task: TrialTask) -> dict[str, Any]:
    """The benchmark's three RMSE values (deg) of one estimator on one trial.

    An estimator that raises on one trial does not end a long run: its numbers are NaN and ``error`` says why
    (the command reports such tasks and exits non-zero)."""
    from estimators import metrics

    recording = _load(task.path)
    if recording.ref_quat_wxyz is None:
        raise ValueError(f"{task.path}: no reference orientation; the benchmark needs one")
    try:
        q_sensor = run_estimator(recording, task.estimator, dict(task.params)).quat_wxyz
    except (ArithmeticError, ValueError, RuntimeError) as exc:
        log.error("%s on %s with %s failed: %s", task.estimator, trial_name(Path(task.path)), dict(task.params), exc)
        return {**{key: math.nan for key in METRICS}, "error": f"{type(exc).__name__}: {exc}"}
    movement = recording.movement if recording.movement is not None else np.ones(len(recording), bool)
    rmse = metrics.broad_rmse_deg(q_sensor, recording.ref_quat_wxyz, movement)
    return {key: float(rmse[key]) for key in METRICS}


# ---------------------------------------------------------------------------------------------- trials, groups

def trial_name(path: Path) -> str:
    return path.name[: -len(path.suffix)] if path.suffix else path.name


def list_trials(data_dir: Path) -> list[Path]:
    """The trial files in a directory (one per trial: .npz preferred over .hdf5/.mat of the same name)."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise FileNotFoundError(f"--data {data_dir}: not a directory; give the folder holding the BROAD trials")
    by_name: dict[str, Path] = {}
    for suffix in TRIAL_SUFFIXES:
        for path in sorted(data_dir.glob(f"*{suffix}")):
            by_name.setdefault(trial_name(path), path)
    if not by_name:
        raise FileNotFoundError(
            f"--data {data_dir}: no trial files ({', '.join(TRIAL_SUFFIXES)}); download BROAD from "
            "https://github.com/dlaidig/broad and point --data at its data_hdf5 folder"
        )
    return [by_name[name] for name in sorted(by_name)]


def load_trial_info(data_dir: Path, trials_json: Path | None = None) -> dict[str, Any] | None:
    """trials.json from ``trials_json``, the data folder or its parent (BROAD keeps it one level up)."""
    candidates = [trials_json] if trials_json else [Path(data_dir) / "trials.json", Path(data_dir).parent / "trials.json"]
    for path in candidates:
        if path and Path(path).is_file():
            return _checked_trial_info(Path(path), "--trials-json" if trials_json else "the trials.json beside --data")
    if trials_json:
        raise FileNotFoundError(f"--trials-json {trials_json}: no such file")
    return None


def _checked_trial_info(path: Path, flag: str = "--trials-json") -> dict[str, Any]:
    """BROAD's trials.json: ``{"trials": {name: {"groups": [...]}}, "groups": [{"name": ...}, ...]}``, or a
    ValueError naming the file (``flag``: how it was found) and what is wrong (read before any trial runs)."""
    fix = ("give BROAD's own trials.json (its repository's top folder), or leave --trials-json out"
           if flag == "--trials-json" else "replace it with BROAD's own, or move it away (groups then come from the "
           "trial names)")
    try:
        info = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{flag} {path}: not valid JSON ({exc}); {fix}") from None
    trials = info.get("trials", {}) if isinstance(info, dict) else None
    groups = info.get("groups", []) if isinstance(info, dict) else None
    if not (isinstance(trials, dict) and all(isinstance(t, dict) and isinstance(t.get("groups"), list)
                                             for t in trials.values())
            and isinstance(groups, list) and all(isinstance(g, dict) and "name" in g for g in groups)):
        raise ValueError(f"{flag} {path}: not BROAD's layout (an object with \"trials\": {{name: "
                         f"{{\"groups\": [...]}}}} and \"groups\": [{{\"name\": ...}}]); {fix}")
    return info


_NAME_GROUPS = (
    ("undisturbed", "undisturbed"), ("disturbed", "disturbed"), ("rotation", "rotation"),
    ("translation", "translation"), ("combined", "combined"), ("slow", "slow"), ("fast", "fast"),
    ("tapping", "tapping"), ("vibration", "vibration"), ("stationary_magnet", "stationary_magnet"),
    ("attached_magnet", "attached_magnet"), ("office", "office_environment"), ("mixed", "mixed"),
)


def groups_of(name: str, info: dict[str, Any] | None) -> list[str]:
    """The groups a trial belongs to: from trials.json, else read off BROAD's naming scheme."""
    if info and name in info.get("trials", {}):
        return list(info["trials"][name]["groups"])
    words = name.lower()
    groups = ["all_trials"]
    for key, group in _NAME_GROUPS:
        if re.search(rf"(^|_){key}(_|$)", words) and not (key == "disturbed" and "undisturbed" in words):
            groups.append(group)
    if "undisturbed" in groups:
        groups.append("with_breaks" if "with_breaks" in words else "no_breaks")
    return groups


def group_order(info: dict[str, Any] | None, present: Iterable[str]) -> list[str]:
    present = set(present)
    ordered = [g["name"] for g in info.get("groups", [])] if info else [g for _, g in _NAME_GROUPS]
    ordered = ["all_trials", *[g for g in ordered if g != "all_trials"]]
    return [g for g in ordered if g in present] + sorted(present - set(ordered))


# ---------------------------------------------------------------------------------------------- grid (TAGP)

def load_grid(path: Path) -> dict[str, dict[str, list[Any]]]:
    """A parameter grid: ``{estimator: {parameter: [values...]}}`` in TOML or JSON.

    TOML::

        [acf]
        k_p = [0.5, 1.0, 2.0]
        [vqf]
        tau_acc_s = [1.0, 3.0, 10.0]

    A scalar stands for a one-value list. The search is over the Cartesian product per estimator.
    """
    path = Path(path)
    text = path.read_text()
    if path.suffix.lower() == ".json":
        grid = json.loads(text)
    else:
        try:
            import tomllib
        except ModuleNotFoundError:  # Python < 3.11
            import tomli as tomllib
        grid = tomllib.loads(text)
    if not isinstance(grid, dict) or not all(isinstance(v, dict) for v in grid.values()):
        raise ValueError(f"--grid {path}: expected tables of parameter lists, e.g. [vqf] tau_acc_s = [1.0, 3.0]")
    out: dict[str, dict[str, list[Any]]] = {}
    for est, table in grid.items():
        out[est] = {}
        for key, values in table.items():
            values = list(values) if isinstance(values, (list, tuple)) else [values]
            if not values:
                raise ValueError(f"--grid {path}: [{est}] {key} is an empty list")
            out[est][key] = values
    return out


def grid_points(table: dict[str, list[Any]] | None) -> list[tuple[tuple[str, Any], ...]]:
    if not table:
        return [()]
    keys = list(table)
    values = [v if isinstance(v, (list, tuple)) else [v] for v in (table[k] for k in keys)]
    return [tuple(zip(keys, combo)) for combo in itertools.product(*values)]


def _mean(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=float)
    return float(arr.mean()) if arr.size else math.nan


# ---------------------------------------------------------------------------------------------- the benchmark

def evaluate(
    data_dir: Path,
    estimator_names: Sequence[str],
    *,
    grid: dict[str, dict[str, list[Any]]] | None = None,
    trials_json: Path | None = None,
    jobs: int | None = None,
    scheduler: str | None = None,
    trials: Sequence[str] | None = None,
) -> dict[str, Any]:
    """The benchmark's results as the JSON document of ``acf-bridge evaluate broad``."""
    paths = list_trials(Path(data_dir))
    if trials:
        wanted = set(trials)
        paths = [p for p in paths if trial_name(p) in wanted]
        missing = wanted - {trial_name(p) for p in paths}
        if missing:
            raise FileNotFoundError(f"--trials: not in {data_dir}: {', '.join(sorted(missing))}")
    grid = grid or {}
    for est in grid:
        if est not in estimator_names:
            log.warning("--grid has a table for %r, which is not in --estimators; it is ignored", est)
    points = {est: grid_points(grid.get(est)) for est in estimator_names}
    for est, pts in points.items():
        for point in pts:
            try:  # a wrong parameter name or value fails before the long run, naming the grid's entry
                make_estimator(est, dict(point))
            except ValueError as exc:
                if not grid.get(est):
                    raise
                raise ValueError(f"--grid [{est}] {', '.join(f'{k} = {v!r}' for k, v in point)}: {exc}") from None
    # trial-major order, so consecutive tasks on one worker reuse the loaded trial
    tasks = [
        TrialTask(str(path), est, point)
        for path in paths
        for est in estimator_names
        for point in points[est]
    ]
    log.info("BROAD: %d trials x %d estimators, %d tasks", len(paths), len(estimator_names), len(tasks))
    results = run_tasks(run_trial, tasks, jobs=jobs, scheduler=scheduler, label="broad")
    by_task = {(t.estimator, t.params, trial_name(Path(t.path))): r for t, r in zip(tasks, results)}

    names = [trial_name(p) for p in paths]
    chosen: dict[str, tuple[tuple[str, Any], ...]] = {}
    search: dict[str, list[dict[str, Any]]] = {}
    for est in estimator_names:
        scores = []
        for point in points[est]:
            score = _mean([by_task[(est, point, n)]["total_rmse_deg"] for n in names])
            scores.append(score)
        finite = [s if math.isfinite(s) else math.inf for s in scores]
        chosen[est] = points[est][int(np.argmin(finite))]
        if len(points[est]) > 1:
            search[est] = [
                {"params": {k: plain(v) for k, v in point}, "mean_total_rmse_deg": score}
                for point, score in zip(points[est], scores)
            ]

    info = load_trial_info(Path(data_dir), trials_json)
    out_trials = {n: {est: by_task[(est, chosen[est], n)] for est in estimator_names} for n in names}
    members: dict[str, list[str]] = {}
    for n in names:
        for g in groups_of(n, info):
            members.setdefault(g, []).append(n)
    out_groups = {
        g: {
            est: {m: _mean([out_trials[n][est][m] for n in members[g]]) for m in METRICS}
            for est in estimator_names
        }
        for g in group_order(info, members)
    }
    doc: dict[str, Any] = {
        "trials": out_trials,
        "groups": out_groups,
        "params": {est: estimator_params(est, dict(chosen[est])) for est in estimator_names},
        "meta": {
            "data": str(Path(data_dir)),
            "n_trials": len(names),
            "group_members": {g: members[g] for g in out_groups},
            "trials_json": info is not None,
        },
    }
    if search:
        doc["grid"] = search
    failures = [f"{t.estimator} {dict(t.params)} on {trial_name(Path(t.path))}: {r['error']}"
                for t, r in zip(tasks, results) if "error" in r]
    if failures:
        doc["meta"]["failures"] = failures
    return doc


# ---------------------------------------------------------------------------------------------- tables

def format_tables(doc: dict[str, Any]) -> str:
    """Plain-text tables: total RMSE per trial, and the three RMSE per group, estimators side by side."""
    ests = list(next(iter(doc["groups"].values())).keys()) if doc["groups"] else []
    width = max([len(e) for e in ests] + [7])
    lines = ["total RMSE per trial, deg"]
    name_w = max([len(n) for n in doc["trials"]] + [5])
    lines.append(f"{'trial':<{name_w}}  " + "  ".join(f"{e:>{width}}" for e in ests))
    for name, row in doc["trials"].items():
        lines.append(f"{name:<{name_w}}  " + "  ".join(f"{row[e]['total_rmse_deg']:>{width}.2f}" for e in ests))
    lines.append("")
    lines.append("per group, mean over its trials: total / heading / inclination RMSE, deg")
    group_w = max([len(g) + 5 for g in doc["groups"]] + [10])
    cell = max(width, 17)
    lines.append(f"{'group (n)':<{group_w}}  " + "  ".join(f"{e:>{cell}}" for e in ests))
    for group, row in doc["groups"].items():
        n = len(doc.get("meta", {}).get("group_members", {}).get(group, []))
        label = f"{group} ({n})"
        cells = [
            f"{row[e]['total_rmse_deg']:5.2f}/{row[e]['heading_rmse_deg']:5.2f}/{row[e]['inclination_rmse_deg']:5.2f}"
            for e in ests
        ]
        lines.append(f"{label:<{group_w}}  " + "  ".join(f"{c:>{cell}}" for c in cells))
    if doc.get("grid"):
        lines.append("")
        lines.append("grid search (TAGP: lowest mean total RMSE over all trials)")
        for est, rows in doc["grid"].items():
            best = min(rows, key=lambda r: r["mean_total_rmse_deg"] if math.isfinite(r["mean_total_rmse_deg"]) else math.inf)
            lines.append(f"  {est}: {len(rows)} sets, best {best['mean_total_rmse_deg']:.2f} deg with {best['params']}")
    return "\n".join(lines)
