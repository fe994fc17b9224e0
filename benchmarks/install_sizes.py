"""Installed size of acf-bridge: the plain install (the daemon and replay) and each extra on top of it.

Each figure is a fresh virtual environment (``python -m venv``) with the project's wheel installed by pip,
its site-packages measured with ``du`` semantics (allocated bytes of every file, pip and setuptools of the
empty venv subtracted). Needs network access or a pip cache holding the wheels.

    .venv/bin/python benchmarks/install_sizes.py [--python /usr/bin/python3] [--extras sitl,test,bench,dask]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def tree_bytes(path: Path) -> int:
    total = 0
    for dirpath, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(dirpath, f)).st_blocks * 512
            except OSError:
                pass
    return total


def site_packages(venv: Path) -> Path:
    out = subprocess.run([str(venv / "bin" / "python"), "-c",
                          "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                         capture_output=True, text=True, check=True)
    return Path(out.stdout.strip())


def install(python: str, wheel: Path, extra: str | None, where: Path) -> tuple[int, int]:
    """(site-packages bytes added by the install, number of distributions installed)."""
    venv = where / (extra or "plain")
    subprocess.run([python, "-m", "venv", str(venv)], check=True)
    sp = site_packages(venv)
    empty = tree_bytes(sp)
    spec = f"{wheel}[{extra}]" if extra else str(wheel)
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", spec], check=True)
    dists = len(list(sp.glob("*.dist-info"))) - 2  # pip and setuptools of the empty venv
    return tree_bytes(sp) - empty, dists


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--python", default=sys.executable, help="the interpreter to make the venvs with")
    ap.add_argument("--extras", default="sitl,test,bench,dask")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="acf-size-") as tmp:
        tmp = Path(tmp)
        subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(tmp / "wheel"),
                        str(ROOT)], check=True)
        wheel = next((tmp / "wheel").glob("acf_bridge-*.whl"))
        plain, n = install(args.python, wheel, None, tmp)
        ver = subprocess.run([args.python, "-c", "import platform; print(platform.python_version(), "
                              "platform.machine())"], capture_output=True, text=True).stdout.strip()
        print(f"installed size, Python {ver}, fresh venv, pip install (site-packages, du):")
        print(f"  acf-bridge (plain: daemon and replay)   {plain / 2**20:7.1f} MiB  ({n} distributions)")
        for extra in [e for e in args.extras.split(",") if e]:
            size, m = install(args.python, wheel, extra, tmp)
            print(f"  acf-bridge[{extra}]{'':<{22 - len(extra)}}  {size / 2**20:7.1f} MiB  "
                  f"(+{(size - plain) / 2**20:.1f} MiB, {m} distributions)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
