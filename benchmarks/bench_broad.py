"""Each estimator over each BROAD trial in ../shared/data/broad: per-trial and mean total RMSE (deg).

    .venv/bin/python benchmarks/bench_broad.py [--estimators acf,pcf,...] [--data DIR]

The benchmark's metric (../shared/data/broad/README.md, ``estimators.metrics``): total error
``2·acos(|e_w|)`` of ``e = q ⊗ r⁻¹`` over the samples flagged ``movement``, RMSE per trial, mean over trials,
one parameter set (each estimator's defaults) for all trials. BROAD's z-up sensor is mounted into FRD with
``rotations.MOUNTING_Z_UP`` (the loader's declared mounting) and the estimate rotated back to the sensor frame.
Skips with a message when the data is absent. Prints figures; asserts nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import estimators  # noqa: E402
from estimators import metrics  # noqa: E402
from estimators import rotations as R  # noqa: E402

DEFAULT_DATA = ROOT.parent / "shared" / "data" / "broad"


def run_trial(name: str, d: dict) -> tuple[float, float]:
    m = R.MOUNTING_Z_UP
    out = estimators.make(name).batch(R.sensor_to_body(d["imu_gyr"], m), R.sensor_to_body(d["imu_acc"], m),
                                      R.sensor_to_body(d["imu_mag"], m), 1.0 / float(d["sampling_rate"]))
    q_sensor = R.body_to_sensor_quat(out.quat_wxyz, m)
    ref = R.enu_to_ned_quat(d["opt_quat"])
    mov = np.asarray(d["movement"], dtype=bool)
    rmse = metrics.broad_rmse_deg(q_sensor, ref, mov)["total_rmse_deg"]
    total, _, _ = metrics.broad_errors_rad(q_sensor, ref)
    return rmse, float(np.degrees(np.nanmax(total[mov])))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimators", default=",".join(estimators.NAMES))
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    args = ap.parse_args()
    paths = sorted(args.data.glob("*.npz")) if args.data.is_dir() else []
    if not paths:
        print(f"no BROAD trials in {args.data} (../shared absent?): nothing to benchmark")
        return 0
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    trials = []
    for p in paths:
        with np.load(p) as f:
            trials.append((p.stem, {k: f[k] for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement",
                                                       "sampling_rate")}))
    table = {}
    for name in names:
        t0 = time.perf_counter()
        table[name] = [run_trial(name, d) for _, d in trials]
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    width = max(len(t) for t, _ in trials)
    print(f"total RMSE (deg) per trial; in brackets the worst total error on movement samples\n")
    print(f"{'trial':{width}s} " + " ".join(f"{n:>16s}" for n in names))
    for i, (trial, _) in enumerate(trials):
        print(f"{trial:{width}s} " + " ".join(f"{table[n][i][0]:7.2f} [{table[n][i][1]:6.1f}]" for n in names))
    print(f"{'mean':{width}s} " + " ".join(f"{np.mean([r[0] for r in table[n]]):7.2f}         " for n in names))
    print(f"{'worst trial':{width}s} " + " ".join(f"{max(r[0] for r in table[n]):7.2f}         " for n in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
