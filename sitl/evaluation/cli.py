"""``acf-bridge evaluate``: benchmark estimators on BROAD trials or on the thesis's chapter-6 experiments.

    acf-bridge evaluate broad --data DIR --estimators acf,vqf [--grid FILE] --json OUT [--report DIR]
    acf-bridge evaluate thesis --estimators acf,vqf --json OUT [--report DIR]

Work runs on the local cores (``--jobs``), or on a Dask distributed cluster with ``--scheduler ADDRESS``.
"""
from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path
from typing import Any

from bridge.errors import InputError, check_readable_file, check_writable
from sitl.extras import require

log = logging.getLogger(__name__)


def _common(parser: argparse.ArgumentParser, default_estimators: str) -> None:
    from estimators import NAMES
    from sitl.evaluation.peers import PEER_NAMES

    parser.add_argument(
        "--estimators", default=default_estimators,
        help=f"comma-separated: ours ({', '.join(NAMES)}) and peers ({', '.join(PEER_NAMES)}: pip install "
        "'acf-bridge[bench]')",
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the results as JSON here")
    parser.add_argument("--report", type=Path, metavar="DIR", help="write PNG plots and Markdown tables here")
    parser.add_argument("--jobs", type=int, default=None, help="local processes (default: every core; 1: serial)")
    parser.add_argument(
        "--scheduler", metavar="ADDRESS",
        help="run the tasks on this Dask distributed scheduler (tcp://host:8786) instead of locally",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    broad = sub.add_parser("broad", help="BROAD trials: total, heading and inclination RMSE per trial and group")
    broad.add_argument("--data", type=Path, required=True, metavar="DIR", help="folder of BROAD trials (.npz/.hdf5/.mat)")
    broad.add_argument("--grid", type=Path, metavar="FILE",
                       help="TOML/JSON parameter grid {estimator: {param: [values]}}; reports the best common set (TAGP)")
    broad.add_argument("--trials-json", type=Path, metavar="FILE",
                       help="BROAD's trials.json with the groups (default: in DIR or its parent)")
    broad.add_argument("--trials", metavar="LIST", help="comma-separated subset of trial names")
    _common(broad, "acf")
    thesis = sub.add_parser("thesis", help="the chapter-6 experiments (tables 6.3-6.16) through each estimator")
    thesis.add_argument("--rows", metavar="LIST", help="comma-separated rows, key prefixes or groups: rotary (sine, dual-axis, steps), extacc "
                        "(tables 6.3-6.16), sine, steps, shake/, ... (default: all; see --list)")
    thesis.add_argument("--list", action="store_true", help="list the rows and exit")
    thesis.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                        help="sample rate of the simulated MTi (default 100; the thesis's ran at 30)")
    thesis.add_argument("--imu", default="mti", choices=("mti", "ideal"), help="IMU errors (default mti: noise, bias)")
    thesis.add_argument("--corners", default="defaults", choices=("defaults", "thesis"),
                        help="filter corners: each estimator's defaults, or the thesis's (G_LA 2.513, G_H 0.3 rad/s)")
    thesis.add_argument("--sensor-models", default="ideal", metavar="FILE",
                        help="sensor dynamics of the simulated IMU (ideal, thesis-mti, thesis-mti-rig or a file); estimators with "
                        "a sensor_models parameter are designed for the same models")
    _common(thesis, "acf")


def write_json(doc: dict[str, Any], path: Path) -> None:
    from sitl.jsonfile import write_json as write

    log.info("wrote %s", write(path, doc))


def run(args: argparse.Namespace) -> int:
    if args.json:
        check_writable(args.json, "--json")
    if args.report:
        check_writable(args.report, "--report", folder=True)
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs {args.jobs}", "not a number of processes", "give 1 or more (or leave it out)")
    if args.benchmark == "broad":
        return _run_broad(args)
    return _run_thesis(args)


def _checked(call, *args, **kwargs):
    """A validating call whose ValueError / FileNotFoundError / RuntimeError already name the flag and the fix
    (the evaluation's input checks): as InputError."""
    try:
        return call(*args, **kwargs)
    except InputError:
        raise
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        raise InputError(str(exc)) from exc


def _check_trials(paths: list[Path]) -> None:
    """Every trial readable before hours of work start: a cut .npz (its zip directory is at the end) or a
    foreign .hdf5 is found here, by reading only its index."""
    import zipfile

    for path in paths:
        check_readable_file(path, "BROAD trial")
        suffix = path.suffix.lower()
        ok = True
        if suffix == ".npz":
            ok = zipfile.is_zipfile(path)
        elif suffix in (".hdf5", ".h5"):
            ok = require("h5py").is_hdf5(path)
        if not ok:
            raise InputError(path, f"not a readable {suffix} file (cut short, or another format)",
                             "copy the trial again in full, or remove it from the folder")


def _run_broad(args: argparse.Namespace) -> int:
    from sitl.evaluation import broad

    paths = _checked(broad.list_trials, args.data)  # the cheap checks first: no estimator loaded yet
    if args.grid:
        check_readable_file(args.grid, "grid file")
    if args.trials_json:
        check_readable_file(args.trials_json, "trials.json")
        _checked(broad.load_trial_info, args.data, args.trials_json)
    estimators = _checked(broad.parse_estimators, args.estimators)
    grid = _checked(_read_grid, broad, args.grid) if args.grid else None
    trials = [t.strip() for t in args.trials.split(",") if t.strip()] if args.trials is not None else None
    if trials == []:
        raise InputError(f"--trials {args.trials!r}", "names no trial",
                         "give trial names (the file names without suffix), or leave --trials out for all")
    if trials:
        paths = [p for p in paths if broad.trial_name(p) in set(trials)]
    _check_trials(paths)
    doc = _checked(
        broad.evaluate,
        args.data, estimators, grid=grid, trials_json=args.trials_json, jobs=args.jobs,
        scheduler=args.scheduler, trials=trials,
    )
    print(broad.format_tables(doc))
    if args.json:
        write_json(doc, args.json)
    if args.report:
        from sitl.evaluation import report

        for path in report.broad_report(doc, args.report):
            log.info("wrote %s", path)
    failures = doc["meta"].get("failures", [])
    if failures:
        log.error("%d task(s) failed (NaN in the tables):\n  %s", len(failures), "\n  ".join(failures))
        return 1
    return 0


def _read_grid(broad, path: Path):
    """broad.load_grid, with a file that is not TOML/JSON said as such."""
    try:
        return broad.load_grid(path)
    except UnicodeDecodeError:
        raise ValueError(f"--grid {path}: not a text file; write the grid as TOML or JSON") from None
    except Exception as exc:
        if type(exc).__name__ != "TOMLDecodeError":
            raise
        raise ValueError(f"--grid {path}: not valid TOML ({exc}); fix the line it names") from None


def _run_thesis(args: argparse.Namespace) -> int:
    from sitl.evaluation import broad, inputs, thesis

    if not (math.isfinite(args.rate) and args.rate > 0):
        raise InputError(f"--rate {args.rate}", "not a sample rate", "give a positive rate in Hz, e.g. --rate 100")
    inputs.sensor_models(args.sensor_models)
    if args.list:
        for row in thesis.list_rows(args.rate, args.imu, args.sensor_models):
            print(f"{row.key:<28} {row.table:<10} {row.title}")
            print(f"{'':<28} {row.spec}")
        return 0
    estimators = _checked(broad.parse_estimators, args.estimators)
    rows = [r.strip() for r in args.rows.split(",") if r.strip()] if args.rows is not None else None
    if rows == []:
        raise InputError(f"--rows {args.rows!r}", "names no row", "give rows, prefixes or groups (rotary, extacc, "
                         "sine, ...; 'acf-bridge evaluate thesis --list' lists them), or leave --rows out for all")
    _checked(thesis.select_rows, thesis.list_rows(args.rate, args.imu, args.sensor_models), rows)
    _checked(thesis.check_estimators, estimators, args.sensor_models, args.corners)
    doc = _checked(thesis.evaluate, estimators, rows=rows, rate_hz=args.rate, imu=args.imu,
                   sensor_models=args.sensor_models, corners=args.corners, jobs=args.jobs, scheduler=args.scheduler)
    print(thesis.format_tables(doc))
    if args.json:
        write_json(doc, args.json)
    if args.report:
        from sitl.evaluation import report

        for path in report.thesis_report(doc, args.report):
            log.info("wrote %s", path)
    return 0
