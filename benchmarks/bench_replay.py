"""`acf-bridge replay` end to end against VQF behind the same contract (issue 10, Speed): prints figures, asserts nothing.

    .venv/bin/python benchmarks/bench_replay.py [--samples N] [--repeats K] [--estimator NAME] [--fresh-output]
        [--compare-tree DIR]   (DIR: another commit's sources, ``git archive COMMIT | tar -x -C DIR``)

Makes a BROAD-format recording of N samples (default one million: a BROAD trial of ../shared/data/broad, or the
repository's excerpt without it, tiled; reference and movement mask tiled with it), then times, as subprocesses,
in the same run and interleaved (each round runs both once, so a load change on the shared machine hits both):

- ``acf-bridge replay REC --estimator NAME --output OUT.npz`` (start-up, load, estimator, scoring, write);
- a Python script that does what a VQF user would: load the .npz, run ``vqf.VQF(Ts).updateBatch`` (9D), write the
  quaternions with ``np.savez`` (the contract of issue 10).

Wall time is the best of ``--repeats`` rounds, after one untimed run of each (numba's on-disk cache and the page
Cache warm; ``acf-bridge warm-up`` run first when replay has no ahead-of-time kernel for these sources yet, as a
user's install has after warm-up). Prints both rates in samples/s and their ratio; the target is replay ≥ VQF.

Then (``--startup-rounds``, default 3) the same replay cut into its phases in a fresh interpreter, CPU and wall
seconds of each (best of the rounds), twice: with numba's cached kernel (``import numba``, its array maths and
dispatchers, the first call: cache index, object code, typing) and with the ahead-of-time module that
``acf-bridge warm-up`` builds (``estimators._aot``: no numba imported). The phases: the interpreter, numpy, the
command's modules, the estimator (no numba), the kernel's load, the npz load, the rotation into the body frame,
the run, the write.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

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


PHASES_SCRIPT = '''\
import sys, time
from pathlib import Path
cpu, clock = time.process_time, time.perf_counter
t_cpu, t_wall = 0.0, 0.0  # the interpreter's own start: CPU since the process began
t_wall = clock()
def part(name):
    global t_cpu, t_wall
    now_cpu, now_wall = cpu(), clock()
    print(f"{name}\\t{now_cpu - t_cpu:.4f}\\t{now_wall - t_wall:.4f}")
    t_cpu, t_wall = now_cpu, now_wall
part("interpreter start")
import numpy as np
part("import numpy")
import bridge.cli, sitl.replay as R
from sitl.loaders import load
from sitl.run_estimator import body_samples
part("the command's modules (bridge.cli, sitl.replay, loaders)")
import estimators
est = estimators.make(sys.argv[1])
part("estimators: digest, module, make (no numba)")
if sys.argv[3] == "aot":
    got = est.load_kernels(ahead_of_time=True)
    part(f"first kernel call: {got} module loaded")
else:
    import numba
    part("import numba")
    from estimators import _jit
    _jit.dispatcher(type(est).batch_kernel)
    part("numba's array maths; every kernel a dispatcher")
    got = est.load_kernels()
    part("first kernel call: cache index, object code, typing")
print(f"kernel\\t{got}\\t{'numba' in sys.modules}")
rec = load(sys.argv[2], reference=False)
part("npz load (reference not read)")
body = body_samples(rec, None, in_place=True)
part("rotation into the body frame")
R.replay_to_npz(rec, sys.argv[1], {}, est, body, Path(sys.argv[4]))
part("the run and the write, pipelined (replay_to_npz)")
'''


def startup_parts(estimator: str, recording: Path, kernel: str, rounds: int, out: Path) -> tuple[dict, str]:
    """CPU and wall seconds of each phase of a replay, best of ``rounds`` fresh interpreters, with the ``kernel``
    ("aot": the ahead-of-time module, "jit": numba's cache); and which kernel ran."""
    best: dict[str, list[float]] = {}
    got = "?"
    for _ in range(rounds):
        done = subprocess.run([sys.executable, "-c", PHASES_SCRIPT, estimator, str(recording), kernel, str(out)],
                              capture_output=True, text=True, cwd=ROOT)
        if done.returncode != 0:
            raise SystemExit(f"phase probe failed:\n{done.stderr[-2000:]}")
        for line in done.stdout.splitlines():
            name, a, b = line.split("\t")
            if name == "kernel":
                got = f"{a}{' (numba imported)' if b == 'True' else ''}"
                continue
            old = best.setdefault(name, [float("inf"), float("inf")])
            best[name] = [min(old[0], float(a)), min(old[1], float(b))]
    return best, got


def compile_bytecode(root: Path = ROOT) -> str:
    """The project's modules compiled to bytecode, as ``pip install`` leaves an installed package (and the VQF
    script's ``vqf``): with ``PYTHONDONTWRITEBYTECODE`` set (as here) an editable checkout would otherwise compile
    its sources at every start — 0.06–0.12 s of CPU per replay, measured, that no installed copy pays."""
    import compileall

    ok = all(compileall.compile_dir(root / pkg, quiet=1) for pkg in ("bridge", "estimators", "sitl", "mavlink_defs"))
    note = " (PYTHONDONTWRITEBYTECODE is set: without this, every start compiled the sources)" \
        if os.environ.get("PYTHONDONTWRITEBYTECODE") else ""
    return ("the project's modules compiled beforehand (compileall), as an install has them" + note if ok
            else "compileall failed for some module: the sources are compiled at every start")


class Run(NamedTuple):
    """One timed run of a command as a subprocess."""

    wall_s: float
    cpu_s: float         # user + system, all its threads
    minor_faults: int    # first touches of memory (and page-cache mappings): dear on this virtual machine
    involuntary_cs: int  # times the scheduler took its CPU away (the machine is shared)
    stdout: str


def wall(cmd: list[str], env: dict | None = None) -> Run:
    """One run of ``cmd`` as a subprocess: wall and CPU seconds, faults and preemptions (the children's rusage)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return Run(seconds, cpu, after.ru_minflt - before.ru_minflt, after.ru_nivcsw - before.ru_nivcsw, done.stdout)


def cpu_ticks() -> dict[str, int]:
    """The machine's CPU time so far by kind (/proc/stat's first line, in clock ticks; empty off Linux)."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return {}
    return dict(zip(("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal"), map(int, fields)))


def machine_share(before: dict[str, int], after: dict[str, int]) -> str:
    """How busy the machine was between two ``cpu_ticks``: idle, niced (the other agents' jobs) and stolen by
    the host (another guest on the same cores), in % of all CPU time."""
    if not before or not after:
        return "no /proc/stat"
    d = {k: after[k] - before[k] for k in before}
    total = sum(d.values()) or 1
    return ", ".join(f"{k} {100 * d[k] / total:.0f} %" for k in ("idle", "nice", "steal"))


def tree_command(tree: Path, argv: list[str]) -> list[str]:
    """``acf-bridge ARGV`` run from another source tree (``git archive COMMIT | tar -x -C TREE``), with this
    interpreter: its modules first on the path, named ``acf-bridge`` as the command is (replay's exit path)."""
    code = (f"import sys; sys.path.insert(0, {str(tree)!r}); sys.argv[0] = 'acf-bridge'; "
            "from bridge.cli import main; sys.exit(main())")
    return [sys.executable, "-c", code, *argv]


def summary(label: str, runs: list[Run], n: int) -> str:
    walls = [r.wall_s for r in runs]
    best = min(walls)
    return (f"{label}: best {best:.3f} s of {len(runs)} (median {np.median(walls):.3f} s, spread "
            f"{best:.3f}–{max(walls):.3f}) = {n / best:,.0f} samples/s wall; CPU best {min(r.cpu_s for r in runs):.3f} s; "
            f"minor faults median {np.median([r.minor_faults for r in runs]):,.0f}; preempted median "
            f"{np.median([r.involuntary_cs for r in runs]):.0f}×")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--estimator", default="acf-plus")  # the daemon's default
    ap.add_argument("--score", action="store_true", help="run replay with --score (its scoring on its side)")
    ap.add_argument("--fresh-output", action="store_true",
                    help="remove each side's output file before each timed run (untimed): every run writes a new "
                         "file, instead of over the last round's (which truncating costs, or replay overwrites)")
    ap.add_argument("--compare-tree", type=Path, metavar="DIR",
                    help="also time the replay of another commit's sources (git archive COMMIT | tar -x -C DIR) in "
                         "the same rounds: an A/B ratio on the shared machine")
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
        argv = ["replay", str(rec), "--estimator", args.estimator] + (["--score"] if args.score else [])
        ours = [str(exe), *argv, "--output", str(tmp / "ours.npz")]
        theirs = [sys.executable, str(script), str(rec), str(tmp / "vqf.npz")]
        print(f"recording: {args.samples:,} samples ({src}), {rec.stat().st_size / 1e6:.0f} MB")
        print(f"bytecode: {compile_bytecode()}")
        print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
        said = wall(ours).stdout  # warm: numba's cache, the page cache
        if "ahead-of-time kernel" not in said:  # what a user has after `acf-bridge warm-up` (it needs a C compiler)
            t0 = time.perf_counter()
            subprocess.run([str(exe), "warm-up", "--estimator", args.estimator], capture_output=True, text=True)
            print(f"acf-bridge warm-up --estimator {args.estimator}: {time.perf_counter() - t0:.0f} s "
                  "(no ahead-of-time kernel for these sources yet)")
            said = wall(ours).stdout
        wall(theirs)
        kernel = ("ahead-of-time" if "ahead-of-time kernel" in said
                  else "numba's (warm-up could not build the ahead-of-time one: see its warning)")
        print(f"replay's kernel: {kernel}")
        sides = {"ours": ours, "vqf": theirs}
        if args.compare_tree is not None:  # the same replay from another commit's sources, in the same rounds
            other = tree_command(args.compare_tree, [*argv, "--output", str(tmp / "other.npz")])
            print(f"{args.compare_tree}: {compile_bytecode(args.compare_tree)}")
            said = wall(other).stdout
            if "ahead-of-time kernel" not in said:
                subprocess.run(tree_command(args.compare_tree, ["warm-up", "--estimator", args.estimator]),
                               capture_output=True, text=True)
                said = wall(other).stdout
            print(f"{args.compare_tree}'s replay kernel: {'ahead-of-time' if 'ahead-of-time kernel' in said else 'numba'}")
            sides["tree"] = other
        runs: dict[str, list[Run]] = {side: [] for side in sides}
        ticks = cpu_ticks()
        for _ in range(args.repeats):  # interleaved: a load change on the shared machine hits every side
            for side, cmd in sides.items():
                if args.fresh_output:  # the last round's file removed, untimed: each run writes a new file
                    Path(cmd[-1]).unlink(missing_ok=True)
                runs[side].append(wall(cmd))
        n = args.samples
        flags = " --score" if args.score else ""
        print(summary(f"acf-bridge replay --estimator {args.estimator}{flags}", runs["ours"], n))
        print(summary("VQF script (load, updateBatch, np.savez)", runs["vqf"], n))
        if "tree" in runs:
            print(summary(f"the same replay from {args.compare_tree}", runs["tree"], n))
        best = {side: min(r.wall_s for r in rs) for side, rs in runs.items()}
        median = {side: float(np.median([r.wall_s for r in rs])) for side, rs in runs.items()}
        per_round = [v.wall_s / o.wall_s for o, v in zip(runs["ours"], runs["vqf"])]
        print(f"ratio replay / VQF (rate, best of each): {best['vqf'] / best['ours']:.2f} "
              f"(median of each: {median['vqf'] / median['ours']:.2f}; per round: "
              f"{', '.join(f'{r:.2f}' for r in per_round)}; CPU, best of each: "
              f"{min(r.cpu_s for r in runs['vqf']) / min(r.cpu_s for r in runs['ours']):.2f}); target ≥ 1")
        if "tree" in runs:
            print(f"ratio replay / {args.compare_tree}'s replay (rate, best of each): "
                  f"{best['tree'] / best['ours']:.2f} (median of each: {median['tree'] / median['ours']:.2f}); "
                  f"{args.compare_tree}'s / VQF: {best['vqf'] / best['tree']:.2f} (median "
                  f"{median['vqf'] / median['tree']:.2f})")
        print(f"load average at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; during the rounds: "
              f"{machine_share(ticks, cpu_ticks())}")
        if args.startup_rounds > 0:
            print(f"\nper phase, CPU s / wall s, best of {args.startup_rounds} fresh interpreters each "
                  f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs):")
            for kernel in ("jit", "aot"):
                parts, got = startup_parts(args.estimator, rec, kernel, args.startup_rounds, tmp / "phases.npz")
                print(f"  {kernel}: the kernel {got}")
                for name, (c, w) in parts.items():
                    print(f"    {name:<58s} {c:6.3f} {w:6.3f}")
                print(f"    {'sum':<58s} {sum(c for c, _ in parts.values()):6.3f} "
                      f"{sum(w for _, w in parts.values()):6.3f}")
            print(f"  load average at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
