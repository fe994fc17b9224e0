"""Throughput and latency of every estimator (issues 2 and 10, Speed): prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_estimators.py [--samples N] [--calls N] [--cpu K]

- batch throughput (samples/s) of ``Estimator.batch`` on one core (the process is pinned to one CPU), best
  of ``--repeats`` repetitions, wall clock and process CPU time (on a shared machine CPU time is the steadier
  figure);
- the same for ``vqf.VQF(...).updateBatch`` (9D) measured in the same run, pinned to the same CPU, its
  repetitions interleaved with the estimators' (each round times every peer once, so a load change on the
  machine affects all of them alike), and each estimator's ratio to it;
- a streaming ``update()`` from Python: the median wall µs of single calls (perf_counter_ns around each), and
  the process CPU µs per call over blocks of ``--calls`` calls (best block): on a loaded machine the first is
  inflated when another process shares the core, the second is not;
- the same two figures for VQF's streaming ``update`` (pure 9D, one sample from Python) beside them.

Data: the first BROAD trial in ../shared/data/broad tiled to N samples if present, else a synthetic motion.
Targets: issue 2, ``acf`` batch ≥ 1,000,000 samples/s and ≥ VQF's; issue 10, ``acf-plus`` batch ≥ VQF's
``updateBatch`` in the same run and ``update`` ≤ 10 µs median; printed at the end for acf-plus, acf, pcf and tsekf.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import estimators  # noqa: E402
from estimators import rotations as R  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "broad"


def load_data(n: int):
    paths = sorted(SHARED.glob("*.npz")) if SHARED.is_dir() else []
    if paths:
        with np.load(paths[0]) as f:
            gyr, acc, mag = f["imu_gyr"], f["imu_acc"], f["imu_mag"]
            dt = 1.0 / float(f["sampling_rate"])
        src = f"BROAD {paths[0].name}"
    else:
        t = np.arange(n) * 0.01
        q = R.euler_to_quat(np.stack([0.5 * np.sin(0.6 * t), 0.4 * np.sin(0.45 * t), 0.3 * t], 1))
        dq = R.quat_mul(R.quat_conj(q[:-1]), q[1:])
        gyr = np.vstack([np.zeros((1, 3)), R.quat_log(dq) / 0.01])
        acc = R.quat_rotate(R.quat_conj(q), np.array([0.0, 0.0, -9.81]))
        mag = R.quat_rotate(R.quat_conj(q), np.broadcast_to([20.0, 0.0, 45.0], (n, 3)))
        dt = 0.01
        src = "synthetic motion (../shared absent)"
    reps = int(np.ceil(n / gyr.shape[0]))
    m = R.MOUNTING_Z_UP if paths else R.IDENTITY
    tile = lambda a: np.ascontiguousarray(np.tile(R.sensor_to_body(a, m), (reps, 1))[:n])
    return tile(gyr), tile(acc), tile(mag), dt, src


def time_once(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--calls", type=int, default=20_000)
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the first allowed)")
    ap.add_argument("--repeats", type=int, default=5, help="timed rounds per peer (the best is reported)")
    ap.add_argument("--estimator", action="append", choices=estimators.NAMES, metavar="NAME",
                    help="only this estimator (repeatable; default: every one)")
    args = ap.parse_args()
    names = tuple(args.estimator or estimators.NAMES)
    if hasattr(os, "sched_setaffinity"):
        cpu = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        print(f"pinned to CPU {cpu}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    gyr, acc, mag, dt, src = load_data(args.samples)
    n = gyr.shape[0]
    print(f"data: {src}, {n} samples at {1 / dt:.1f} Hz\n")

    runs = {}  # name -> the function timed
    vqf_key = "vqf (updateBatch, 9D)"
    try:
        import vqf

        def run_vqf():
            vqf.VQF(dt).updateBatch(gyr, acc, mag)
        run_vqf()
        runs[vqf_key] = run_vqf
    except ImportError:
        print("vqf not installed (pip install vqf): no peer figure")
    for name in names:
        est = estimators.make(name)
        est.batch(gyr[:100], acc[:100], mag[:100], dt)  # compile (or load the cache) outside the timing

        def run(name=name):
            estimators.make(name).batch(gyr, acc, mag, dt)
        runs[name] = run
    walls = {k: [] for k in runs}
    cpus = {k: [] for k in runs}
    for _ in range(args.repeats):  # interleaved rounds: every peer once per round
        for k, fn in runs.items():
            w, c = time_once(fn)
            walls[k].append(w)
            cpus[k].append(c)
    results = {k: (min(walls[k]), min(cpus[k])) for k in runs}

    print(f"{'batch (best of ' + str(args.repeats) + ')':28s} {'samples/s (wall)':>18s} {'samples/s (CPU)':>17s} "
          f"{'÷ vqf (CPU)':>12s}")
    for name, (wall, cpu) in results.items():
        ratio = (results[vqf_key][1] / cpu) if vqf_key in results else float("nan")
        print(f"{name:28s} {n / wall:18,.0f} {n / cpu:17,.0f} {ratio:12.2f}")

    print(f"\n{'streaming update()':28s} {'median µs':>10s} {'p99 µs':>9s} {'CPU µs/call':>12s}")
    m = min(args.calls, n)
    medians, cpu_per_call = {}, {}
    streams = {name: estimators.make(name).update for name in names}
    if vqf_key in results:
        peer = vqf.VQF(dt)
        streams["vqf (update, 9D)"] = lambda g, a, mg, h: peer.update(g, a, mg)
    for name, update in streams.items():
        update(gyr[0], acc[0], mag[0], dt)
        times = np.empty(m)
        for i in range(m):
            t0 = time.perf_counter_ns()
            update(gyr[i], acc[i], mag[i], dt)
            times[i] = time.perf_counter_ns() - t0
        blocks = []
        for _ in range(3):
            c0 = time.process_time()
            for i in range(m):
                update(gyr[i], acc[i], mag[i], dt)
            blocks.append((time.process_time() - c0) / m * 1e6)
        medians[name] = np.median(times) / 1e3
        cpu_per_call[name] = min(blocks)
        print(f"{name:28s} {medians[name]:10.2f} {np.percentile(times, 99) / 1e3:9.2f} {cpu_per_call[name]:12.2f}")

    print("\ntargets (batch: CPU time, one core, best of the rounds; update: median of single calls, and CPU per call):")
    vqf_rate = n / results[vqf_key][1] if vqf_key in results else float("nan")
    for name in (k for k in ("acf-plus", "acf", "pcf", "tsekf") if k in names):
        rate = n / results[name][1]
        print(f"  {name:9s} batch {rate:11,.0f} samples/s = {rate / vqf_rate:5.2f} × vqf updateBatch "
              f"({vqf_rate:,.0f}; target ≥ 1); update() median {medians[name]:5.2f} µs, "
              f"{cpu_per_call[name]:5.2f} µs CPU/call (target ≤ 10)")
    if "acf" in names:
        print(f"  acf batch {n / results['acf'][1]:,.0f} samples/s (issue 2 target ≥ 1,000,000)")
    print(f"load average now {os.getloadavg()[0]:.1f} (1 min), {os.getloadavg()[1]:.1f} (5 min): the machine is shared; "
          "figures of one run are comparable with each other, not with another run's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
