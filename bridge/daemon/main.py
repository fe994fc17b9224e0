"""``acf-bridge run``: the daemon. MTi in, ACF attitude out as MAVLink, one thread, one ``poll``.

The loop waits on the serial port, every MAVLink endpoint and a signal wake-up pipe at once, with a
timeout to the next timer (HEARTBEAT 1 Hz, ACF_STATUS, reconnects, record sync, watchdog). When MTi bytes
arrive they are parsed, each sample goes through the estimator and, decimated to the output rate by the
device's own clock, out as ATTITUDE + ATTITUDE_QUATERNION on every link before the loop looks at anything
else: a sample's latency is its parse, one estimator step and two packs and sends.

Device life: the port vanishing (unplugged, EIO, HUP) is reported (log + STATUSTEXT), the port is retried
every ``RECONNECT_INTERVAL_S`` and the stream resumes with the estimator's state kept. The process ends
only on SIGTERM / SIGINT (exit 0) or a configuration error at start (exit 2).
"""
from __future__ import annotations

import errno
import logging
import math
import os
import select
import signal
import socket
import sys
import time

import numpy as np

from . import config as config_mod
from . import messages as M

log = logging.getLogger("bridge.daemon")

RECONNECT_INTERVAL_S = 1.0
STALE_AFTER_S = 1.0  # no sample for this long: the sensor is unhealthy (HEARTBEAT CRITICAL)
STREAM_REPORT_INTERVAL_S = 5.0  # garbage / NaN / gap reports at most this often
HEARTBEAT_INTERVAL_S = 1.0


def add_arguments(parser) -> None:
    config_mod.add_arguments(parser)


# --- logging for journald ---------------------------------------------------------------------------------
class _JournalFormatter(logging.Formatter):
    """``<N>name: message``: sd-daemon(3) priority prefixes, no timestamps (journald adds its own)."""

    _PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3, logging.CRITICAL: 2}

    def format(self, record: logging.LogRecord) -> str:
        prio = self._PRIORITY.get(record.levelno, 6)
        return f"<{prio}>{record.name}: {super().format(record)}"


def _setup_journal_logging() -> None:
    if not (os.environ.get("JOURNAL_STREAM") or os.environ.get("INVOCATION_ID")):
        return
    for handler in logging.getLogger().handlers:
        handler.setFormatter(_JournalFormatter("%(message)s"))


# --- the MTi ----------------------------------------------------------------------------------------------
class DeviceInput:
    """The MTi's serial port as a non-blocking byte source, with its parser and sample builder.

    Uses ``bridge.xsens``: ``FrameParser`` (resynchronising), ``mtdata2.decode`` and ``SampleBuilder``
    (time, gaps, mounting). ``read()`` returns (raw bytes, samples, events) where events are
    ``(severity, text)`` pairs for STATUSTEXT.
    """

    def __init__(self, port: str, baud: int, q_body_from_sensor, rate_hint_hz: float | None = None):
        from bridge.xsens import codec
        from bridge.xsens.samples import SampleBuilder

        self.port_name = port
        self.baud = baud
        self.parser = codec.FrameParser()
        self.builder = SampleBuilder(q_body_from_sensor=q_body_from_sensor, rate_hz=rate_hint_hz)
        self.serial = None
        self.fd: int | None = None
        self.connects = 0

    def open(self) -> None:
        """Open the port (raises OSError / serial.SerialException with the reason)."""
        import serial

        ser = serial.Serial()
        ser.port = self.port_name
        ser.baudrate = self.baud
        ser.timeout = 0
        ser.exclusive = True
        ser.open()
        self.serial = ser
        self.fd = ser.fileno()
        os.set_blocking(self.fd, False)
        self.parser.reset()
        self.connects += 1

    def close(self) -> None:
        if self.serial is not None:
            try:
                self.serial.close()
            except Exception:
                pass
        self.serial = None
        self.fd = None

    @property
    def is_open(self) -> bool:
        return self.fd is not None

    def read(self) -> tuple[bytes, list, list]:
        """Everything available now. Raises ``ConnectionError`` when the device is gone."""
        from bridge.xsens import messages as xm
        from bridge.xsens import mtdata2

        chunks = []
        while True:
            try:
                chunk = os.read(self.fd, 65536)
            except BlockingIOError:
                break
            except OSError as exc:
                raise ConnectionError(exc.strerror or str(exc)) from exc
            if not chunk:
                if chunks:
                    break
                raise ConnectionError("end of file (device closed)")
            chunks.append(chunk)
            if len(chunk) < 65536:
                break
        raw = b"".join(chunks)
        samples, events = [], []
        for frame in self.parser.feed(raw):
            if frame.mid == xm.MTDATA2:
                try:
                    packets = mtdata2.decode(frame.data)
                except Exception as exc:  # a malformed MTData2 passed the checksum: skip it, say so
                    events.append((M.MAV_SEVERITY_WARNING, f"MTi: undecodable MTData2 skipped ({exc})"))
                    continue
                s = self.builder.build(packets)
                if s is not None:
                    samples.append(s)
            elif frame.mid == xm.ERROR:
                code = frame.data[0] if frame.data else 0
                events.append((M.MAV_SEVERITY_ERROR, f"MTi {xm.error_text(code)}"))
            elif frame.mid == xm.WAKEUP:
                self.builder.forget_continuity()
                events.append((M.MAV_SEVERITY_WARNING, "MTi restarted (WakeUp)"))
        return raw, samples, events


# --- the daemon ---------------------------------------------------------------------------------------------
class Daemon:
    def __init__(self, cfg: config_mod.Config):
        import estimators
        import mavlink_defs
        from estimators.rotations import parse_mounting

        from .mavlink_io import Links
        from .params import ParamServer, StateFile
        from .sdnotify import Notifier
        from .signing import SigningPolicy, load_key

        self.cfg = cfg
        self.t0 = time.monotonic()
        self.dialect = mavlink_defs.load()
        self.estimator = estimators.make(cfg.estimator, **cfg.estimator_params)
        self.component_id = cfg.component_id_effective
        self.signing = SigningPolicy(load_key(cfg.signing_key_file) if cfg.signing_key_file else None)
        self.links = Links(cfg.outputs, self.dialect, cfg.system_id, self.component_id, baud=cfg.serial_baud,
                           signing=self.signing, on_report=self.report)
        self.params = ParamServer(self.estimator, cfg.estimator, StateFile(cfg.state_path), cfg.system_id,
                                  self.component_id, notify=self.report)
        self.params.restore()
        self._warm_up()
        self.device = DeviceInput(cfg.device_port, cfg.device_baud, parse_mounting(cfg.mounting))
        self.notifier = Notifier()
        self.recorder = None
        if cfg.record_dir:
            from .record import Recorder

            self.recorder = Recorder(cfg.record_dir, int(cfg.record_max_file_mb * (1 << 20)), cfg.record_max_files)
        self._stop_signal: int | None = None
        self._text_id = 0
        # device and stream state
        self.device_next_try_s = 0.0
        self.device_failures = 0
        self.device_ever_connected = False
        self.last_sample_s: float | None = None
        self.prev_t_s: float | None = None
        self.dt_nominal_s = 0.01
        self.phase = 1.0  # >= 1: the first sample goes out
        self.samples_received = 0
        self.samples_sent = 0
        self.bad_samples = 0
        self.nonfinite_outputs = 0
        self._reported = {"garbage": (0, 0), "bad": 0, "gap": (0, 0)}
        self._last_stream_report_s = 0.0
        self._rate_warned = False
        self._sensor_rate_hz: float | None = None
        self.next_heartbeat_s = 0.0
        self.next_status_s = 0.0
        self.next_watchdog_s = 0.0

    def _warm_up(self) -> None:
        """Compile the estimator's kernel now (numba), not on the first sample: then reset it."""
        t = time.monotonic()
        self.estimator.update(np.zeros(3), np.array([0.0, 0.0, -9.81]), np.full(3, np.nan), 0.01)
        self.estimator.reset()
        log.debug("estimator %s ready in %.2f s", self.cfg.estimator, time.monotonic() - t)

    # --- time & reports ---
    def time_boot_ms(self, now_s: float) -> int:
        return int((now_s - self.t0) * 1000.0)

    def report(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link (and the log line is the caller's)."""
        self._text_id = self._text_id % 65535 + 1
        for msg in M.statustexts(self.dialect, severity, text, self._text_id):
            self.links.send(msg)

    def _say(self, severity: int, text: str) -> None:
        level = {M.MAV_SEVERITY_CRITICAL: logging.CRITICAL, M.MAV_SEVERITY_ERROR: logging.ERROR,
                 M.MAV_SEVERITY_WARNING: logging.WARNING}.get(severity, logging.INFO)
        log.log(level, "%s", text)
        self.report(severity, text)

    # --- health ---
    def samples_flowing(self, now_s: float) -> bool:
        return self.last_sample_s is not None and now_s - self.last_sample_s < STALE_AFTER_S

    def system_status(self, now_s: float) -> int:
        if self.last_sample_s is None:
            return M.MAV_STATE_CRITICAL if self.device_failures and not self.device.is_open else M.MAV_STATE_BOOT
        if not self.device.is_open or not self.samples_flowing(now_s):
            return M.MAV_STATE_CRITICAL
        if not self.estimator.diagnostics().get("initialised", True):
            return M.MAV_STATE_STANDBY
        return M.MAV_STATE_ACTIVE

    # --- device ---
    def _try_open_device(self, now_s: float) -> None:
        self.device_next_try_s = now_s + RECONNECT_INTERVAL_S
        try:
            self.device.open()
        except Exception as exc:  # serial.SerialException, OSError: the port is absent or busy
            self.device_failures += 1
            reason = getattr(exc, "strerror", None) or str(exc)
            if self.device_failures == 1:
                fix = ""
                if isinstance(exc, PermissionError) or "ermission" in reason:
                    fix = " — add the service user to the dialout group"
                self._say(M.MAV_SEVERITY_ERROR, f"MTi {self.cfg.device_port}: {reason}{fix}; retrying every "
                                                f"{RECONNECT_INTERVAL_S:.0f} s")
                self.notifier.status(f"waiting for the MTi on {self.cfg.device_port}")
            elif self.device_failures % 30 == 0:
                log.warning("MTi %s still unavailable (%s)", self.cfg.device_port, reason)
            return
        self.device_failures = 0
        self.device_ever_connected = True
        self.prev_t_s = None
        self._say(M.MAV_SEVERITY_NOTICE, f"MTi connected on {self.cfg.device_port}")
        self.notifier.status(f"streaming from {self.cfg.device_port}")

    def _device_lost(self, now_s: float, reason: str) -> None:
        self.device.close()
        self.device_failures = 1
        self.device_next_try_s = now_s + RECONNECT_INTERVAL_S
        self._say(M.MAV_SEVERITY_ERROR, f"MTi lost on {self.cfg.device_port}: {reason}; reconnecting")
        self.notifier.status(f"MTi lost ({reason}), reconnecting")

    def _on_device_readable(self, now_s: float) -> None:
        try:
            raw, samples, events = self.device.read()
        except ConnectionError as exc:
            self._device_lost(now_s, str(exc))
            return
        if self.recorder is not None and raw:
            self.recorder.raw_bytes(raw)
        for sample in samples:
            self._on_sample(sample, now_s)
        for severity, text in events:
            self._say(severity, text)

    def _sample_dt(self, t_s: float) -> float:
        """The interval to integrate over: the device clock's step; 0 when unknown (first sample after a
        (re)connect, a device restart, an outage of a second or more) — the estimator then integrates
        nothing, rather than across time it did not see."""
        prev, self.prev_t_s = self.prev_t_s, t_s
        if prev is None or not math.isfinite(t_s):
            return 0.0
        dt = t_s - prev
        if not (0.0 < dt < 1.0):
            return 0.0
        # a slow average of the interval: the sensor rate, for the output-rate check
        self.dt_nominal_s += 0.02 * (dt - self.dt_nominal_s)
        return dt

    def _on_sample(self, s, now_s: float) -> None:
        self.samples_received += 1
        self.last_sample_s = now_s
        dt = self._sample_dt(s.t_s)
        if not (np.isfinite(s.gyr_rad_s).all() and np.isfinite(s.acc_m_s2).all()):
            self.bad_samples += 1
        att = self.estimator.update(s.gyr_rad_s, s.acc_m_s2, s.mag, dt)
        tb = self.time_boot_ms(now_s)
        if self.recorder is not None:
            self.recorder.estimate(s.t_s, tb, s.packet_counter, s.gap, att)
        self.phase += self.cfg.rate_hz * dt
        if self.phase < 1.0 - 1e-6:
            return
        self.phase = self.phase - 1.0 if self.phase < 2.0 else 0.0
        if not (np.isfinite(att.quat_wxyz).all() and np.isfinite(att.rates_rad_s).all()):
            self.nonfinite_outputs += 1
            return
        self.links.send(M.attitude_quaternion(self.dialect, tb, att))
        self.links.send(M.attitude(self.dialect, tb, att))
        self.samples_sent += 1

    def _stream_report(self, now_s: float) -> None:
        """Garbage, bad samples and gaps since the last report, at most every STREAM_REPORT_INTERVAL_S."""
        if now_s - self._last_stream_report_s < STREAM_REPORT_INTERVAL_S:
            return
        self._last_stream_report_s = now_s
        p, b = self.device.parser, self.device.builder
        garbage = (p.bytes_dropped, p.bad_checksums)
        g0 = self._reported["garbage"]
        if garbage != g0:
            self._say(M.MAV_SEVERITY_WARNING, f"MTi stream: {garbage[0] - g0[0]} bytes of garbage dropped, "
                                              f"{garbage[1] - g0[1]} bad checksums")
            self._reported["garbage"] = garbage
        if self.bad_samples != self._reported["bad"]:
            self._say(M.MAV_SEVERITY_WARNING, f"MTi: {self.bad_samples - self._reported['bad']} samples with "
                                              "NaN/inf gyr or acc (estimator skipped them)")
            self._reported["bad"] = self.bad_samples
        gaps = (b.gap_events, b.missing)
        g1 = self._reported["gap"]
        if gaps != g1:
            self._say(M.MAV_SEVERITY_WARNING, f"MTi: {gaps[1] - g1[1]} samples missing in {gaps[0] - g1[0]} gaps")
            self._reported["gap"] = gaps
        if not self._rate_warned and self.samples_received > 100:
            sensor_rate = 1.0 / self.dt_nominal_s
            self._sensor_rate_hz = sensor_rate
            if self.cfg.rate_hz > sensor_rate * 1.01:
                self._rate_warned = True
                self._say(M.MAV_SEVERITY_WARNING, f"output rate {self.cfg.rate_hz:g} Hz exceeds the sensor rate "
                                                  f"{sensor_rate:.0f} Hz: sending every sample")

    # --- MAVLink input ---
    def _on_link_readable(self, ep) -> None:
        for msg in ep.read_messages():
            self.params.handle(msg, self.dialect, reply=ep.send, broadcast=self.links.send)

    # --- timers ---
    def _timers(self, now_s: float) -> None:
        if now_s >= self.next_heartbeat_s:
            self.next_heartbeat_s = _next_tick(self.next_heartbeat_s, HEARTBEAT_INTERVAL_S, now_s)
            self.links.send(M.heartbeat(self.dialect, self.system_status(now_s), self.cfg.standalone))
        if self.cfg.status_rate_hz > 0 and now_s >= self.next_status_s:
            self.next_status_s = _next_tick(self.next_status_s, 1.0 / self.cfg.status_rate_hz, now_s)
            b = self.device.builder
            self.links.send(M.acf_status(self.dialect, self.time_boot_ms(now_s), self.estimator.diagnostics(),
                                         self.samples_received, b.missing, b.gap_events, self.signing.rejected))
        if not self.device.is_open and now_s >= self.device_next_try_s:
            self._try_open_device(now_s)
        self.links.open_due(now_s)
        if self.recorder is not None:
            self.recorder.tick(now_s)
        if self.device.is_open:
            self._stream_report(now_s)
        wd = self.notifier.watchdog_interval_s
        if wd and now_s >= self.next_watchdog_s:
            # Ping only while samples flow, or while the loop knowingly waits for an absent device
            # (a restart would not bring it back): a wedged loop or a silent open port gets restarted.
            if self.samples_flowing(now_s) or not self.device.is_open:
                self.notifier.watchdog()
            self.next_watchdog_s = now_s + wd / 3.0

    def _next_deadline(self) -> float:
        due = [self.next_heartbeat_s, self.t0 + 1e9]
        if self.cfg.status_rate_hz > 0:
            due.append(self.next_status_s)
        if not self.device.is_open:
            due.append(self.device_next_try_s)
        retry = self.links.next_retry_s()
        if retry is not None:
            due.append(retry)
        if self.recorder is not None:
            due.append(self.recorder.due_s())
        if self.notifier.watchdog_interval_s:
            due.append(self.next_watchdog_s)
        return min(due)

    # --- the loop ---
    def _on_signal(self, signum, frame) -> None:
        self._stop_signal = signum

    def run(self) -> int:
        wake_r, wake_w = socket.socketpair()
        wake_r.setblocking(False)
        wake_w.setblocking(False)
        old_wakeup = signal.set_wakeup_fd(wake_w.fileno(), warn_on_full_buffer=False)
        old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        now = time.monotonic()
        self.links.open_due(now)
        self._try_open_device(now)
        log.info("acf-bridge running: %s on %s at %d baud, estimator %s, output %g Hz to %s as %d/%d%s%s",
                 self.cfg.source, self.cfg.device_port, self.cfg.device_baud, self.cfg.estimator, self.cfg.rate_hz,
                 ", ".join(self.cfg.outputs), self.cfg.system_id, self.component_id,
                 " (standalone: generic autopilot)" if self.cfg.standalone else "",
                 ", signing on" if self.signing.enabled else "")
        self.notifier.ready(f"running; MTi on {self.cfg.device_port}")
        poller = select.poll()
        registered: dict[int, object] = {}
        IN = select.POLLIN | select.POLLPRI
        try:
            while self._stop_signal is None:
                wanted: dict[int, object] = {wake_r.fileno(): "wake"}
                if self.device.fd is not None:
                    wanted[self.device.fd] = "device"
                wanted.update(self.links.fds())
                if wanted.keys() != registered.keys() or any(wanted[k] is not registered[k] for k in wanted):
                    for fd in registered:
                        if fd not in wanted:
                            poller.unregister(fd)
                    for fd in wanted:
                        poller.register(fd, IN)
                    registered = wanted
                now = time.monotonic()
                timeout_ms = max(0, int(math.ceil((self._next_deadline() - now) * 1000.0)))
                try:
                    ready = poller.poll(min(timeout_ms, 500))
                except InterruptedError:
                    ready = []
                now = time.monotonic()
                # the sensor first: its latency is the product
                for fd, ev in ready:
                    if registered.get(fd) == "device":
                        if ev & (select.POLLIN | select.POLLPRI):
                            self._on_device_readable(now)
                        elif ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL):
                            self._device_lost(now, "hang-up" if ev & select.POLLHUP else "port error")
                        if self.device.is_open and ev & (select.POLLHUP | select.POLLERR) and not ev & select.POLLIN:
                            self._device_lost(now, "hang-up")
                for fd, ev in ready:
                    kind = registered.get(fd)
                    if kind == "wake":
                        try:
                            wake_r.recv(64)
                        except BlockingIOError:
                            pass
                    elif kind != "device" and kind is not None:
                        if ev & (select.POLLIN | select.POLLPRI | select.POLLERR | select.POLLHUP):
                            self._on_link_readable(kind)
                self._timers(now)
        finally:
            signame = signal.Signals(self._stop_signal).name if self._stop_signal else "exit"
            log.info("stopping (%s): %d samples received, %d sent, %d bad, %d gaps (%d missing), "
                     "%d unsigned commands ignored", signame, self.samples_received, self.samples_sent,
                     self.bad_samples, self.device.builder.gap_events, self.device.builder.missing,
                     self.signing.rejected)
            self.notifier.stopping()
            try:
                self.links.send(M.heartbeat(self.dialect, M.MAV_STATE_POWEROFF, self.cfg.standalone))
            except Exception:
                pass
            self.device.close()
            self.links.close()
            if self.recorder is not None:
                self.recorder.close()
            signal.set_wakeup_fd(old_wakeup)
            for s, h in old_handlers.items():
                signal.signal(s, h)
            wake_r.close()
            wake_w.close()
            self.notifier.close()
        return 0


def _next_tick(due_s: float, interval_s: float, now_s: float) -> float:
    """The next deadline of a periodic timer: on its grid, unless it fell behind (then from now)."""
    nxt = due_s + interval_s
    return nxt if nxt > now_s else now_s + interval_s


def run(args) -> int:
    _setup_journal_logging()
    try:
        cfg = config_mod.load(args)
    except config_mod.ConfigError as exc:
        log.error("configuration error: %s", exc)
        return 2
    try:
        daemon = Daemon(cfg)
    except config_mod.ConfigError as exc:
        log.error("configuration error: %s", exc)
        return 2
    except OSError as exc:
        log.error("cannot start: %s", exc)
        return 1
    return daemon.run()


def main(argv: list[str] | None = None) -> int:
    from bridge.cli import main as cli_main

    return cli_main(["run", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
