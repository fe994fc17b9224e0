"""`acf-bridge replay` end to end against VQF behind the same contract (issue 10, Speed): prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_replay.py [--samples N] [--repeats K] [--estimator NAME]

Makes a BROAD-format recording of N samples (default one million: a BROAD trial of ../shared/data/broad, or the
repository's excerpt without it, tiled; reference and movement mask tiled with it), then times, as subprocesses,
in the same run and interleaved (each round runs both once, so a load change on the shared machine hits both):

- ``acf-bridge replay REC --estimator NAME --output OUT.npz`` (start-up, load, estimator, scoring, write);
- a Python script that does what a VQF user would: load the .npz, run ``vqf.VQF(Ts).updateBatch`` (9D), write the
  quaternions with ``np.savez`` (the contract of issue 10).

Wall time is the best of ``--repeats`` rounds, after one untimed run of each (numba's on-disk cache and the page
Cache warm). Prints both rates in samples/s and their ratio; the target is replay ≥ VQF.

Then (``--startup-rounds``, default 3) the fixed start-up that every replay pays before its first sample, each
part's CPU seconds in a fresh interpreter (best of the rounds): numpy's import, ``import numba``, numba's
typing and target registries with its array maths (``estimators._kernels``), the estimator's cached kernel
loaded (``load_kernels``); and, beside them, ``import vqf`` — the VQF script's start-up.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data" / "broad"
EXCERPT = ROOT / "tests" / "fixtures" / "broad" / "07_excerpt.npz"
KEYS = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement")

VQF_SCRIPT = '''\
import sys
import numpy as np
from vqf import VQF

with np.load(sys.argv[1]) as d:
    gyr = np.ascontiguousarray(d["imu_gyr"], dtype=np.float64)
    acc = np.ascontiguousarray(d["imu_acc"], dtype=np.float64)
    mag = np.ascontiguousarray(d["imu_mag"], dtype=np.float64)
    rate = float(d["sampling_rate"])
out = VQF(1.0 / rate).updateBatch(gyr, acc, mag)
np.savez(sys.argv[2], quat=out["quat9D"])
'''


def make_recording(path: Path, n: int) -> str:
    """A BROAD-format .npz of ``n`` samples, tiled from a real trial. Returns where the samples came from."""
    sources = sorted(SHARED.glob("*.npz")) if SHARED.is_dir() else []
    src = sources[0] if sources else EXCERPT
    with np.load(src) as d:
        arrays = {k: np.asarray(d[k]) for k in KEYS}
        rate = float(d["sampling_rate"])
    reps = int(np.ceil(n / len(arrays["imu_gyr"])))
    tiled = {k: np.ascontiguousarray(np.tile(a, (reps,) + (1,) * (a.ndim - 1))[:n]) for k, a in arrays.items()}
    np.savez(path, sampling_rate=np.float64(rate), **tiled)
    return f"{src.name} tiled ×{reps}"


STARTUP_SCRIPT = '''\
import sys, time
clock = time.process_time
t = clock()
def part(name):
    global t
    now = clock()
    print(f"{name}\\t{now - t:.4f}")
    t = now
import numpy
part("import numpy")
import vqf
part("import vqf (the VQF script's start-up)")
import estimators
part("import estimators (its cache directory chosen)")
import numba
part("import numba")
import estimators._kernels
part("numba's registries and array maths (estimators._kernels)")
est = estimators.make(sys.argv[1])
part("the estimator's module")
est.load_kernels()
part("its cached batch kernel loaded (load_kernels)")
'''


def startup_parts(estimator: str, rounds: int) -> dict[str, float]:
    """CPU seconds of each start-up part, best of ``rounds`` fresh interpreters."""
    best: dict[str, float] = {}
    for _ in range(rounds):
        done = subprocess.run([sys.executable, "-c", STARTUP_SCRIPT, estimator], capture_output=True, text=True,
                              cwd=ROOT)
        if done.returncode != 0:
            raise SystemExit(f"start-up probe failed:\n{done.stderr[-2000:]}")
        for line in done.stdout.splitlines():
            name, seconds = line.split("\t")
            best[name] = min(best.get(name, float("inf")), float(seconds))
    return best


def wall(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds of one run of ``cmd`` as a subprocess, and its CPU seconds (user + system)."""
    before = os.times()
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    after = os.times()
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return seconds, cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--estimator", default="acf-plus")  # the daemon's default
    ap.add_argument("--score", action="store_true", help="run replay with --score (its scoring on its side)")
    ap.add_argument("--startup-rounds", type=int, default=3, help="fresh interpreters timing the start-up (0: none)")
    args = ap.parse_args()
    try:
        import vqf  # noqa: F401
    except ImportError:
        raise SystemExit("vqf is not installed: pip install 'acf-bridge[bench]'") from None
    bindir = Path(sys.executable).parent
    exe = bindir / "acf-bridge"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec = tmp / "recording.npz"
        src = make_recording(rec, args.samples)
        script = tmp / "vqf_replay.py"
        script.write_text(VQF_SCRIPT)
        ours = [str(exe), "replay", str(rec), "--estimator", args.estimator, "--output", str(tmp / "ours.npz")]
        ours += ["--score"] if args.score else []
        theirs = [sys.executable, str(script), str(rec), str(tmp / "vqf.npz")]
        print(f"recording: {args.samples:,} samples ({src}), {rec.stat().st_size / 1e6:.0f} MB")
        print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
        wall(ours), wall(theirs)  # warm: numba's cache, the page cache
        t_ours, t_vqf, c_ours, c_vqf = [], [], [], []
        for _ in range(args.repeats):
            w, c = wall(ours)
            t_ours.append(w)
            c_ours.append(c)
            w, c = wall(theirs)
            t_vqf.append(w)
            c_vqf.append(c)
        best_o, best_v = min(t_ours), min(t_vqf)
        n = args.samples
        flags = " --score" if args.score else ""
        print(f"acf-bridge replay --estimator {args.estimator}{flags}: best {best_o:.3f} s of {args.repeats} "
              f"(median {np.median(t_ours):.3f} s) = {n / best_o:,.0f} samples/s wall; CPU best {min(c_ours):.3f} s")
        print(f"VQF script (load, updateBatch, np.savez):  best {best_v:.3f} s of {args.repeats} "
              f"(median {np.median(t_vqf):.3f} s) = {n / best_v:,.0f} samples/s wall; CPU best {min(c_vqf):.3f} s")
        print(f"ratio replay / VQF (rate, best of each): {best_v / best_o:.2f} "
              f"(median of each: {np.median(t_vqf) / np.median(t_ours):.2f}; CPU, best of each: "
              f"{min(c_vqf) / min(c_ours):.2f}); target ≥ 1")
        print(f"load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if args.startup_rounds > 0:
        parts = startup_parts(args.estimator, args.startup_rounds)
        print(f"\nstart-up before the first sample, CPU s, best of {args.startup_rounds} fresh interpreters "
              f"(load average {os.getloadavg()[0]:.1f}):")
        for name, seconds in parts.items():
            print(f"  {name:<58s} {seconds:6.3f}")
        numba_s = sum(v for k, v in parts.items() if "numba" in k or "kernel" in k or "module" in k)
        print(f"  numba's share (import, registries, the estimator's module, its kernel) {numba_s:.3f} s: "
              f"{numba_s / min(c_vqf):.0%} of the VQF script's whole CPU time ({min(c_vqf):.3f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
