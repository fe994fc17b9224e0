"""A read-only install run by a user without a home: ``replay`` and ``run`` work, nothing is written inside it.

As a companion board runs it: ``pip install`` of the project's wheel into a fresh virtualenv (its
dependencies taken from this test's environment through a ``.pth`` line, to keep it quick), the whole tree
made read-only, then ``acf-bridge replay`` and ``acf-bridge run`` (against the emulated MTi) as ``nobody``
with an empty environment (no HOME, no XDG_*, no NUMBA_CACHE_DIR): the kernel cache, the design cache and
the MAVLink dialect must find a place of their own. The first run compiles (a minute on a loaded 2-core
machine); later runs reuse nobody's private cache.
"""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SYSTEM_PYTHON = "/usr/bin/python3"  # a venv from it: nobody can read it (this test's Python may live under /root)
NOBODY_UID, NOBODY_GID = 65534, 65534

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="needs root to run as nobody"),
    pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs setpriv (util-linux) to run as nobody"),
]


def _system_python_matches() -> bool:
    if not Path(SYSTEM_PYTHON).exists():
        return False
    out = subprocess.run([SYSTEM_PYTHON, "-c", "import sys; print(sys.version_info[:2])"], capture_output=True,
                         text=True)
    return out.stdout.strip() == str(tuple(sys.version_info[:2]))


def _snapshot(tree: Path) -> dict[str, float]:
    out = {}
    for dirpath, dirs, files in os.walk(tree):
        for name in dirs + files:
            p = os.path.join(dirpath, name)
            out[p] = os.lstat(p).st_mtime
    return out


def _resident_kb(pid: int, library: str) -> int:
    """kB of ``library``'s mappings resident in process ``pid`` (/proc/PID/smaps)."""
    total, mine = 0, False
    with open(f"/proc/{pid}/smaps") as f:
        for line in f:
            fields = line.split()
            if fields and not fields[0].endswith(":"):
                mine = len(fields) > 5 and library in fields[5]
            elif mine and fields[0] == "Rss:":
                total += int(fields[1])
    return total


def _as_nobody(argv: list[str], **kw) -> list[str]:
    return ["setpriv", f"--reuid={NOBODY_UID}", f"--regid={NOBODY_GID}", "--clear-groups", "env", "-i",
            "PATH=/usr/bin:/bin", *argv]


@pytest.fixture(scope="module")
def readonly_install():
    if not _system_python_matches():
        pytest.skip(f"needs {SYSTEM_PYTHON} of this Python's version ({sys.version_info[0]}.{sys.version_info[1]})")
    base = Path(tempfile.mkdtemp(prefix="acf-readonly-"))  # not tmp_path: pytest's base is private (0700)
    try:
        base.chmod(0o755)
        wheel_dir = base / "wheel"
        built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(wheel_dir),
                                str(ROOT)], capture_output=True, text=True, timeout=600)
        if built.returncode != 0:
            pytest.skip(f"cannot build the wheel here (no index or cache for setuptools?): {built.stderr[-500:]}")
        venv = base / "venv"
        subprocess.run([SYSTEM_PYTHON, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
        purelib = subprocess.run([str(venv / "bin" / "python"), "-c",
                                  "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                 capture_output=True, text=True, check=True).stdout.strip()
        (Path(purelib) / "acf_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
        wheel = next(wheel_dir.glob("acf_bridge-*.whl"))
        subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install",
                        "--quiet", "--no-deps", "--no-index", str(wheel)], check=True, timeout=300)
        subprocess.run(["chmod", "-R", "a-w", str(venv)], check=True)
        out = base / "out"
        out.mkdir()
        out.chmod(0o777)
        yield venv, out
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(base)])
        shutil.rmtree(base, ignore_errors=True)


def test_replay_as_nobody_from_a_read_only_install(readonly_install, fixtures_dir):
    venv, out = readonly_install
    src = out / "07_excerpt.npz"
    shutil.copy(fixtures_dir / "broad" / "07_excerpt.npz", src)
    src.chmod(0o644)
    before = _snapshot(venv)
    done = subprocess.run(_as_nobody([str(venv / "bin" / "acf-bridge"), "replay", str(src), "--estimator", "acf",
                                      "--output", str(out / "replay.npz")]),
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (out / "replay.npz").stat().st_size > 0
    assert "compiled again after every reboot" in done.stderr  # no home: the private temporary cache, said so
    assert _snapshot(venv) == before, "something was written inside the install tree"


def test_run_as_nobody_from_a_read_only_install_streams_attitude(readonly_install, fixtures_dir):
    from sitl.emulator import Emulator
    from sitl.loaders import load

    venv, out = readonly_install
    rec = load(str(fixtures_dir / "broad" / "07_excerpt.npz"))
    link = out / "ttyMTi"
    emu = Emulator(rec, link_path=link, rate_hz=100.0, baudrate=115200, loop=True).start()
    os.chown(os.path.realpath(link), NOBODY_UID, -1)  # the pty as a udev rule would hand the MTi's port over
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    before = _snapshot(venv)
    daemon = subprocess.Popen(_as_nobody([str(venv / "bin" / "acf-bridge"), "run", "--device", str(link),
                                          "--baud", "115200", "--sensor-rate", "100", "--estimator", "gyro",
                                          "--mavlink", f"udpout:127.0.0.1:{rx.getsockname()[1]}"]),
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    got_attitude = False
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and daemon.poll() is None and not got_attitude:
            try:
                data = rx.recv(4096)
            except socket.timeout:
                continue
            # MAVLink 2 frame carrying ATTITUDE_QUATERNION (31)
            got_attitude = len(data) > 10 and data[0] == 0xFD and data[7] | data[8] << 8 | data[9] << 16 == 31
        llvm_kb = _resident_kb(daemon.pid, "libllvmlite") if got_attitude else None
    finally:
        daemon.terminate()
        try:
            log, _ = daemon.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            daemon.kill()
            log, _ = daemon.communicate()
        rx.close()
        emu.stop()
    assert got_attitude, log[-3000:]
    assert daemon.returncode == 0, log[-3000:]
    assert _snapshot(venv) == before, "something was written inside the install tree"
    # LLVM's pages given back although this user neither owns nor may write the library (MADV_PAGEOUT alone
    # does nothing then: about 70 MB of it stayed resident, bridge/daemon/lean.py)
    assert llvm_kb is not None and llvm_kb < 16 * 1024, f"libllvmlite: {llvm_kb} kB resident while streaming"
