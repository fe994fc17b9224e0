"""``acf-bridge evaluate``: benchmark estimators on BROAD trials or on the thesis's chapter-6 experiments.

    acf-bridge evaluate broad --data DIR --estimators acf,vqf [--grid FILE] --json OUT [--report DIR]
    acf-bridge evaluate thesis --estimators acf,vqf --json OUT [--report DIR]

Work runs on the local cores (``--jobs``), or on a Dask distributed cluster with ``--scheduler ADDRESS``.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def _common(parser: argparse.ArgumentParser, default_estimators: str) -> None:
    parser.add_argument(
        "--estimators", default=default_estimators,
        help="comma-separated: ours (acf, acf-euler, pcf, tsekf, cf, accmag, gyro) and peers "
        "(vqf, vqf-offline, imufusion, madgwick, mahony: pip install 'acf-bridge[bench]')",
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


def _finite_json(value: Any) -> Any:
    """JSON has no NaN: write it as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_json(v) for v in value]
    return value


def write_json(doc: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_finite_json(doc), indent=2) + "\n")
    log.info("wrote %s", path)


def run(args: argparse.Namespace) -> int:
    if args.benchmark == "broad":
        return _run_broad(args)
    return _run_thesis(args)


def _run_broad(args: argparse.Namespace) -> int:
    from sitl.evaluation import broad

    estimators = broad.parse_estimators(args.estimators)
    grid = broad.load_grid(args.grid) if args.grid else None
    doc = broad.evaluate(
        args.data, estimators, grid=grid, trials_json=args.trials_json, jobs=args.jobs,
        scheduler=args.scheduler, trials=[t.strip() for t in args.trials.split(",")] if args.trials else None,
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


def _run_thesis(args: argparse.Namespace) -> int:
    from sitl.evaluation import broad, thesis

    if args.list:
        for row in thesis.list_rows(args.rate, args.imu, args.sensor_models):
            print(f"{row.key:<28} {row.table:<10} {row.title}")
            print(f"{'':<28} {row.spec}")
        return 0
    estimators = broad.parse_estimators(args.estimators)
    rows = [r.strip() for r in args.rows.split(",")] if args.rows else None
    doc = thesis.evaluate(estimators, rows=rows, rate_hz=args.rate, imu=args.imu, sensor_models=args.sensor_models,
                          corners=args.corners, jobs=args.jobs, scheduler=args.scheduler)
    print(thesis.format_tables(doc))
    if args.json:
        write_json(doc, args.json)
    if args.report:
        from sitl.evaluation import report

        for path in report.thesis_report(doc, args.report):
            log.info("wrote %s", path)
    return 0
