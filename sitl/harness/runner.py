"""One SITL run: the emulated MTi, the real daemon as a subprocess, and the MAVLink receiver, wired together.

``Chain`` is the three processes' life cycle as a context manager:

1. the receiver binds a free UDP port on 127.0.0.1 (it stands for the ground station); with
   ``autopilot=True`` (the closed loop) the daemon's peer is a simulated PX4 autopilot instead
   (``sitl.autopilot_sim``: HEARTBEAT as MAV_AUTOPILOT_PX4 on the vehicle's system id, TIMESYNC answered),
   as on a vehicle, so the daemon sends what it sends to an autopilot (ODOMETRY); everything it receives
   goes to the receiver as well;
2. the emulator opens a pseudo-terminal and links ``WORKDIR/mti`` to it (``sitl.emulator``, in-process);
3. the daemon starts as its own process on that link, sending to the receiver (``daemon_process``);
4. the chain is ready once the daemon has opened the device; a replay then plays the recording, the closed
   loop feeds samples one by one;
5. on exit everything is stopped, whatever happened: the daemon (SIGTERM, then SIGKILL), the emulator, the
   receiver; the work directory (pty link, daemon log, state file) is removed.

Fault injection goes through the real chain: stalls, drops, corruption, a vanishing port and a sign error in
the sensor data (one axis of the gyroscope, accelerometer or magnetometer negated in every frame the emulated
MTi sends, as a miswired sensor would) are the emulator's, given as its ``sitl.emulator.Faults`` (the one
``Faults`` of the project); a wrong mounting (``mounting=``) is what the daemon is started with; stopping the
daemon (``stop_daemon_at_s=``) kills the real process.
"""
from __future__ import annotations

import argparse
import logging
import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.emulator import WriteLog
from sitl.harness.compare import Comparison, Thresholds, compare
from sitl.harness.daemon_process import DaemonProcess
from sitl.harness.receiver import Receiver

#: The mark on an event that came after the stream ran out (the daemon's stall report): the end, not a fault;
#: sitl.harness.report lists such events apart.
AFTER_END = "  (after the end of the stream: expected)"

log = logging.getLogger(__name__)

BAUD = 921600  # what an MTi streaming 100–400 Hz of MTData2 needs
READY_TIMEOUT_S = 60.0
CONFIGURE_GRACE_S = 3.0  # the daemon's first start compiles the estimator's kernel (numba, cached afterwards)


class HarnessError(RuntimeError):
    """The chain could not be set up; the message says which part and shows its log."""


def injections_from_args(args: argparse.Namespace) -> dict:
    """``run_replay`` / ``run_closed_loop`` keyword arguments from the ``--inject-*`` options: the device's
    faults as the emulator's one ``Faults``, and the two the daemon suffers (a wrong mounting, a kill)."""
    from sitl.emulator import Faults

    stall, vanish = args.inject_stall, args.inject_vanish
    faults = Faults(drop_prob=args.inject_drop or 0.0, corrupt_prob=args.inject_corrupt or 0.0,
                    stall_at_s=stall[0] if stall else None, stall_s=stall[1] if stall else 0.0,
                    vanish_at_s=vanish[0] if vanish else None, vanish_s=vanish[1] if vanish else 0.0,
                    flip_axes=tuple(args.inject_sign or ()))
    return {"faults": faults, "mounting": args.inject_mounting, "stop_daemon_at_s": args.stop_daemon_at}


def mounting_text(q_wxyz) -> str:
    """The daemon's ``--mounting`` for a quaternion (``w,x,y,z``, full precision)."""
    return ",".join(repr(float(v)) for v in np.asarray(q_wxyz, dtype=float))


class Chain:
    """The emulator, the daemon and the receiver, started in that order and always stopped (see the module)."""

    def __init__(self, *, rate_hz: float, mounting: str, recording=None, speed: float = 1.0,
                 faults=None, emulator_rate_hz: float | None = None, autopilot: bool = False):
        from sitl.emulator import Faults

        self.rate_hz = rate_hz
        self.mounting = mounting  # what the daemon is told (a fault test passes a wrong one)
        self.recording = recording
        self.speed = speed
        self.faults = faults or Faults()
        self.emulator_rate_hz = emulator_rate_hz
        self._workdir: Path | None = None
        self.receiver: Receiver | None = None
        self.want_autopilot = autopilot
        self.autopilot = None  # sitl.autopilot_sim.AutopilotSim when asked for
        self.emulator = None
        self.daemon: DaemonProcess | None = None
        self.daemon_stopped_at: float | None = None
        self._exit_code: int | None = None

    # -- life cycle
    def __enter__(self) -> "Chain":
        try:
            self._start()
        except BaseException:
            self._teardown()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._teardown()

    def _start(self) -> None:
        from sitl.emulator import Emulator

        self._workdir = Path(tempfile.mkdtemp(prefix="acf-sitl-"))
        if self.want_autopilot:
            from sitl.autopilot_sim import AutopilotSim

            self.receiver = Receiver(listen=False).start()
            # its clock is monotonic time itself: a synced daemon's ODOMETRY time_usec reads on our clock
            self.autopilot = AutopilotSim(attitude_rate_hz=0.0, clock_offset_s=0.0, timesync_interval_s=None,
                                          on_message=self.receiver.handle).start()
            mavlink_url = self.autopilot.url_for_bridge
        else:
            self.receiver = Receiver().start()
            mavlink_url = self.receiver.url_for_sender
        link = self._workdir / "mti"
        # The daemon configures the MTi's output rate; ask for the recording's own (MTi rates are whole Hz)
        # so that the estimator sees every sample, at the baud rate an MTi needs for it.
        sensor_rate = self.emulator_rate_hz or getattr(self.recording, "rate_hz", 100.0)
        sensor_rate = float(min(max(round(sensor_rate), 1), 400))
        self.sensor_rate_hz = sensor_rate
        self.emulator = Emulator(self.recording, link, rate_hz=sensor_rate, speed=self.speed,
                                 faults=self.faults, baudrate=BAUD).start()
        self.daemon = DaemonProcess(self._workdir, str(link), mavlink_url, self.rate_hz,
                                    self.mounting,
                                    extra_args=["--baud", str(BAUD), "--sensor-rate", f"{sensor_rate:g}",
                                                # the vehicle flies on ODOMETRY: at the output rate asked for
                                                *(["--odometry-rate", f"{self.rate_hz:g}"] if self.want_autopilot
                                                  else [])]).start()
        self._wait_ready()

    def _wait_ready(self) -> None:
        """Until the daemon has the port open and the emulator measures; a daemon that dies says why."""
        deadline = time.monotonic() + READY_TIMEOUT_S
        measuring_since = None
        while time.monotonic() < deadline:
            if not self.daemon.running:
                raise HarnessError(f"the daemon exited with code {self.daemon.proc.returncode} before it opened "
                                   f"the emulated MTi; its log ends:\n{self.daemon.log_tail()}")
            if self.emulator.wait_measuring(0.1):
                # the daemon configures the device, then sends GoToMeasurement: ready after that, or after
                # CONFIGURE_GRACE_S of measuring for a daemon that takes the stream as it comes
                if self.stream_start_s() is not None:
                    return
                if measuring_since is None:
                    measuring_since = time.monotonic()
                elif time.monotonic() - measuring_since > CONFIGURE_GRACE_S:
                    return
                time.sleep(0.02)
        raise HarnessError(f"the daemon did not open the emulated MTi within {READY_TIMEOUT_S:.0f} s; its log "
                           f"ends:\n{self.daemon.log_tail()}")

    def _teardown(self) -> None:
        if self.daemon is not None:
            code = self.daemon.stop()
            self._exit_code = code if self._exit_code is None else self._exit_code
        if self.emulator is not None:
            self.emulator.stop()
        if self.autopilot is not None:
            self.autopilot.close()
        if self.receiver is not None:
            self.receiver.stop()
        if self._workdir is not None:
            self._daemon_log = self.daemon.log_text() if self.daemon is not None else ""
            shutil.rmtree(self._workdir, ignore_errors=True)
            self._workdir = None

    # -- during the run
    def feed(self, t_s: float, gyr_rad_s, acc_m_s2, mag) -> None:
        self.emulator.feed(t_s, gyr_rad_s, acc_m_s2, mag)

    def describe(self) -> str:
        return (f"emulated MTi at {self.sensor_rate_hz:g} Hz on a pty → acf-bridge run (pid {self.daemon.proc.pid}) "
                + (f"→ MAVLink to a simulated PX4 autopilot on udp 127.0.0.1:{self.autopilot.port}"
                   if self.autopilot is not None else f"→ MAVLink to udp 127.0.0.1:{self.receiver.port}"))

    def stop_daemon(self) -> None:
        """Kill the daemon (SIGKILL: a crash, no goodbye), for the fault tests."""
        log.warning("fault injection: stopping the daemon")
        self.daemon_stopped_at = time.monotonic()
        self._exit_code = self.daemon.stop(hard=True)

    def settle(self, quiet_s: float = 0.3, max_s: float = 5.0) -> None:
        """Let what is in flight arrive: until no ATTITUDE_QUATERNION came for ``quiet_s`` (at most ``max_s``),
        so that a daemon running behind delivers its backlog (and its latency shows)."""
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline:
            latest = self.receiver.latest()
            if latest is None or time.monotonic() - latest[0] >= quiet_s:
                return
            time.sleep(0.05)

    def write_log(self) -> WriteLog:
        return self.emulator.write_log()

    def received(self):
        return self.receiver.data

    def stream_start_s(self) -> float | None:
        """When the device last entered measurement after the driver configured it (monotonic), if it did."""
        start, configured = None, False
        for ev in self.emulator.events():
            if ev["kind"] == "configured":
                configured = True
            elif ev["kind"] == "measurement" and configured and start is None:
                start = ev["t_s"]
        return start

    def events(self) -> list[str]:
        """What happened, in words: the emulator's faults and the daemon's STATUSTEXTs, in time order."""
        t0 = self.receiver.data.first_recv_s or time.monotonic()
        rows = []
        for ev in self.emulator.events():
            kind = ev["kind"]
            if kind in ("dropped", "corrupted"):
                continue  # counted below, not listed one by one
            extra = ", ".join(f"{k}={v}" for k, v in ev.items() if k not in ("kind", "t_s"))
            rows.append((ev["t_s"], f"emulator: {kind}" + (f" ({extra})" if extra else "")))
        counts = {}
        for ev in self.emulator.events():
            if ev["kind"] in ("dropped", "corrupted"):
                counts[ev["kind"]] = counts.get(ev["kind"], 0) + 1
        for t_recv, _, text in self.receiver.data.statustexts:
            rows.append((t_recv, f"daemon: {text}"))
        if self.daemon_stopped_at is not None:
            rows.append((self.daemon_stopped_at, "harness: daemon killed (fault injection)"))
        rows.sort(key=lambda r: r[0])
        quiet = ("emulator: power_up", "emulator: measurement", "emulator: config", "emulator: finished")
        # what the daemon says after the recording ran out (its stall report) is the end, not a fault
        written = self.emulator.write_log().t_write_s  # the last frame written: the stream's end (replay or flight)
        ended = min([ev["t_s"] for ev in self.emulator.events() if ev["kind"] == "finished"]
                    + ([float(written[-1])] if len(written) else []), default=math.inf)
        out = [f"{t - t0:+7.2f} s  {text}" + (AFTER_END if t > ended else "")
               for t, text in rows if not text.startswith(quiet)]
        out += [f"emulator: {n} frames {kind}" for kind, n in counts.items()]
        return out


def run_replay(recording, *, speed: float = 2.0, rate_hz: float = 50.0, warmup_s: float = 2.0,
               faults=None, mounting: str | None = None, stop_daemon_at_s: float | None = None,
               thresholds: Thresholds | None = None, timeout_s: float | None = None) -> Comparison:
    """Play ``recording`` through the chain and compare what arrives with its reference.

    ``faults`` (``sitl.emulator.Faults``) break the device; ``mounting`` (a ``--mounting`` text) replaces the
    recording's in the daemon's command line; ``stop_daemon_at_s`` (recording time) kills the daemon."""
    from sitl.emulator import Faults

    faults = faults or Faults()
    with Chain(rate_hz=rate_hz, mounting=mounting or mounting_text(recording.q_body_from_sensor),
               recording=recording, speed=speed, faults=faults) as chain:
        t_start = time.monotonic()
        budget = timeout_s or (recording.duration_s / speed + 30.0 + faults.stall_s + faults.vanish_s)
        stop_at = None if stop_daemon_at_s is None else t_start + stop_daemon_at_s / speed
        while not chain.emulator.finished.wait(0.05):
            if stop_at is not None and time.monotonic() >= stop_at and chain.daemon.running:
                chain.stop_daemon()
            if time.monotonic() - t_start > budget:
                log.error("the replay did not finish within %.0f s: stopping it", budget)
                break
        chain.settle()
        events = chain.events()
        result = compare(recording, chain.write_log(), chain.received(), rate_hz=rate_hz, speed=speed,
                         warmup_s=warmup_s, thresholds=thresholds, stream_start_s=chain.stream_start_s())
        result.details["events"] = events
        result.details["chain"] = chain.describe()
    if chain._exit_code not in (None, 0) and chain.daemon_stopped_at is None:
        result.details["events"].append(f"daemon exited with code {chain._exit_code}")
        result.failures.append(f"the daemon exited with code {chain._exit_code}; its log ends:\n"
                               + "\n".join(chain._daemon_log.splitlines()[-10:]))
        result.passed = False
    return result


def run_closed_loop(config, faults=None, trajectory=None, mounting: str | None = None,
                    stop_daemon_at_s: float | None = None):
    """``sitl.harness.closed_loop`` flown on a chain started here (the sensor mounted z-up, as an MTi); with
    ``trajectory`` (``sitl.harness.closed_loop.reference_trajectory``) the vehicle flies it as its setpoint."""
    from estimators.rotations import MOUNTING_Z_UP
    from dataclasses import replace

    from sitl.emulator import Faults
    from sitl.harness.closed_loop import run_closed_loop as fly_closed_loop

    faults = faults or Faults()
    if stop_daemon_at_s is not None:
        config = replace(config, stop_daemon_at_s=stop_daemon_at_s)

    def chain_factory(cfg):
        return Chain(rate_hz=cfg.output_rate_hz, mounting=mounting or mounting_text(MOUNTING_Z_UP), recording=None,
                     speed=cfg.speed, faults=faults, emulator_rate_hz=cfg.imu_rate_hz, autopilot=True)

    return fly_closed_loop(config, chain_factory, trajectory=trajectory)
