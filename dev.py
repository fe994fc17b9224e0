#!/usr/bin/env python3
"""The README's two commands, on a machine with nothing but Python.

    python3 dev.py demo    set up .venv, then run the SITL demo on the bundled recording
    python3 dev.py test    set up .venv, then run the whole test suite

Set-up is a virtual environment in .venv with the package installed in editable mode and its
test and benchmark extras; it is redone only when pyproject.toml changes.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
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
    code = subprocess.call([str(py), "-m", "pytest", *rest], cwd=ROOT)
    if code == 5:
        print("dev.py: pytest collected no tests", file=sys.stderr)
        return 1
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
