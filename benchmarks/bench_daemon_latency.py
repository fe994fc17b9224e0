"""The bridge daemon's cost: CPU share, latency, lost samples and memory, with per-stage costs (issue 12).

The real daemon process (``python -m bridge.cli run``, warmed first with ``acf-bridge warm-up`` as
``install-service`` does) reads an emulated MTi (``sitl.emulator``, playing the thesis's dual-axis experiment
from ``sitl.sim.scenarios``) on a pseudo-terminal and sends ATTITUDE_QUATERNION + ATTITUDE to a UDP receiver in
its own process. Two cases: 400 Hz in / 50 Hz out (a flight controller's usual input) and 2 kHz in / 50 Hz
out (an MTi 600-series at its top rate).

- Latency: from the emulator's ``os.write`` of a sample's frame returning (its last byte is in the pty) to the
  receiver's ``recvfrom`` returning the ATTITUDE_QUATERNION of that sample, both CLOCK_MONOTONIC. The daemon
  decimates by the device clock from the first sample, so datagram j carries frame j·(rate in / rate out).
- Lost samples: frames written minus the samples the daemon says it received (its stop line).
- CPU: the daemon's utime + stime over the streaming interval, as a share of one core.
- Wake-ups: the daemon's context switches over the same interval (/proc/PID/status: voluntary ones are its
  returns from waiting, what a wake-up costs here is most of its CPU), and its own count from its stop line
  (the loop's returns from ``select``, those that read a backlog, and those of them that came before the
  sample to send had arrived: it was then waited for per frame, a second wake-up).
- Memory: VmRSS (and its anonymous and file-backed parts, /proc/PID/status) while streaming.
- Floor: a bare relay process that waits on the same kind of pty and forwards each frame as a datagram, with
  no parsing and no estimator: what the pty, the scheduler and the UDP stack cost any Python bridge here.
  And the floor of the daemon's own design, a parked relay: one wake-up per output (it sleeps until the frame
  to send is due by the daemon's rule, reads everything, sends one datagram), nothing else: what any
  one-wake-per-output bridge pays here; the daemon's figures minus these are its own work after the wake.
- A wake-up's cost, printed first: a small piece of Python work (20 struct.pack calls, one datagram) warm, after
  a sleep of one output interval, and after that sleep and 1 ms of busy-waiting (on this nested VM: 7 / 4 µs
  warm, 65 / 56 µs after 20 ms asleep, as much after the busy-wait: the memory a wake touches was evicted while
  the process slept, so the daemon pays for every line of Python and kernel it touches once per output).
- Per-stage costs, µs per sample, measured in this process on the same stream with the daemon's own
  functions: read (poll + os.read of one frame from a pty: a cost per read, the daemon reads about twice per
  output), parse (XBus framing and the MTData2 packets read by the stream's one struct,
  ``FrameParser.feed_known``), build the sample (``SampleBuilder.build_values``), estimator update, pack (the
  two messages, built and packed), send (two UDP datagrams); pack and send happen once per output, so per
  sample they are divided by the decimation. Those are the Python path's (the reference, and the fallback for
  whatever is not the common case); the compiled path's stages follow (``fastread`` framing, decoding and
  building a read's samples, ``fastpath.plan``, the estimator's batch kernel), for reads of one output
  interval. Then the daemon's own path in this process (``_poll_device`` as its loop calls it: an output
  interval's frames in one read; a backlog longer than ``PARK_ONE_READ_MAX`` in one and the sample to send in
  another): Python calls, allocations, CPU per sample and the functions called most.
- ``--json FILE``: every figure above, for scripts/make_readme_table.py (written whether targets are met or not):
  ``cases`` the default scheduling's runs, ``cases_scheduled`` those of ``--sched``/``--cpus``/``--pi-class``,
  ``cold_start`` that of ``--cold``.
- ``--cold``: a first start without warm-up (an empty kernel cache, 400 Hz): the seconds until the daemon configured
  the MTi, VmRSS while it streams and VmHWM; the daemon compiles in a child process (bridge/daemon/warmup.py).
- ``--sched fifo:50``: each case runs a second time with the daemon, the relay and the receiver (the autopilot's
  side) under that real-time policy, as a unit's ``CPUSchedulingPolicy=``/``CPUSchedulingPriority=`` runs the
  service; both runs are printed. The emulated MTi's writer then runs above it (SCHED_FIFO, one priority higher) in
  both runs: a real-time daemon woken by a write preempted the writer before its stamp, and latencies read low.
- ``--trace``: every output's latency split into the wait (the frame's write → the wake that read it), the work
  (wake → send returned) and the delivery, with the cause of each output over 2 ms (a timer wake > 1 ms late: the
  process not scheduled; a frame held for the next one: the XBus parser's look-ahead on a contested frame, about
  one frame in 300 here, sent one sensor period late; a readiness wake > 1 ms after the write; work > 1 ms:
  preempted mid-work; delivery).
  Every output is then logged after its send: that run's CPU includes the logging.
- ``--pi-class K``: each case runs once more with the daemon and the relay pinned to one CPU of which a SCHED_FIFO
  competitor takes all but 1/K in 1 ms periods (the emulator and the receiver on the other CPU): whatever runs there
  gets 1/K of a core in every millisecond, as a core K times slower would give it. What it shows: whether the
  daemon keeps up (lost samples), and the latency when each wake's work takes K times longer, with waits for the
  competitor's slots on top (up to (1 − 1/K) ms, which a slower core does not add). What it does not: the CPU
  share on such a core (the figure printed times K is an estimate with K assumed, not a measurement), the board's
  own costs (no Firecracker wake-up penalty, another cache, its UART/USB path), numba on aarch64.

Targets (issue 12): 400 Hz ≤ 3 % of a core, 2 kHz ≤ 12 % with 0 lost, p50 ≤ 0.5 ms, p99 ≤ 2 ms,
VmRSS ≤ 150 MB.

    .venv/bin/python benchmarks/bench_daemon_latency.py [--seconds 20] [--cases 400:50,2000:50] [--estimator acf-plus]
        [--json FILE] [--sched fifo:50] [--cpus 1] [--pi-class 4] [--trace] [--slow-log DIR] [--no-stages]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import select
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
import tty
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sitl.emulator import Emulator  # noqa: E402
from sitl.emulator.core import DeviceProfile  # noqa: E402
from sitl.loaders import load  # noqa: E402

BAUD = 921600  # the emulator's top rate; a pty does not pace bytes, so 2 kHz frames fit


def _device(rate_hz: float) -> DeviceProfile:
    """The emulated MTi: the default (400 Hz at most), or a 600-series one (2 kHz) above that."""
    if rate_hz <= 400.0:
        return DeviceProfile()
    return DeviceProfile(product_code="MTi-680G-8A1G6", max_rate_hz=2000.0)


def _recording(seconds: float, rate_hz: float):
    """The thesis's dual-axis experiment (6.4) as a simulated MTi stream (the emulator sends its field in the
    MTi's a.u.)."""
    return load(f"scenario:dual-axis?rate_hz={rate_hz:g}&duration_s={seconds:g}")


# Receives datagrams, stamps those carrying MAVLink 2 message id 31 (ATTITUDE_QUATERNION), prints the stamps:
# stops after WANT of them, or IDLE seconds without one (HEARTBEAT and ACF_STATUS keep coming).
_RECEIVER = textwrap.dedent("""
    import json, socket, sys, time
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    s.settimeout(0.2)
    print(s.getsockname()[1], flush=True)
    want, idle, stamps = int(sys.argv[1]), float(sys.argv[2]), []
    last = time.monotonic() + 60.0  # the first one may wait for the daemon's start
    while len(stamps) < want and time.monotonic() - last < idle:
        try:
            data = s.recv(2048)
        except socket.timeout:
            continue
        t = time.monotonic()
        if len(data) > 10 and data[0] == 0xFD and data[7] | data[8] << 8 | data[9] << 16 == 31:
            stamps.append(t)
            last = t
    print(json.dumps(stamps), flush=True)
""")

# Both relays' start: the pty (argv 1) raw and non-blocking, a UDP socket to the receiver (argv 2), and the
# datagram they send: a MAVLink 2 header of ATTITUDE_QUATERNION (id 31), which the receiver stamps.
_RELAY_OPEN = textwrap.dedent("""
    import math, os, select, socket, sys, time, tty
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.connect(("127.0.0.1", int(sys.argv[2])))
    hdr = bytes([0xFD, 0, 0, 0, 0, 1, 1, 31, 0, 0, 0])
""")

# The peer: wait on the pty, forward every read as one datagram, nothing else.
_RELAY = _RELAY_OPEN + textwrap.dedent("""
    p = select.poll(); p.register(fd, select.POLLIN)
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

# The floor of the daemon's own design: one wake-up per output. It reads per frame for its first quarter second
# (as the daemon's clock needs), then sleeps until the next frame to send is due (the least delay seen, plus a
# lag that moves later by 30 µs after a wake that did not find it and earlier by 10 µs after one that did: the
# daemon's rule, main.py's PARK_LAG_*), reads everything, and sends one datagram for that frame; a wake that found
# it not yet there waits for it per frame. No parsing, no estimator, no packing: what is left of the daemon's
# latency above this is its own work after the wake.
_PARKED_RELAY = _RELAY_OPEN + textwrap.dedent("""
    period, every = 1.0 / float(sys.argv[3]), int(sys.argv[4])
    magic = b"\\xfa\\xff\\x36"
    count, least, lag, t_start, missed = 0, math.inf, 0.0, None, False
    print("ready", flush=True)
    while True:
        target = least + (every * math.ceil(count / every)) * period + lag
        parked = (t_start is not None and time.monotonic() - t_start > 0.25 and count % every != 0
                  and not missed)
        if parked:
            pause = target - time.monotonic()
            if pause > 0:
                select.select((), (), (), pause)
        else:
            select.select((fd,), (), (), 1.0)
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            chunk = b""
        except OSError:
            break
        frames = chunk.count(magic)
        if not frames:  # nothing yet (or the stream stopped): wait for it per frame, not by reading in a loop
            if parked:
                missed, lag = True, min(5e-4, lag + 3e-5)
            continue
        missed = False
        now = time.monotonic()
        t_start = now if t_start is None else t_start
        first, count = count, count + frames
        to_send = sum(1 for i in range(first, count) if i % every == 0)
        for _ in range(to_send):
            out.send(hdr)
        if parked:
            lag = max(-5e-4, lag - 1e-5) if to_send else min(5e-4, lag + 3e-5)
        least = min(least, now - (count - 1) * period)
""")


# What a wake-up costs the Python that runs after it, in a subprocess: the same small piece of work (20
# struct.pack calls, then a datagram to itself) warm, after a sleep of the daemon's output interval, and after that
# sleep and 1 ms of busy-waiting on the clock (a loop that touches almost no memory). Were the last cheaper than
# the second, the cost would be the time since the wake; as high, it is the memory the work touches, evicted
# while the process slept. Prints a JSON line.
_WAKE_COST = textwrap.dedent("""
    import json, socket, struct, sys, time
    sleep_s = float(sys.argv[1])
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(rx.getsockname())
    fmt = struct.Struct("<Iffffff")
    def busy(s):  # the CPU kept busy for s seconds by a loop that touches almost nothing
        end = time.perf_counter() + s
        while time.perf_counter() < end:
            pass
    def work():
        t0 = time.perf_counter()
        b = b""
        for i in range(20):
            b += fmt.pack(i, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
        t1 = time.perf_counter()
        tx.send(b[:64])
        t2 = time.perf_counter()
        rx.recv(4096)
        return t1 - t0, t2 - t1
    out = {}
    for name, pause, pre in (("warm", 0.0, 0), ("after_sleep", sleep_s, 0), ("after_sleep_and_1ms", sleep_s, 1e-3)):
        pack, send = [], []
        for _ in range(100):
            if pause:
                time.sleep(pause)
            if pre:
                busy(pre)
            a, b = work()
            pack.append(a)
            send.append(b)
        pack.sort()
        send.sort()
        out[name] = {"pack_us": 1e6 * pack[50], "send_us": 1e6 * send[50]}
    print(json.dumps(out))
""")


def wake_cost(sleep_s: float) -> dict:
    """``_WAKE_COST`` in a subprocess: medians, µs."""
    out = subprocess.run([sys.executable, "-c", _WAKE_COST, str(sleep_s)], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _status(pid: int) -> dict[str, int]:
    """Memory (kB) and context switches from /proc/PID/status."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "RssAnon", "RssFile", "VmHWM", "voluntary_ctxt_switches", "nonvoluntary_ctxt_switches"):
            out[key] = int(value.split()[0])
    return out


def _writer_above(emu, writer_prio: int | None) -> None:
    """The emulated MTi's writer thread under SCHED_FIFO ``writer_prio`` (None: as it is). A device is not preempted
    by the host: a writer that is, between its ``os.write`` and its stamp (by a real-time daemon woken by that write,
    on the same CPU), stamps the frame late and the latency reads low."""
    if writer_prio is not None:
        os.sched_setscheduler(emu._thread.native_id, os.SCHED_FIFO, os.sched_param(writer_prio))


def _start_receiver(n: int, timeout_s: float, sched: tuple | None = None) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen([sys.executable, "-c", _RECEIVER, str(n), str(timeout_s)], stdout=subprocess.PIPE,
                            text=True, preexec_fn=_prepared(0, sched and (*sched[:2], None)))  # (not pinned)
    return proc, int(proc.stdout.readline())


def _latencies(write_t: np.ndarray, stamps: list[float], every: int) -> tuple[np.ndarray, int]:
    """Latency of each output, ms, and the index of the frame the first output carries.

    Output j carries frame j·every + first; ``first`` is 0 when the daemon saw the stream from its first frame.
    Checked, not assumed: ``first`` is the offset (0 ≤ first < 4·every) with the fewest non-causal latencies
    (below −0.2 ms: the emulator stamps a write after os.write returns, so a preempted writer can stamp a
    frame a little after the daemon has already answered it), the smallest offset among equals."""
    stamps_a = np.asarray(stamps)
    best = None
    for first in range(min(4 * every, max(1, len(write_t) - 1))):
        sent_t = write_t[first::every]
        n = min(len(sent_t), len(stamps_a))
        if n == 0:
            continue
        lat = (stamps_a[:n] - sent_t[:n]) * 1e3
        bad = int(np.count_nonzero(lat < -0.2))
        if best is None or bad < best[2]:
            best = (lat, first, bad)
    if best is None:
        raise RuntimeError("no ATTITUDE_QUATERNION received")
    if best[2] > 0.01 * len(best[0]):
        print(f"  note: {best[2]} of {len(best[0])} outputs arrived > 0.2 ms before their frame's write stamp "
              f"(first output = frame {best[1]}): the emulator's writer was preempted between os.write and its "
              f"clock read; those latencies read low", file=sys.stderr)
    return best[0], best[1]


def _daemon_env() -> dict:
    env = dict(os.environ)
    env.pop("NOTIFY_SOCKET", None)
    return env


def warm_up(estimator: str) -> float:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "bridge.cli", "warm-up", "--estimator", estimator], cwd=ROOT,
                   env=_daemon_env(), check=True, capture_output=True)
    return time.monotonic() - t0


SCHED_POLICIES = {"fifo": os.SCHED_FIFO, "rr": os.SCHED_RR}


def _prepared(nice: int, sched: tuple | None = None):
    """A child's set-up before exec: the niceness, and what a unit's ``CPUSchedulingPolicy=`` /
    ``CPUSchedulingPriority=`` / ``CPUAffinity=`` give the service (``sched``: (policy or None, priority, CPUs or
    None); a policy needs root or CAP_SYS_NICE)."""
    if not nice and sched is None:
        return None

    def prepare() -> None:
        if nice:
            os.nice(nice)
        if sched is not None and sched[2]:
            os.sched_setaffinity(0, sched[2])
        if sched is not None and sched[0]:
            os.sched_setscheduler(0, SCHED_POLICIES[sched[0]], os.sched_param(sched[1]))
    return prepare


# --trace: the daemon as ``acf-bridge run`` with every output's "slow output" line (its threshold below any delay):
# its wake, read and send times on CLOCK_MONOTONIC, joined here with the frame's write and the datagram's receipt
_TRACED_DAEMON = ("import sys, bridge.daemon.main as m; m.SLOW_OUTPUT_S = -1.0; from bridge.cli import main; "
                  "sys.exit(main(sys.argv[1:]))")
_TRACE_LINE = re.compile(r"slow output: .*?device time ([\d.]+) s\); its wake came ([-\d.]+) ms after its deadline "
                         r"\((a parked wake|waiting per frame)\).*?\[monotonic: wake ([\d.]+), read ([\d.]+), "
                         r"sent ([\d.]+) s\]")


def _stop(daemon: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after 10 s."""
    daemon.terminate()
    try:
        daemon.wait(10)
    except subprocess.TimeoutExpired:
        daemon.kill()


def run_cold_start(estimator: str, tmp: Path, rate_hz: float = 400.0, stream_s: float = 6.0) -> dict:
    """A first start without warm-up (after an install or an upgrade): the daemon at ``rate_hz`` with an empty
    kernel cache (``NUMBA_CACHE_DIR`` a fresh directory), the seconds until it configured the MTi, then VmRSS while
    it streams and VmHWM (the peak: the kernels' load). The daemon compiles in a child process
    (bridge/daemon/warmup.py), so LLVM's compile heap is not the daemon's to keep."""
    rec = _recording(stream_s + 600.0, rate_hz)
    link = tmp / "ttyMTi-cold"
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=BAUD, device=_device(rate_hz)).start()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # takes the datagrams (no "unreachable" retries)
    sink.bind(("127.0.0.1", 0))
    env = {**_daemon_env(), "NUMBA_CACHE_DIR": str(tmp / "empty-kernel-cache")}
    t0 = time.monotonic()
    with open(tmp / "daemon-cold.log", "wb") as log:
        daemon = subprocess.Popen(
            [sys.executable, "-m", "bridge.cli", "run", "--estimator", estimator, "--device", str(link),
             "--baud", str(BAUD), "--sensor-rate", f"{rate_hz:g}", "--rate", "50",
             "--mavlink", f"udpout:127.0.0.1:{sink.getsockname()[1]}", "--state-file", str(tmp / "params-cold.json")],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        if not emu.wait_measuring(900):
            raise RuntimeError("the cold daemon never configured the emulated MTi:\n" + (tmp / "daemon-cold.log").read_text())
        ready_s = time.monotonic() - t0
        time.sleep(stream_s)
        memory = _status(daemon.pid)
    finally:
        _stop(daemon)
        emu.stop()
        sink.close()
    child = "compiled in a child process" in (tmp / "daemon-cold.log").read_text(errors="replace")
    return {"rate_in_hz": rate_hz, "ready_s": ready_s, "memory_kb": memory, "compiled_in_child": child}


def run_daemon(seconds: float, rate_hz: float, out_hz: float, estimator: str, tmp: Path, nice: int = 0,
               profile: Path | None = None, keep_log: Path | None = None, sched: tuple | None = None,
               trace: bool = False, writer_prio: int | None = None) -> dict:
    rec = _recording(seconds, rate_hz)
    every = int(round(rate_hz / out_hz))
    n_out = len(rec.t_s) // every + 1
    link = tmp / f"ttyMTi{rate_hz:g}"
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=BAUD, device=_device(rate_hz)).start()
    _writer_above(emu, writer_prio)
    receiver, port = _start_receiver(n_out, timeout_s=3.0, sched=sched)
    log_path = tmp / f"daemon{rate_hz:g}.log"
    with open(log_path, "wb") as log:
        prof = ["-m", "cProfile", "-o", str(profile)] if profile else []
        daemon = subprocess.Popen(
            [sys.executable, *prof, *(["-c", _TRACED_DAEMON] if trace else ["-m", "bridge.cli"]),
             *(["--log-level", "DEBUG"] if keep_log or trace else []), "run",
             "--estimator", estimator, "--device", str(link),
             "--baud", str(BAUD), "--sensor-rate", f"{rate_hz:g}", "--rate", f"{out_hz:g}",
             "--mavlink", f"udpout:127.0.0.1:{port}", "--state-file", str(tmp / "params.json"),
             "--status-rate", "1"],
            cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=_daemon_env(), preexec_fn=_prepared(nice, sched))
    try:
        if not emu.wait_measuring(120):
            raise RuntimeError("the daemon never configured the emulated MTi:\n" + log_path.read_text())
        time.sleep(0.5)  # past the start: measure the steady state
        cpu0, wall0, status0 = _cpu_s(daemon.pid), time.monotonic(), _status(daemon.pid)
        emu.finished.wait(seconds + 60)
        cpu1, wall1, memory = _cpu_s(daemon.pid), time.monotonic(), _status(daemon.pid)
        out, _ = receiver.communicate(timeout=60)
        stamps = json.loads(out.strip().splitlines()[-1])
    finally:
        _stop(daemon)
        receiver.kill()
        emu.stop()
    wl = emu.write_log()
    text = log_path.read_text(errors="replace")
    if keep_log:
        keep_log.write_text(text)
    got = re.findall(r"(\d+) samples received", text)
    received = int(got[-1]) if got else None
    wakes = re.findall(r"(\d+) wake-ups in ([\d.]+) s \((\d+) to read a backlog, (\d+) of them before", text)
    span = wall1 - wall0
    latency = _latencies(wl.t_write_s, stamps, every)
    return {"written": int(len(wl.t_write_s)), "received": received, "datagrams": len(stamps),
            "latency": latency, "cpu_share": (cpu1 - cpu0) / span,
            "trace": _decompose(text, wl.t_write_s, stamps, every, latency[1]) if trace else None,
            "memory_kb": memory,
            "switches_per_s": {k: (memory[k] - status0[k]) / span
                               for k in ("voluntary_ctxt_switches", "nonvoluntary_ctxt_switches")},
            "stop_line": dict(zip(("wakeups", "seconds", "backlog_reads", "early"), map(float, wakes[-1])))
            if wakes else None}


def _decompose(log_text: str, write_t: np.ndarray, stamps: list[float], every: int, first: int) -> dict:
    """Each output's latency in parts (ms), from the traced daemon's log: the wait (the frame's write → the wake
    that read it; a wake before the write, a parked wake that found the frame there already, reads as 0 wait),
    the work (wake → send returned) and the delivery (send → the receiver's recvfrom); and what made the
    outputs over 2 ms (the p99 target) slow."""
    rows = [(float(m[4]), float(m[5]), float(m[6]), float(m[2]), m[3] == "a parked wake")
            for m in _TRACE_LINE.finditer(log_text)]
    sent_t = write_t[first::every]
    n = min(len(rows), len(sent_t), len(stamps))
    wake, read, done, deadline_miss_ms, parked = (np.array(c[:n]) for c in zip(*rows)) if n else [np.zeros(0)] * 5
    arrive, got = sent_t[:n], np.asarray(stamps[:n])
    after = np.full(n, np.inf)  # the write of the frame after each output's (none after the last)
    next_t = write_t[first + 1::every][:n]
    after[:len(next_t)] = next_t
    wait = np.maximum(wake - arrive, 0.0) * 1e3
    work = (done - np.maximum(wake, arrive)) * 1e3
    delivery = (got - done) * 1e3
    total = (got - arrive) * 1e3
    slow = total > 2.0
    late_timer = slow & parked & (deadline_miss_ms > 1.0)
    causes = {
        # the timer's wake came > 1 ms after its deadline: the process was not scheduled
        "late timer wake (> 1 ms after its deadline)": late_timer,
        # the sample was read by the wake the next frame's write caused (within 1 ms of it): the XBus parser held
        # its frame for the look-ahead that decides a contested candidate (bridge/xsens/codec.py, rule 3; a frame
        # ending in 0xFA or holding 0xFA 0xFF), which the next frame's first bytes end: one sensor period late
        "held for the next frame (the XBus parser's look-ahead)": slow & ~late_timer & (wake >= after)
                                                                  & (wake - after < 1e-3),
        # a wake on the port's readiness > 1 ms after the frame's write
        "late readiness wake (> 1 ms after the write)": slow & ~parked & (wait > 1.0),
        "a parked wake's wait (> 1 ms after the write)": slow & parked & (deadline_miss_ms <= 1.0) & (wait > 1.0),
        "work (wake → send) > 1 ms": slow & (work > 1.0) & (wait <= 1.0),
        "delivery (send → receipt) > 1 ms": slow & (delivery > 1.0) & (work <= 1.0) & (wait <= 1.0),
    }
    named = np.zeros(n, dtype=bool)
    counts = {}
    for k, v in causes.items():
        v = v & ~named
        counts[k] = int(v.sum())
        named |= v
    counts["several parts, none > 1 ms"] = int((slow & ~named).sum())

    def pct(x):
        return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99))} if len(x) else None
    return {"outputs": int(n), "wait_ms": pct(wait), "work_ms": pct(work), "delivery_ms": pct(delivery),
            "parked_share": float(parked.mean()) if n else None, "over_2ms": int(slow.sum()), "causes": counts}


# --pi-class: a competitor that takes all but 1/K of one CPU in 1 ms periods (busy, then asleep until the next
# period), above any policy the daemon has (SCHED_FIFO 90), so that whatever runs on that CPU advances at 1/K of its
# speed over any millisecond: a core K times slower, as the daemon's latency sees it. Prints its achieved share.
_COMPETITOR = textwrap.dedent("""
    import ctypes, os, sys, time
    k, cpu = float(sys.argv[1]), int(sys.argv[2])
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
    ctypes.CDLL(None).prctl(29, 1000, 0, 0, 0)  # timer slack 1 us
    period, busy = 1e-3, 1e-3 * (1.0 - 1.0 / k)
    print("ready", flush=True)
    clock, t0 = time.monotonic, time.monotonic()
    cpu0, start = time.process_time(), t0
    nxt = t0
    try:
        while True:
            end = nxt + busy
            while clock() < end:
                pass
            nxt += period
            pause = nxt - clock()
            if pause > 0:
                time.sleep(pause)
            else:
                nxt = clock()
    except KeyboardInterrupt:
        print((time.process_time() - cpu0) / (clock() - start), flush=True)
""")


def start_competitor(k: float, cpu: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _COMPETITOR, str(k), str(cpu)], stdout=subprocess.PIPE, text=True)
    proc.stdout.readline()
    return proc


def stop_competitor(proc: subprocess.Popen) -> float | None:
    """Its share of its CPU over its life."""
    proc.send_signal(2)
    try:
        out, _ = proc.communicate(timeout=10)
        return float(out.split()[-1])
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        proc.kill()
        return None


def run_relay(seconds: float, rate_hz: float, tmp: Path, nice: int = 0, sched: tuple | None = None,
              writer_prio: int | None = None, parked_every: int = 0) -> dict:
    """The bare relay (a datagram per frame), or with ``parked_every`` the parked one (a datagram per that many
    frames, one wake-up each: ``_PARKED_RELAY``)."""
    rec = _recording(seconds, rate_hz)
    n = len(rec.t_s)
    link = tmp / f"ttyRelay{rate_hz:g}"
    emu = Emulator(rec, link_path=link, rate_hz=rate_hz, baudrate=BAUD, wakeup_window_s=0.0, check_baud=False,
                   device=_device(rate_hz))
    emu.start()
    _writer_above(emu, writer_prio)
    every = parked_every or 1
    receiver, port = _start_receiver(len(range(0, n, every)), timeout_s=3.0, sched=sched)
    code = [_PARKED_RELAY, str(link), str(port), f"{rate_hz:g}", str(every)] if parked_every else [
        _RELAY, str(link), str(port)]
    relay = subprocess.Popen([sys.executable, "-c", *code], stdout=subprocess.PIPE, text=True,
                             preexec_fn=_prepared(nice, sched))
    try:
        relay.stdout.readline()
        cpu0, wall0 = _cpu_s(relay.pid), time.monotonic()
        emu.finished.wait(seconds + 60)
        cpu1, wall1 = _cpu_s(relay.pid), time.monotonic()
        out, _ = receiver.communicate(timeout=60)
        stamps = json.loads(out.strip().splitlines()[-1])
    finally:
        relay.kill()
        receiver.kill()
        emu.stop()
    wl = emu.write_log()
    return {"written": int(len(wl.t_write_s)), "received": len(stamps), "expected": len(range(0, n, every)),
            "latency": _latencies(wl.t_write_s, stamps, every), "cpu_share": (cpu1 - cpu0) / (wall1 - wall0)}


# --- per-stage costs, in this process ------------------------------------------------------------------------
def _frames(rate_hz: float, n: int) -> list[bytes]:
    """The emulator's MTData2 frames for the first n samples of the benchmark's stream."""
    rec = _recording(max(2.0, n / rate_hz + 1.0), rate_hz)
    from bridge.xsens.session import imu_outputs
    from sitl.emulator import encoder

    emu = Emulator(rec, link_path=Path(tempfile.gettempdir()) / f"acf-bench-unused-{os.getpid()}", rate_hz=rate_hz,
                   device=_device(rate_hz))
    emu.outputs = imu_outputs(rate_hz)  # as the daemon configures the MTi
    t = rec.t_s - rec.t_s[0]
    mag = (encoder.field_to_au(rec.mag, rec.mag_unit) if rec.mag is not None
           else np.full((len(t), 3), np.nan))  # in the MTi's unit, as the emulator's playback sends it
    out = []
    for i in range(n):
        emu._counter = i  # the emulator counts frames as it writes them; here they are only encoded
        out.append(emu._encode_sample(t[i], rec.gyr_rad_s[i], rec.acc_m_s2[i], mag[i]))
    return out


def stage_costs_us(rate_hz: float, out_hz: float, estimator: str, n: int = 4000) -> dict[str, float]:
    """Median µs per sample of each stage of the daemon's sample path."""
    import estimators
    from bridge.daemon import telemetry as T  # (mav branch: the daemon's own packer for the per-sample pair)
    from bridge.daemon.wire import FramePacker
    from bridge.daemon.warmup import dialect_bytecode
    from bridge.xsens import codec
    from bridge.xsens.layout import FrameLayout
    from bridge.xsens.samples import SampleBuilder
    from estimators.rotations import parse_mounting

    frames = _frames(rate_hz, n)
    every = int(round(rate_hz / out_hz))
    clock = time.perf_counter_ns
    cost: dict[str, list[int]] = {k: [] for k in ("read", "parse", "build", "estimator", "pack", "send")}
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(slave, False)
    poller = select.poll()
    poller.register(slave, select.POLLIN)
    chunks = []
    try:
        for f in frames:
            os.write(master, f)
            t0 = clock()
            poller.poll(100)
            chunk = os.read(slave, 65536)
            cost["read"].append(clock() - t0)
            chunks.append(chunk)
    finally:
        os.close(master)
        os.close(slave)
    parser = codec.FrameParser()
    builder = SampleBuilder(q_body_from_sensor=parse_mounting("z-up"), rate_hz=rate_hz)
    layout = FrameLayout.compile(codec.decode(frames[0]))  # the daemon's session learns it from the first frame
    est = estimators.make(estimator)
    dialect = dialect_bytecode()
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=200)
    pack_q = FramePacker(dialect, "ATTITUDE_QUATERNION", T.ATTITUDE_Q_ORDER)
    pack_a = FramePacker(dialect, "ATTITUDE", T.ATTITUDE_ORDER)
    udp_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp_rx.bind(("127.0.0.1", 0))
    udp_rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.connect(udp_rx.getsockname())
    prev_t = None
    try:
        for k, chunk in enumerate(chunks):
            t0 = clock()
            known, others = parser.feed_known(chunk, layout)
            t1 = clock()
            samples = [s for s in (builder.build_values(*v) for v in known) if s is not None]
            t2 = clock()
            cost["parse"].append(t1 - t0)
            cost["build"].append(t2 - t1)
            for s in samples:
                dt = 0.0 if prev_t is None else s.t_s - prev_t
                prev_t = s.t_s
                t0 = clock()
                att = est.update(s.gyr_rad_s, s.acc_m_s2, s.mag, dt)
                t1 = clock()
                cost["estimator"].append(t1 - t0)
                if k % every == 0:
                    t0 = clock()
                    q, e, w = att.quat_wxyz.tolist(), att.euler_rpy_rad.tolist(), att.rates_rad_s.tolist()
                    bufs = [pack_q.frame(mav, (k, *q, *w, 0.0, 0.0, 0.0, 0.0)), pack_a.frame(mav, (k, *e, *w))]
                    t1 = clock()
                    for b in bufs:
                        udp.send(b)
                    t2 = clock()
                    cost["pack"].append(t1 - t0)
                    cost["send"].append(t2 - t1)
            if k % 256 == 0:  # keep the receive buffer from filling
                udp_rx.setblocking(False)
                try:
                    while True:
                        udp_rx.recv(4096)
                except BlockingIOError:
                    pass
    finally:
        udp.close()
        udp_rx.close()
    med = {k: float(np.median(v)) / 1e3 for k, v in cost.items()}
    med["pack"] /= every  # once per output: per sample
    med["send"] /= every
    return med


def compiled_stage_costs_us(rate_hz: float, out_hz: float, estimator: str, n: int = 4000) -> dict[str, float]:
    """Median µs per sample of the daemon's compiled per-read path (its common case), one output interval's frames
    a read: framing + decode + build (``fastread``, with its Python around the kernel), the intervals, outputs and
    their stamps (``fastpath.plan``, the sample clock inside), the estimator's batch kernel over the read; and
    ``pair_pack_us``, the monitoring pair's packing per output (``wire.PairPacker``, one compiled call)."""
    import estimators
    from bridge.daemon import fastpath
    from bridge.daemon import telemetry as T
    from bridge.daemon.clock import SampleClock
    from bridge.daemon.warmup import dialect_bytecode
    from bridge.xsens import codec, fastread
    from bridge.xsens.layout import FrameLayout
    from bridge.xsens.samples import SampleBuilder
    from estimators.rotations import parse_mounting

    fastpath.load_kernels()
    frames = _frames(rate_hz, n)
    every = int(round(rate_hz / out_hz))
    clock = time.perf_counter_ns
    parser = codec.FrameParser()
    builder = SampleBuilder(q_body_from_sensor=parse_mounting("z-up"), rate_hz=rate_hz)
    layout = FrameLayout.compile(codec.decode(frames[0]))
    for f in frames[:2]:  # the stream's start sets the builder's references (the Python path)
        known, _ = parser.feed_known(f, layout)
        for v in known:
            builder.build_values(*v, 0.0)
    reader = fastread.FastReader(builder, parser)
    assert reader.applies(layout)
    block, plan = fastread.SampleBlock(), fastpath.Plan(fastread.BLOCK_SAMPLES)
    est = estimators.make(estimator)
    est.load_kernels()
    dialect = dialect_bytecode()
    mav = dialect.MAVLink(None, srcSystem=1, srcComponent=200)
    pair = T.monitoring_pair(dialect)
    sample_clock = SampleClock()
    cost: dict[str, list[float]] = {"fastread": [], "plan": [], "estimator": []}
    pack: list[float] = []
    prev = math.nan
    for k in range(2, len(frames) - every, every):
        parser._buf += b"".join(frames[k:k + every])
        t0 = clock()
        reader.read(block, 0.0)
        t1 = clock()
        m = block.n
        newest = float(block.t_s[m - 1]) if m else math.nan
        m_out, prev, *_ = plan.run(block.t_s, m, prev, 1.0 / rate_hz, 0.0, out_hz, 0.0, out_hz, False, sample_clock,
                                   newest, newest + 1e-3)  # (read a millisecond after the newest was taken)
        t2 = clock()
        est._batch(est._state, est._coeffs, block.gyr_rad_s[:m], block.acc_m_s2[:m], block.mag[:m], plan.dts[:m],
                   plan.out)
        t3 = clock()
        if m:
            cost["fastread"].append((t1 - t0) / m)
            cost["plan"].append((t2 - t1) / m)
            cost["estimator"].append((t3 - t2) / m)
            row = plan.out[m - 1]
            values = (newest, *row[fastpath.OUT_QUAT].tolist(), *row[fastpath.OUT_EULER].tolist(),
                      *row[fastpath.OUT_RATES].tolist())
            t4 = clock()
            pair.frame(mav, values)
            pack.append(clock() - t4)
    return {**{k: float(np.median(v)) / 1e3 for k, v in cost.items()}, "pair_pack_us": float(np.median(pack)) / 1e3}


def daemon_path_cost(rate_hz: float, out_hz: float, estimator: str, n: int = 4000) -> dict[str, float]:
    """The daemon's own per-sample path in this process: a ``Daemon`` (its links to a UDP sink) whose session
    reads a pty this function writes one frame at a time, ``Daemon._poll_device`` run on each (read, parse,
    build, estimator, stamp, decimate, pack and send when due). Figures that a loaded machine does not move:
    Python function calls and net allocated blocks per sample (``sys.getallocatedblocks``, gc off); and the
    best-of-3 median thread CPU µs per sample with the caches warm (a lower bound of the cold daemon's)."""
    import cProfile
    import gc
    import pstats

    from bridge.daemon import config
    from bridge.daemon.main import Daemon

    frames = _frames(rate_hz, n)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    parser = argparse.ArgumentParser()
    config.add_arguments(parser)
    with tempfile.TemporaryDirectory(prefix="acf-bench-path-") as tmp:
        args = parser.parse_args(["--estimator", estimator, "--device", str(Path(tmp) / "unused"), "--mavlink",
                                  f"udpout:127.0.0.1:{sink.getsockname()[1]}", "--state-file",
                                  str(Path(tmp) / "p.json"), "--sensor-rate", f"{rate_hz:g}", "--rate", f"{out_hz:g}"])
        daemon = Daemon(config.load(args))
    daemon.links.open_due(0.0)
    daemon.compile_kernels()
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(slave, False)
    daemon.session._ser, daemon.session._fd = object(), slave  # as connected: poll() reads the pty
    os.write(master, frames[0])
    daemon._poll_device(time.monotonic(), True)  # the first frame by the general path: the session learns its layout
    clock = time.thread_time_ns

    def drain() -> None:
        try:
            while True:
                sink.recv(4096)
        except BlockingIOError:
            pass

    every = max(1, int(round(rate_hz / out_hz)))

    from bridge.daemon.main import PARK_ONE_READ_MAX

    split = every > PARK_ONE_READ_MAX

    def feed(chunk: list[bytes], costs: list[int] | None = None) -> None:
        # as the loop reads once the clock is settled: one output interval's frames in one read (a long backlog:
        # the backlog in one read, then the sample to send in a read of its own); CPU per sample
        for k in range(0, len(chunk) - every + 1, every):
            took = 0
            bursts = (chunk[k:k + every - 1], chunk[k + every - 1:k + every]) if split else (chunk[k:k + every],)
            for burst in bursts:
                if burst:
                    os.write(master, b"".join(burst))  # (the device's side: not timed)
                    t0 = clock()
                    daemon._poll_device(time.monotonic(), True)  # as the loop does once its wait saw input
                    took += clock() - t0
            if costs is not None:
                costs.append(took / every)
            drain()

    try:
        # warm-up, three timed runs, allocations, profile (3 parts): each on new frames, whole output intervals
        part = (n - 1) // 8 // every * every
        frames = frames[1:]
        feed(frames[:part])
        best = math.inf
        for k in range(1, 4):
            costs: list[int] = []
            feed(frames[k * part:(k + 1) * part], costs)
            best = min(best, float(np.median(costs)) / 1e3)
        gc.disable()
        blocks0 = sys.getallocatedblocks()
        feed(frames[4 * part:5 * part])
        blocks = (sys.getallocatedblocks() - blocks0) / part
        gc.enable()
        prof = cProfile.Profile()
        prof.runcall(feed, frames[5 * part:8 * part])
        stats = pstats.Stats(prof)
        calls = stats.total_calls / (3 * part)
        # where they are: the functions called most, per sample
        top = sorted(((nc, f"{Path(file).name}:{name}") for (file, _, name), (_, nc, *_) in stats.stats.items()),
                     reverse=True)[:10]
    finally:
        os.close(master)
        os.close(slave)
        daemon.session._ser = daemon.session._fd = None
        daemon.links.close()
        sink.close()
    return {"warm_us": best, "calls": calls, "blocks": blocks,
            "top_calls": [(where, n / (3 * part)) for n, where in top]}


def _print_run(label: str, rate_in: float, d: dict, p: dict, load: tuple[float, float]) -> dict:
    """One daemon run and its relay run (same conditions): the headline figures, printed; their report entry."""
    lost = d["written"] - d["received"] if d["received"] is not None else None
    lat, first = d["latency"]
    p50, p99 = np.percentile(lat, [50, 99])
    r50, r99 = np.percentile(p["latency"][0], [50, 99])
    q = p["parked"]
    q50, q99 = np.percentile(q["latency"][0], [50, 99])
    cpu_target = 0.03 if rate_in <= 400 else 0.12
    mem = d["memory_kb"]
    per_sample_us = d["cpu_share"] / rate_in * 1e6
    relay_us = p["cpu_share"] / rate_in * 1e6
    switches = d["switches_per_s"]
    stop = d["stop_line"]
    print(f"  [{label}] (load average {load[0]:.1f} at the start of the daemon's run, {load[1]:.1f} at the end of "
          f"the relay's)")
    print(f"  daemon CPU {100 * d['cpu_share']:.1f} % of a core = {per_sample_us:.0f} µs per sample "
          f"(target ≤ {100 * cpu_target:g} %); bare relay {100 * p['cpu_share']:.1f} % = {relay_us:.0f} µs "
          f"per sample; daemon / relay {d['cpu_share'] / max(p['cpu_share'], 1e-9):.1f}")
    print(f"  wake-ups: {switches['voluntary_ctxt_switches']:.0f} voluntary context switches per s "
          f"({switches['voluntary_ctxt_switches'] / rate_in:.2f} per sample; the relay wakes once per frame), "
          f"{switches['nonvoluntary_ctxt_switches']:.0f} involuntary per s" +
          (f"; the daemon's own count: {stop['wakeups'] / stop['seconds']:.0f} per s over its life, "
           f"{stop['backlog_reads']:.0f} backlog reads, {stop['early']:.0f} of them before the sample to send"
           if stop else "; no stop line"))
    print(f"  latency p50 {p50:.3f} ms (≤ 0.5)  p99 {p99:.3f} ms (≤ 2)  max {lat.max():.3f} ms  "
          f"[{len(lat)} outputs, the first carrying frame {first}]; bare relay p50 {r50:.3f}  p99 {r99:.3f} ms")
    print(f"  the design's floor, a parked relay (one wake-up per output as the daemon parks, no work: read, send): "
          f"p50 {q50:.3f}  p99 {q99:.3f} ms, CPU {100 * q['cpu_share']:.1f} % of a core, lost "
          f"{q['expected'] - q['received']}; the daemon's work above it: p50 +{p50 - q50:.3f} ms, CPU "
          f"+{100 * (d['cpu_share'] - q['cpu_share']):.1f} %")
    print(f"  lost samples {lost if lost is not None else 'unknown (no stop line)'} (target 0); "
          f"relay lost {p['written'] - p['received']}")
    print(f"  memory VmRSS {mem.get('VmRSS', 0) / 1024:.0f} MB (≤ 150): anonymous {mem.get('RssAnon', 0) / 1024:.0f}"
          f" MB, file-backed {mem.get('RssFile', 0) / 1024:.0f} MB (shared libraries); peak {mem.get('VmHWM', 0) / 1024:.0f} MB")
    tr = d.get("trace")
    if tr and tr["outputs"]:
        print(f"  traced (every output logged at DEBUG after its send: the CPU figure above includes the logging): "
              f"{tr['outputs']} outputs, {100 * tr['parked_share']:.0f} % read by a parked wake; wait (write → wake) "
              f"p50 {tr['wait_ms']['p50']:.3f} p99 {tr['wait_ms']['p99']:.3f} ms, work (wake → sent) p50 "
              f"{tr['work_ms']['p50']:.3f} p99 {tr['work_ms']['p99']:.3f} ms, delivery (sent → received) p50 "
              f"{tr['delivery_ms']['p50']:.3f} p99 {tr['delivery_ms']['p99']:.3f} ms")
        print(f"    {tr['over_2ms']} outputs over 2 ms: " + ", ".join(f"{k} {v}" for k, v in tr["causes"].items()))
    met = {"cpu": bool(d["cpu_share"] <= cpu_target), "lost": lost == 0, "p50": bool(p50 <= 0.5),
           "p99": bool(p99 <= 2.0), "memory": mem.get("VmRSS", 1e9) <= 150 * 1024}
    return {"scheduling": label, "samples_written": d["written"],
            "load_average": list(load), "cpu_share": d["cpu_share"], "cpu_target": cpu_target,
            "cpu_us_per_sample": per_sample_us, "relay_cpu_share": p["cpu_share"],
            "voluntary_switches_per_s": switches["voluntary_ctxt_switches"],
            "nonvoluntary_switches_per_s": switches["nonvoluntary_ctxt_switches"], "stop_line": stop,
            "latency_ms": {"p50": float(p50), "p99": float(p99), "max": float(lat.max()), "outputs": len(lat)},
            "relay_latency_ms": {"p50": float(r50), "p99": float(r99)},
            "parked_relay_latency_ms": {"p50": float(q50), "p99": float(q99)},
            "parked_relay_cpu_share": q["cpu_share"], "parked_relay_lost": q["expected"] - q["received"],
            "lost_samples": lost, "relay_lost": p["written"] - p["received"],
            "memory_kb": mem, "trace": tr, "targets_met": met}


def _sched_arg(text: str) -> tuple[str, int]:
    policy, _, prio = text.partition(":")
    if policy not in SCHED_POLICIES or not prio.isdigit() or not 1 <= int(prio) <= 99:
        raise argparse.ArgumentTypeError(f"{text!r}: give POLICY:PRIORITY, POLICY fifo or rr, PRIORITY 1..99 "
                                         "(e.g. fifo:50)")
    return policy, int(prio)


def main() -> int:
    from bridge.daemon.config import Config

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--cases", default="400:50,2000:50", help="RATE_IN:RATE_OUT pairs, Hz")
    ap.add_argument("--estimator", default=Config().estimator, help="default: the daemon's (%(default)s)")
    ap.add_argument("--json", type=Path, metavar="FILE", help="write every figure to FILE (also when a target "
                                                              "is not met)")
    ap.add_argument("--profile", type=Path, metavar="DIR",
                    help="run the daemon under cProfile and write DIR/daemon-RATE.prof per case (its CPU and "
                         "latency figures are then the profiler's, not the daemon's)")
    ap.add_argument("--nice", type=int, default=0,
                    help="run everything (emulator, daemon, relay, receiver) at this niceness (needs root)")
    ap.add_argument("--sched", type=_sched_arg, metavar="POLICY:PRIO",
                    help="also run each case with the daemon (and the relay, and the receiver that stands for the "
                         "autopilot's UART) under this real-time policy, as a unit's CPUSchedulingPolicy= / "
                         "CPUSchedulingPriority= runs the service (e.g. fifo:50; needs root); the default "
                         "scheduling's run is printed beside it")
    ap.add_argument("--cpus", metavar="LIST", type=lambda t: {int(c) for c in t.split(",")},
                    help="in that run, also pin the daemon and the relay to these CPUs (a unit's CPUAffinity=), "
                         "e.g. 1, and the emulator and the receiver to the others")
    ap.add_argument("--pi-class", type=float, metavar="K",
                    help="also run each case with the daemon (and the relay) pinned to the last CPU, of which a "
                         "real-time competitor takes all but 1/K in 1 ms periods (a core K times slower, as the "
                         "latency sees it; the emulator and the receiver on the other CPUs): the Pi-class estimate. "
                         "Its CPU figure is this machine's; times K it is a slower core's share (K: an assumption)")
    ap.add_argument("--slow-log", type=Path, metavar="DIR",
                    help="run the daemon at --log-level DEBUG and keep its log as DIR/daemon-RATE.log: each output "
                         "sent > 1.5 ms after its sample's stamp is a 'slow output' line with its wake's story")
    ap.add_argument("--trace", action="store_true",
                    help="log every output (DEBUG, after its send) and split each latency into wait (write → wake), "
                         "work (wake → sent) and delivery, with the causes of the outputs over 2 ms")
    ap.add_argument("--cold", action="store_true",
                    help="also measure a first start without warm-up: the daemon at 400 Hz with an empty kernel cache "
                         "(it compiles, in a child process), its time to the MTi and VmRSS/VmHWM while streaming")
    ap.add_argument("--no-stages", dest="stages", action="store_false",
                    help="skip the in-process per-stage costs (the processes' figures only)")
    args = ap.parse_args()
    cases = [tuple(float(x) for x in c.split(":")) for c in args.cases.split(",")]
    if args.profile:
        args.profile.mkdir(parents=True, exist_ok=True)
    if args.slow_log:
        args.slow_log.mkdir(parents=True, exist_ok=True)
    if args.nice:
        os.nice(args.nice)  # this process too (the emulator's writer, inherited by the receiver): one priority
    warm_s = warm_up(args.estimator)
    ok = True
    load_at_start = os.getloadavg()[0]
    print(f"daemon benchmark: estimator {args.estimator}, nice {args.nice}, {args.seconds:g} s per case, "
          f"{os.cpu_count()} cores, load average {load_at_start:.1f} at start; warm-up {warm_s:.1f} s")
    interval_s = 1.0 / min(out for _, out in cases)
    wc = wake_cost(interval_s)
    w, a, b = wc["warm"], wc["after_sleep"], wc["after_sleep_and_1ms"]
    print(f"a wake-up's cost here (median µs of 20 struct.pack calls / of sending one datagram): warm "
          f"{w['pack_us']:.0f} / {w['send_us']:.0f}; after a {1e3 * interval_s:g} ms sleep (an output interval) "
          f"{a['pack_us']:.0f} / {a['send_us']:.0f}; after that sleep and 1 ms of busy-waiting first "
          f"{b['pack_us']:.0f} / {b['send_us']:.0f} (" + (
              "no cheaper: the cost is the memory the work touches, evicted while the process slept, not the time "
              "since the wake)" if b["pack_us"] >= 0.8 * a["pack_us"] else "cheaper: part of it is the time since "
              "the wake)"))
    report = {"estimator": args.estimator, "seconds": args.seconds, "nice": args.nice, "cores": os.cpu_count(),
              "load_average_at_start": load_at_start, "warm_up_s": warm_s, "wake_cost_us": wc, "cases": [],
              "cases_scheduled": []}
    schedules = [("default scheduling", None)]
    if args.sched or args.cpus:
        policy, prio = args.sched or (None, 0)
        schedules.append(("with the unit's scheduling: " + ", ".join(
            ([f"SCHED_{policy.upper()} priority {prio}"] if policy else []) +
            ([f"pinned to CPU {','.join(map(str, sorted(args.cpus)))}"] if args.cpus else [])),
            (policy, prio, args.cpus)))
    # every daemon runs before this process loads an estimator kernel (the per-stage costs below): a second
    # process mapping LLVM would keep the daemon's LLVM pages resident (the kernel reclaims only unshared
    # pages, bridge/daemon/lean.py), which no deployment has
    if args.pi_class:
        cpu = max(os.sched_getaffinity(0))
        schedules.append((f"Pi-class: pinned to CPU {cpu}, a competitor taking {100 * (1 - 1 / args.pi_class):.0f} % "
                          f"of it in 1 ms periods (a core {args.pi_class:g} x slower)", (None, 0, {cpu})))
    # with a real-time daemon, the emulated MTi's writer runs above it in every run of this invocation (the
    # default scheduling's too: one instrument for the pair), so that its write stamps stay right after its writes
    writer_prio = min(99, args.sched[1] + 1) if args.sched else None
    if writer_prio is not None:
        print(f"the emulated MTi's writer thread runs under SCHED_FIFO priority {writer_prio} in every run below (a "
              "device is not preempted by the host: its write stamps stay right after its writes)")
    report["emulator_writer_fifo_priority"] = writer_prio
    runs = []
    for rate_in, rate_out in cases:
        for label, sched in schedules:
            competitor = None
            everything = os.sched_getaffinity(0)
            if sched is not None and sched[2]:  # a pinned daemon: the emulator's thread and the receiver elsewhere
                os.sched_setaffinity(0, everything - sched[2])
            if label.startswith("Pi-class"):
                competitor = start_competitor(args.pi_class, max(sched[2]))
            tag = f"{rate_in:g}" + ("-scheduled" if sched else "")
            load_start = os.getloadavg()[0]
            with tempfile.TemporaryDirectory(prefix="acf-bench-") as tmp:
                d = run_daemon(args.seconds, rate_in, rate_out, args.estimator, Path(tmp), nice=args.nice,
                               profile=args.profile / f"daemon-{tag}.prof" if args.profile else None,
                               keep_log=args.slow_log / f"daemon-{tag}.log" if args.slow_log else None,
                               sched=sched, trace=args.trace, writer_prio=writer_prio)
                p = run_relay(args.seconds, rate_in, Path(tmp), nice=args.nice, sched=sched, writer_prio=writer_prio)
                p["parked"] = run_relay(args.seconds, rate_in, Path(tmp), nice=args.nice, sched=sched,
                                        writer_prio=writer_prio, parked_every=max(1, round(rate_in / rate_out)))
            if competitor is not None:
                d["competitor_share"] = stop_competitor(competitor)
            os.sched_setaffinity(0, everything)
            runs.append((rate_in, rate_out, label, sched, d, p, (load_start, os.getloadavg()[0])))
    for rate_in, rate_out in cases:
        print(f"\n{rate_in:g} Hz in / {rate_out:g} Hz out:")
        for r_in, r_out, label, sched, d, p, load in runs:
            if (r_in, r_out) != (rate_in, rate_out):
                continue
            entry = {"rate_in_hz": rate_in, "rate_out_hz": rate_out, **_print_run(label, rate_in, d, p, load)}
            ok &= all(entry["targets_met"].values())
            if "competitor_share" in d:
                share = d["competitor_share"]
                entry["competitor_share"] = share
                entry["pi_class_k"] = args.pi_class
                print(f"  the competitor took {100 * share:.0f} % of the CPU (asked {100 * (1 - 1 / args.pi_class):.0f} %)"
                      if share is not None else "  the competitor's share: unknown")
                print(f"  on a core {args.pi_class:g} x slower the daemon's CPU would be about "
                      f"{100 * args.pi_class * d['cpu_share']:.0f} % of it (this machine's share times K: K assumed, "
                      f"not measured)")
            report["cases_scheduled" if sched else "cases"].append(entry)
        if args.stages:
            entry = next(c for c in report["cases"] if c["rate_in_hz"] == rate_in)
            entry.update(_print_stages(rate_in, rate_out, args.estimator, entry["cpu_us_per_sample"]))
    if args.cold:
        with tempfile.TemporaryDirectory(prefix="acf-bench-cold-") as tmp:
            cold = run_cold_start(args.estimator, Path(tmp))
        mem = cold["memory_kb"]
        print(f"\ncold first start (empty kernel cache, 400 Hz; kernels compiled "
              f"{'in a child process' if cold['compiled_in_child'] else 'in the daemon'}): the MTi configured after "
              f"{cold['ready_s']:.1f} s; then VmRSS {mem.get('VmRSS', 0) / 1024:.0f} MB (≤ 150), peak VmHWM "
              f"{mem.get('VmHWM', 0) / 1024:.0f} MB")
        ok &= mem.get("VmRSS", 1e9) <= 150 * 1024
        report["cold_start"] = cold
    print("\ntargets met" if ok else "\ntargets NOT met")
    report["targets_met"] = ok
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
        print(f"figures written to {args.json}")
    return 0 if ok else 1


def _print_stages(rate_in: float, rate_out: float, estimator: str, per_sample_us: float) -> dict:
    """The in-process per-stage costs of one case, printed; their report entries."""
    stages = stage_costs_us(rate_in, rate_out, estimator)
    compiled = compiled_stage_costs_us(rate_in, rate_out, estimator)
    path = daemon_path_cost(rate_in, rate_out, estimator)
    total = sum(stages.values())
    print("  per-stage, µs per sample (median, in-process), the Python path (a read per frame; the daemon's "
          "reference and fallback): " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
          + f"; sum {total:.1f}")
    print(f"  the compiled path, an output interval's {int(round(rate_in / rate_out))} frames a read, µs per "
          "sample: " + ", ".join(f"{k} {v:.2f}" for k, v in compiled.items() if k != "pair_pack_us") +
          f"; then per output pack {compiled['pair_pack_us']:.1f} (the pair in one compiled call; the Python path's "
          f"{stages['pack'] * rate_in / rate_out:.1f}) and send {stages['send'] * rate_in / rate_out:.1f} µs "
          f"(the rest of {per_sample_us:.0f} µs a sample: the wake-ups, the loop, timers, the Python "
          "between stages)")
    print(f"  the daemon's per-sample path in-process (Daemon._poll_device as the loop reads, an output interval "
          f"a read): {path['calls']:.1f} Python calls and {path['blocks']:+.2f} "
          f"allocated blocks per sample; {path['warm_us']:.1f} µs CPU warm (best of 3 medians)")
    print("    most called, per sample: " + ", ".join(f"{where} {n:.2f}" for where, n in path["top_calls"]))
    return {"stages_us_per_sample": stages, "compiled_stages_us_per_sample": compiled, "path": path}


if __name__ == "__main__":
    sys.exit(main())
