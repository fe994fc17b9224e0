"""Daemon CPU at a sensor rate in and an output rate out (issue 12 item 6), with its lost samples.

The real daemon process (``python -m bridge.cli run``) reads an emulated MTi (``sitl.emulator``, the thesis's
dual-axis experiment) on a pseudo-terminal and sends ATTITUDE / ATTITUDE_QUATERNION (and ODOMETRY with
``--odometry on``) at the output rate to a UDP socket nobody reads. CPU is the daemon's user + system time
over the measured stretch (after start-up) divided by its wall time; lost samples are the MTi frames written
minus the samples the daemon says it received. As a peer in the same run: the bare pty→UDP relay of
``bench_daemon_latency.py`` (no parsing, no estimator) on the same stream, the floor of any Python bridge
here. Targets: 400 Hz in / 50 Hz out ≤ 3 % of a core; 2 kHz in ≤ 12 %, none lost.

    .venv/bin/python benchmarks/bench_daemon_cpu.py [--seconds 20] [--pairs 400:50,2000:50] [--odometry on]
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_daemon_latency import _RELAY, _cpu_s, _recording  # noqa: E402
from sitl.emulator import Emulator  # noqa: E402
from sitl.emulator.core import DeviceProfile  # noqa: E402

BAUD = 921600  # the emulator's highest; a pty does not limit the byte rate, so 2 kHz fits (a real MTi needs 2 Mbaud)


def _baud(rate_hz: float) -> int:
    return BAUD


def run_daemon(rate_hz: float, out_hz: float, seconds: float, odometry: str, tmp: Path) -> dict:
    rec = _recording(seconds, rate_hz)
    link = tmp / f"tty{rate_hz:g}"
    # a 600-series MTi (up to 2 kHz); the emulated MTi-G-710 stops at 400 Hz as the real one does
    device = DeviceProfile(product_code="MTi-680G", max_rate_hz=2000.0)
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=_baud(rate_hz), device=device).start()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    log_path = tmp / "daemon.log"
    with open(log_path, "wb") as log:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "bridge.cli", "run", "--device", str(link), "--baud", str(_baud(rate_hz)),
             "--sensor-rate", f"{rate_hz:g}", "--rate", f"{out_hz:g}", "--odometry", odometry,
             "--odometry-rate", f"{out_hz:g}", "--mavlink", f"udpout:127.0.0.1:{sink.getsockname()[1]}",
             "--state-file", str(tmp / "params.json")], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        if not emu.wait_measuring(120):
            raise RuntimeError("the daemon never configured the emulated MTi:\n" + log_path.read_text())
        time.sleep(0.5)
        cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
        emu.finished.wait(seconds + 60)
        cpu1, wall1 = _cpu_s(daemon.pid), time.monotonic()
        time.sleep(0.5)
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(20)
        except subprocess.TimeoutExpired:
            daemon.kill()
        emu.stop()
        sink.close()
    found = re.findall(r"stopping \(\w+\): (\d+) samples received", log_path.read_text())
    received = int(found[-1]) if found else -1
    return {"written": len(emu.write_log().t_write_s), "received": received,
            "cpu_share": (cpu1 - cpu0) / (wall1 - wall0)}


def run_relay(rate_hz: float, seconds: float, tmp: Path) -> float:
    rec = _recording(seconds, rate_hz)
    link = tmp / f"ttyRelay{rate_hz:g}"
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=_baud(rate_hz), wakeup_window_s=0.0,
                   check_baud=False).start()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    relay = subprocess.Popen([sys.executable, "-c", _RELAY, str(link), str(sink.getsockname()[1])],
                             stdout=subprocess.PIPE, text=True)
    try:
        relay.stdout.readline()
        time.sleep(0.5)
        cpu0, wall0 = _cpu_s(relay.pid), time.monotonic()
        emu.finished.wait(seconds + 60)
        cpu1, wall1 = _cpu_s(relay.pid), time.monotonic()
    finally:
        relay.kill()
        emu.stop()
        sink.close()
    return (cpu1 - cpu0) / (wall1 - wall0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--pairs", default="400:50,2000:50", help="IN:OUT rates in Hz, comma-separated")
    ap.add_argument("--odometry", default="off", choices=("on", "off"))
    args = ap.parse_args()
    targets = {400.0: 0.03, 2000.0: 0.12}
    ok = True
    with tempfile.TemporaryDirectory(prefix="acf-bench-cpu-") as tmp:
        for pair in args.pairs.split(","):
            rate_in, rate_out = (float(x) for x in pair.split(":"))
            d = run_daemon(rate_in, rate_out, args.seconds, args.odometry, Path(tmp))
            relay = run_relay(rate_in, args.seconds, Path(tmp))
            lost = d["written"] - d["received"]
            target = targets.get(rate_in)
            print(f"{rate_in:g} Hz in, {rate_out:g} Hz out (ODOMETRY {args.odometry}), {d['written']} samples: "
                  f"daemon CPU {100 * d['cpu_share']:.1f} % of a core"
                  + (f" (target ≤ {100 * target:.0f} %)" if target else "")
                  + f", lost {lost}; bare relay {100 * relay:.1f} %, ratio ×{d['cpu_share'] / max(relay, 1e-9):.1f}"
                  + f"; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
            ok &= lost == 0 and (target is None or d["cpu_share"] <= target)
    print("targets met" if ok else "targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
