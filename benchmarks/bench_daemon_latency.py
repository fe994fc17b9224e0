"""Latency, CPU share and lost samples of the bridge daemon at 400 Hz (issue 4's targets).

The real daemon process (``python -m bridge.cli run``) reads an emulated MTi (``sitl.emulator``, playing the
thesis's dual-axis experiment from ``sitl.scenarios``) on a pseudo-terminal at 400 Hz and sends ATTITUDE_QUATERNION at the sensor rate (``--rate 400``, no decimation)
to a UDP receiver running in its own process. Latency is from the moment the emulator's ``os.write`` of a
sample's frame returned (its last byte is in the pty) to the moment the receiver's ``recvfrom`` returned the
datagram carrying that sample's ATTITUDE_QUATERNION, both on CLOCK_MONOTONIC. With no decimation the k-th
datagram belongs to the k-th frame written; a lost sample shows as fewer datagrams than frames.

As a peer measured in the same run: a bare relay process that waits on the same kind of pty and forwards
each read to UDP with no parsing and no estimator — the floor that the pty, the scheduler and the UDP
stack impose on any Python bridge on this machine.

Targets: p50 ≤ 1 ms, p99 ≤ 3 ms, daemon CPU ≤ 10 % of a core, no sample lost.

    .venv/bin/python benchmarks/bench_daemon_latency.py [--seconds 20] [--rate 400] [--estimator acf] [--nice -10]
"""
from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sitl.emulator import Emulator  # noqa: E402
from sitl.loaders import load  # noqa: E402


def _recording(seconds: float, rate_hz: float):
    """The thesis's dual-axis experiment (6.4) as a simulated MTi stream."""
    return load(f"scenario:dual-axis?rate_hz={rate_hz:g}&duration_s={seconds:g}")

# Receives datagrams, stamps those carrying MAVLink 2 message id 31 (ATTITUDE_QUATERNION), prints the stamps.
_RECEIVER = textwrap.dedent("""
    import json, socket, sys, time
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(float(sys.argv[2]))
    print(s.getsockname()[1], flush=True)
    want, stamps = int(sys.argv[1]), []
    while len(stamps) < want:
        try:
            data = s.recv(2048)
        except socket.timeout:
            break
        t = time.monotonic()
        if len(data) > 10 and data[0] == 0xFD and data[7] | data[8] << 8 | data[9] << 16 == 31:
            stamps.append(t)
    print(json.dumps(stamps), flush=True)
""")

# The peer: wait on the pty, forward every read as one datagram, nothing else.
_RELAY = textwrap.dedent("""
    import os, select, socket, sys, tty
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.connect(("127.0.0.1", int(sys.argv[2])))
    p = select.poll(); p.register(fd, select.POLLIN)
    hdr = bytes([0xFD, 0, 0, 0, 0, 1, 1, 31, 0, 0, 0])
    print("ready", flush=True)
    while True:
        p.poll(1000)
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            continue
        except OSError:
            break
        for _ in range(chunk.count(b"\\xfa\\xff\\x36")):  # one datagram per frame, as the daemon sends
            out.send(hdr)
""")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _start_receiver(n: int, timeout_s: float) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-c", _RECEIVER, str(n), str(timeout_s)], stdout=subprocess.PIPE,
                            text=True)
    return proc, int(proc.stdout.readline())


def _latencies(write_t: np.ndarray, stamps: list[float]) -> np.ndarray:
    n = min(len(write_t), len(stamps))
    return (np.asarray(stamps[:n]) - write_t[:n]) * 1e3


def _niced(nice: int):
    return (lambda: os.nice(nice)) if nice else None


def run_daemon(seconds: float, rate_hz: float, estimator: str, tmp: Path, nice: int = 0) -> dict:
    rec = _recording(seconds, rate_hz)
    n = len(rec.t_s)
    link = tmp / "ttyMTi"
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=921600).start()
    receiver, port = _start_receiver(n, timeout_s=30.0)
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    log_path = tmp / "daemon.log"
    with open(log_path, "wb") as log:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "bridge.cli", "run", "--estimator", estimator, "--device", str(link),
             "--baud", "921600", "--sensor-rate", f"{rate_hz:g}", "--rate", f"{rate_hz:g}",
             "--mavlink", f"udpout:127.0.0.1:{port}", "--state-file", str(tmp / "params.json"),
             "--status-rate", "1"],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env, preexec_fn=_niced(nice))
    try:
        if not emu.wait_measuring(60):
            raise RuntimeError("the daemon never configured the emulated MTi:\n" + log_path.read_text())
        time.sleep(0.5)  # past the start: measure the steady state
        cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
        emu.finished.wait(seconds + 60)
        cpu1, wall1 = _cpu_s(daemon.pid), time.monotonic()
        out, _ = receiver.communicate(timeout=60)
        stamps = json.loads(out.strip().splitlines()[-1])
    finally:
        daemon.terminate()
        try:
            daemon.wait(10)
        except subprocess.TimeoutExpired:
            daemon.kill()
        receiver.kill()
        emu.stop()
    wl = emu.write_log()
    lat = _latencies(wl.t_write_s, stamps)
    return {"written": int(len(wl.t_write_s)), "received": len(stamps), "latency_ms": lat,
            "cpu_share": (cpu1 - cpu0) / (wall1 - wall0)}


def run_relay(seconds: float, rate_hz: float, tmp: Path, nice: int = 0) -> dict:
    rec = _recording(seconds, rate_hz)
    n = len(rec.t_s)
    link = tmp / "ttyRelay"
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=921600, wakeup_window_s=0.0,
                   check_baud=False)
    emu.start()
    receiver, port = _start_receiver(n, timeout_s=30.0)
    relay = subprocess.Popen([sys.executable, "-c", _RELAY, str(link), str(port)], stdout=subprocess.PIPE,
                             text=True, preexec_fn=_niced(nice))
    try:
        relay.stdout.readline()
        emu.finished.wait(seconds + 60)
        out, _ = receiver.communicate(timeout=60)
        stamps = json.loads(out.strip().splitlines()[-1])
    finally:
        relay.kill()
        receiver.kill()
        emu.stop()
    wl = emu.write_log()
    return {"written": int(len(wl.t_write_s)), "received": len(stamps),
            "latency_ms": _latencies(wl.t_write_s, stamps)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=400.0)
    ap.add_argument("--estimator", default="acf")
    ap.add_argument("--nice", type=int, default=0,
                    help="run the daemon and the peer at this niceness (the unit uses Nice=-10; needs root)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="acf-bench-") as tmp:
        d = run_daemon(args.seconds, args.rate, args.estimator, Path(tmp), args.nice)
        p = run_relay(args.seconds, args.rate, Path(tmp), args.nice)
    lost = d["written"] - d["received"]
    p50, p99 = np.percentile(d["latency_ms"], [50, 99])
    r50, r99 = np.percentile(p["latency_ms"], [50, 99])
    print(f"daemon latency at {args.rate:g} Hz, estimator {args.estimator}, {d['written']} samples, "
          f"nice {args.nice}, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores:")
    print(f"  p50 {p50:.3f} ms (target ≤ 1)   p99 {p99:.3f} ms (target ≤ 3)   max {d['latency_ms'].max():.3f} ms")
    print(f"  daemon CPU {100 * d['cpu_share']:.1f} % of a core (target ≤ 10 %)")
    print(f"  lost samples {lost} (target 0)")
    print(f"peer (bare pty→UDP relay, no parsing/estimator): p50 {r50:.3f} ms  p99 {r99:.3f} ms, "
          f"{p['written'] - p['received']} lost")
    print(f"ratio daemon/peer: p50 ×{p50 / r50:.2f}  p99 ×{p99 / r99:.2f}")
    ok = p50 <= 1.0 and p99 <= 3.0 and d["cpu_share"] <= 0.10 and lost == 0
    print("targets met" if ok else "targets NOT met")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
