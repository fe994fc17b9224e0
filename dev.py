#!/usr/bin/env python3
"""The README's two commands, on a machine with nothing but Python.

    python3 dev.py demo    set up .venv, then run the SITL demo on the bundled recording
    python3 dev.py test    set up .venv, then run the whole test suite (python3 dev.py test ARGS: pytest ARGS)

Set-up is a virtual environment in .venv with the package installed in editable mode and its
test and benchmark extras; it is redone only when pyproject.toml changes.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".acf-bridge-installed"
EXTRAS = "sitl,test,bench,dask"  # the tests read HDF5/ULog fixtures and draw reports


def venv_python() -> Path:
    return VENV / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def setup() -> Path:
    """Create .venv and install the project into it, unless pyproject.toml is unchanged since."""
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + EXTRAS.encode()).hexdigest()
    py = venv_python()
    if py.exists() and STAMP.exists() and STAMP.read_text().strip() == want:
        return py
    if not py.exists():
        print(f"dev.py: creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    print("dev.py: installing acf-bridge and its extras (first run only)", flush=True)
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run(
        [str(py), "-m", "pip", "install", "--quiet", "-e", f".[{EXTRAS}]"], check=True, cwd=ROOT
    )
    STAMP.write_text(want)
    return py


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("demo", "test", "setup"):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    py = setup()
    command, rest = argv[0], argv[1:]
    if command == "setup":
        return 0
    if command == "demo":
        acf = VENV / "bin" / "acf-bridge"
        # compile the kernels first (once per source version; a minute on a small or busy machine), so that the
        # demo's daemon starts within the harness's timeout
        print("dev.py: acf-bridge warm-up (compiles the estimator kernels on the first run)", flush=True)
        code = subprocess.call([str(acf), "warm-up", "--replay"], cwd=ROOT)
        if code != 0:
            return code
        return subprocess.call([str(acf), "sitl", "default", *rest], cwd=ROOT)
    if rest:  # the user's own selection and options: one pytest run, as asked
        return _pytest(py, rest)
    return test_in_two_phases(py)


def _pytest(py: Path, args: list[str]) -> int:
    code = subprocess.call([str(py), "-m", "pytest", *args], cwd=ROOT)
    if code == 5:
        print("dev.py: pytest collected no tests", file=sys.stderr)
        return 1
    return code


# A share of the estimators (every k-th of estimators.NAMES), compiled or loaded from the kernel cache; the last
# share also the daemon's per-read kernels.
_COMPILE_SHARE = """import sys, estimators
from bridge.daemon.warmup import compile_estimator
share, of = int(sys.argv[1]), int(sys.argv[2])
for name in estimators.NAMES[share::of]:
    compile_estimator(estimators.make(name), batch=True)
if share == of - 1:  # the daemon's per-read kernels (bridge/daemon/fastpath.py, bridge/xsens/fastread.py)
    from bridge.daemon.fastpath import load_kernels
    load_kernels()
"""


def compile_kernels(py: Path, workers: int) -> None:
    """Every estimator's kernels compiled once before the suite, a share per core: on a fresh machine (an empty
    kernel cache) the first phase's workers would otherwise each compile the same estimator at the same time,
    since every test file uses several. A warm cache makes this a load of a few seconds. A failure here is
    left to the tests to report."""
    t0 = time.monotonic()
    print(f"dev.py: compiling the estimator kernels on {workers} core(s) (a few seconds when cached)", flush=True)
    shares = [subprocess.Popen([str(py), "-c", _COMPILE_SHARE, str(k), str(workers)], cwd=ROOT)
              for k in range(workers)]
    codes = [s.wait() for s in shares]
    print(f"dev.py: kernels ready in {time.monotonic() - t0:.0f} s"
          + ("" if not any(codes) else " (a share failed: the tests will say why)"), flush=True)


def test_in_two_phases(py: Path) -> int:
    """The whole suite: first the tests that only compute, spread over the cores (pytest-xdist, a test file per
    worker so that a file's kernels compile once), then the tests marked ``realtime`` in tests/conftest.py, which
    pace real processes against the wall clock, one at a time with the machine to themselves."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = min(cores, 4)
    t0 = time.monotonic()
    compile_kernels(py, workers)
    spread = ["-n", str(workers), "--dist", "loadfile"] if workers > 1 else []
    print(f"dev.py: phase 1 of 2, the computing tests on {workers} worker(s)", flush=True)
    first = _pytest(py, [*spread, "-m", "not realtime"])
    print("dev.py: phase 2 of 2, the real-time tests one at a time", flush=True)
    second = _pytest(py, ["-m", "realtime"])
    print(f"dev.py: the suite took {time.monotonic() - t0:.0f} s in two phases: "
          f"{'passed' if first == second == 0 else 'FAILED'}", flush=True)
    return first or second


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
