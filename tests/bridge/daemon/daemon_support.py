"""Test support for the daemon: start the real process, receive its MAVLink on loopback.

The daemon runs as a subprocess (``python -m bridge.cli run``) against an emulated MTi on a
pseudo-terminal; what it sends is received on a UDP socket bound to a free loopback port and parsed with
the project's dialect (pymavlink). Every process and socket is closed in the fixtures' teardown.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import mavlink_defs

ROOT = Path(__file__).resolve().parents[3]
# The estimator under test: the daemon's default. Another one can be named while the default is being worked on.
ESTIMATOR = os.environ.get("ACF_BRIDGE_TEST_ESTIMATOR", "acf")


def free_udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def free_udp_port() -> int:
    with free_udp_socket() as s:
        return s.getsockname()[1]


class Receiver:
    """A ground station on a UDP port: records every message with its CLOCK_MONOTONIC receipt time."""

    def __init__(self, key: bytes | None = None, system_id: int = 255, component_id: int = 190, port: int = 0):
        self.dialect = mavlink_defs.load()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.mav = self.dialect.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        if key is not None:
            from bridge.daemon.signing import initial_timestamp

            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 7
            self.mav.signing.timestamp = initial_timestamp()
            self.mav.signing.allow_unsigned_callback = lambda mav, msg_id: True
        self.peer = None
        self.lock = threading.Lock()
        self.messages: list[tuple[float, object]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop:
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            except OSError:
                if self._stop:
                    return
                continue
            t = time.monotonic()
            self.peer = addr
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:
                msgs = []
            with self.lock:
                for m in msgs:
                    if m.get_type() != "BAD_DATA":
                        self.messages.append((t, m))

    # pymavlink's MAVLink.send writes here
    def write(self, buf) -> None:
        if self.peer is not None:
            self.sock.sendto(bytes(buf), self.peer)

    def send(self, msg) -> None:
        self.mav.send(msg)

    def of_type(self, kind: str, since: float = 0.0) -> list[tuple[float, object]]:
        with self.lock:
            return [(t, m) for t, m in self.messages if m.get_type() == kind and t >= since]

    def wait_for(self, kind: str, timeout: float = 10.0, cond=None, since: float = 0.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, m in self.of_type(kind, since):
                if cond is None or cond(m):
                    return m
            time.sleep(0.02)
        return None

    def texts(self) -> list[str]:
        """STATUSTEXTs, chunks (same ``id``, MAVLink 2 extension) joined in ``chunk_seq`` order."""
        out: list[str] = []
        chunks: dict[int, list] = {}
        for _, m in self.of_type("STATUSTEXT"):
            if not getattr(m, "id", 0):
                out.append(m.text)
                continue
            chunks.setdefault(m.id, []).append(m)
            if len(m.text) < 50:  # the last chunk (NUL-terminated, shorter than the field)
                parts = sorted(chunks.pop(m.id), key=lambda c: c.chunk_seq)
                out.append("".join(c.text for c in parts))
        return out

    def wait_text(self, needle: str, timeout: float = 10.0) -> str | None:
        """The first STATUSTEXT (chunks joined) containing ``needle``, waiting up to ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            for text in self.texts():
                if needle.lower() in text.lower():
                    return text
            if time.monotonic() > deadline:
                return None
            time.sleep(0.02)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2)
        self.sock.close()


class DaemonProcess:
    """``python -m bridge.cli run ARGS`` with its stderr in a file; killed on close."""

    def __init__(self, args: list[str], tmp: Path, env: dict | None = None, name: str = "daemon"):
        self.log_path = tmp / f"{name}.log"
        self._log = open(self.log_path, "wb")
        full_env = dict(os.environ)
        for var in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID", "JOURNAL_STREAM", "INVOCATION_ID"):
            full_env.pop(var, None)
        full_env.update(env or {})
        self.proc = subprocess.Popen([sys.executable, "-m", "bridge.cli", "run", *args], cwd=ROOT,
                                     stdout=self._log, stderr=subprocess.STDOUT, env=full_env)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def terminate(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
            return -9

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self._log.close()


# --- the emulated MTi (sitl.emulator) and the bench around the daemon ----------------------------------------
def synthetic_recording(n: int, rate_hz: float, seed: int = 1):
    """A sensor-frame (z up) recording of a body swinging about all three axes, for the emulator."""
    import numpy as np

    from estimators import rotations as rot
    from sitl.loaders import Recording

    t = np.arange(n) / rate_hz
    gyr = np.stack([0.6 * np.sin(2 * np.pi * 0.4 * t), 0.4 * np.cos(2 * np.pi * 0.25 * t),
                    0.3 * np.sin(2 * np.pi * 0.1 * t + 0.5)], axis=1)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    acc = np.empty((n, 3))
    mag = np.empty((n, 3))
    f_up = np.array([0.0, 0.0, 9.81])  # specific force at rest in the sensor's z-up earth frame
    m_earth = np.array([0.0, 0.2, -0.45])
    rng = np.random.default_rng(seed)
    for i in range(n):
        qc = rot.quat_conj(q)
        acc[i] = rot.quat_rotate(qc, f_up)
        mag[i] = rot.quat_rotate(qc, m_earth)
        q = rot.quat_normalize(rot.quat_mul(q, rot.quat_exp(gyr[i] / rate_hz)))
    gyr = gyr + rng.normal(0, 0.002, gyr.shape)
    acc = acc + rng.normal(0, 0.02, acc.shape)
    return Recording(name="swing", t_s=t, gyr_rad_s=gyr, acc_m_s2=acc, mag=mag, mag_unit="a.u.",
                     q_body_from_sensor=rot.MOUNTING_Z_UP, rate_hz=rate_hz)


class Bench:
    """An emulated MTi (sitl.emulator) on a pty, a ground-station receiver, and the daemon between them."""

    def __init__(self, tmp: Path, rate_hz: float = 200.0, seconds: float = 5.0, loop: bool = False,
                 key: bytes | None = None, baud: int = 921600, recording=None, faults=None):
        from sitl.emulator import Emulator

        self.tmp = tmp
        self.rate_hz = rate_hz
        self.baud = baud
        self.recording = recording or synthetic_recording(int(round(rate_hz * seconds)), rate_hz)
        self.link = tmp / "ttyMTi"
        self.emu = Emulator(self.recording, link_path=self.link, rate_hz=rate_hz, loop=loop, baudrate=baud,
                            faults=faults)
        self.emu.start()
        self.rx = Receiver(key=key)
        self.daemons: list[DaemonProcess] = []
        self.state_file = tmp / "params.json"
        self.extra_receivers: list[Receiver] = []

    def base_args(self) -> list[str]:
        return ["--estimator", ESTIMATOR, "--device", str(self.link), "--baud", str(self.baud), "--sensor-rate", f"{self.rate_hz:g}",
                "--mavlink", self.rx.url, "--state-file", str(self.state_file)]

    def start_daemon(self, *args: str, base: bool = True, wait_connected: bool = True,
                     env: dict | None = None) -> DaemonProcess:
        since = time.monotonic()
        d = DaemonProcess((self.base_args() if base else []) + list(args), self.tmp, env=env,
                          name=f"daemon{len(self.daemons)}")
        self.daemons.append(d)
        if wait_connected:
            m = self.rx.wait_for("STATUSTEXT", 60, cond=lambda m: "connected" in m.text, since=since)
            assert m is not None, "the daemon never reported the MTi connected:\n" + d.log()
        return d

    def wait_finished(self, timeout: float = 120.0) -> None:
        assert self.emu.finished.wait(timeout), "the emulator did not finish its recording"
        time.sleep(0.3)

    def close(self) -> None:
        for d in self.daemons:
            d.close()
        self.emu.stop()
        self.rx.close()
        for r in self.extra_receivers:
            r.close()


def offline_estimates(raw: bytes, estimator: str = ESTIMATOR, mounting: str = "z-up", **params):
    """The estimator run offline on a byte stream, with the daemon's interval rule (first dt 0)."""
    import numpy as np

    import estimators
    from bridge.xsens import codec, mtdata2
    from bridge.xsens.messages import MTDATA2
    from bridge.xsens.samples import SampleBuilder
    from estimators.rotations import parse_mounting

    parser = codec.FrameParser()
    builder = SampleBuilder(q_body_from_sensor=parse_mounting(mounting))
    samples = [builder.build(mtdata2.decode(f.data)) for f in parser.feed(raw) if f.mid == MTDATA2]
    samples = [s for s in samples if s is not None]
    t = np.array([s.t_s for s in samples])
    dt = np.concatenate([[0.0], np.diff(t)])
    est = estimators.make(estimator, **params)
    out = est.batch(np.array([s.gyr_rad_s for s in samples]), np.array([s.acc_m_s2 for s in samples]),
                    np.array([s.mag for s in samples]), dt)
    return samples, out


# --- a simulated autopilot (fake_autopilot.py, its own process) and MAVSDK's raw ODOMETRY -------------------
class FakeAutopilot:
    """``fake_autopilot.py`` as a process: PX4's side of the link on a UDP port (``url`` for the daemon)."""

    def __init__(self, tmp: Path, gcs_port: int, clock_offset_s: float = 5000.0, roll_rad: float = 0.5):
        port_file = tmp / "autopilot.port"
        self.clock_offset_s = clock_offset_s
        self.roll_rad = roll_rad
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("fake_autopilot.py")), "--port-file", str(port_file),
             "--gcs-port", str(gcs_port), "--clock-offset-s", str(clock_offset_s), "--roll", str(roll_rad)],
            stdout=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while not (port_file.exists() and port_file.read_text()):
            assert time.monotonic() < deadline and self.proc.poll() is None, "the simulated autopilot did not start"
            time.sleep(0.05)
        self.url = f"udpout:127.0.0.1:{int(port_file.read_text())}"

    def finish(self) -> dict:
        """Stop it; what it measured (``timesync`` errors, ``odometry`` received)."""
        import json

        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=20)
        return json.loads(out.strip().splitlines()[-1])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)


def subscribe_odometry_raw(telemetry, out: list) -> None:
    """MAVSDK's ``telemetry.odometry()`` as its C library decodes it. The Python wrapper converts ``frame_id``
    into an enum that lacks MAV_FRAME_LOCAL_FRD (20) and MAV_FRAME_BODY_FRD (12) (it prints "Error in odometry
    callback" and drops them), so the C structure is read here with the wrapper's own ctypes types."""
    import ctypes

    from mavsdk.plugins.telemetry import telemetry as tm

    lib = telemetry._lib

    def on_odometry(c, _ud):
        cov = c.pose_covariance
        out.append({"t": time.monotonic(), "time_usec": int(c.time_usec), "frame_id": int(c.frame_id),
                    "child_frame_id": int(c.child_frame_id), "q": (c.q.w, c.q.x, c.q.y, c.q.z),
                    "rates": (c.angular_velocity_body.roll_rad_s, c.angular_velocity_body.pitch_rad_s,
                              c.angular_velocity_body.yaw_rad_s),
                    "pose_covariance": [cov.covariance_matrix[i] for i in range(cov.covariance_matrix_size)]})
        lib.mavsdk_telemetry_odometry_destroy(ctypes.byref(c))

    callback = tm.OdometryCallback(on_odometry)
    handle = lib.mavsdk_telemetry_subscribe_odometry(telemetry._require_handle(), callback, None)
    telemetry._subscriptions[handle] = (callback, lib.mavsdk_telemetry_unsubscribe_odometry)
