"""``acf-bridge run``: the daemon. MTi in, ACF attitude out as MAVLink, from one ``select`` loop.

Start-up: links open first, then the estimator's kernels compile (numba) while a helper thread sends
HEARTBEAT with MAV_STATE_BOOT once a second (however long the compile takes), then READY=1 and the loop.

The loop waits on the serial port, every MAVLink endpoint and a signal wake-up pipe at once, with a
timeout to the next timer (HEARTBEAT 1 Hz, ACF_STATUS, TIMESYNC requests, device session upkeep, link
retries, record sync, signing timestamps, watchdog). When MTi bytes arrive they are parsed, each sample goes
through the estimator and is decimated by ``telemetry`` (the monitoring pair and ODOMETRY at their rates);
one that goes out (or is recorded) is stamped with its own device time on the boot clock (``clock``), all
before the loop looks at anything else: a sample's latency is its parse, one estimator step and, when due,
the packs and sends. Between two samples that go out, the port is out of the wait (see
``PARK_LAG_S``): a wake-up costs more here than a sample's processing. The only other thread is
``MtiSession``'s, while it (re)connects to the device (wake-up, configuration, baud search). The garbage
collector is kept out of the sample path (frozen after start, young generation collected by a 1 s timer).

The loop knows no wire format: incoming messages are routed by type to the microservice modules
(``parameters``, ``commands``, ``timesync``, ``status``), outgoing ones are built there.

Device life: the port vanishing (unplugged, EIO, HUP) is reported (log + STATUSTEXT), the port is retried
by ``bridge.xsens.session.MtiSession`` with its backoff, and the stream resumes with the estimator's state
kept (no integration across the outage: the first interval after it is 0). The process ends only on
SIGTERM / SIGINT (exit 0) or a configuration error at start (exit 2).

Watchdog (``WatchdogSec=``): WATCHDOG=1 goes out while samples flow, and while the device is absent and
being retried (a restart would not bring it back, and the device vanishing must not end the process). An
open port gone silent stops the pings until the session gives up on it and reconnects (after 5 s, well within
the unit's WatchdogSec=10); a wedged loop stops them for good, and systemd restarts the service.
"""
from __future__ import annotations

import gc
import logging
import math
import os
import select
import signal
import sys
import time

import numpy as np

from bridge.stop_signals import StopSignals
from . import config as config_mod
from . import status as S

log = logging.getLogger("bridge.daemon")

STALE_AFTER_S = 1.0  # no sample for this long: the sensor is unhealthy (HEARTBEAT CRITICAL)
STREAM_REPORT_INTERVAL_S = 5.0  # garbage / NaN / gap reports at most this often
HEARTBEAT_INTERVAL_S = 1.0
GC_INTERVAL_S = 1.0  # the young generation is collected here, between samples, not at random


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


# --- the MTi: bridge.xsens.session.MtiSession (wake-up, configuration, reconnects, events) --------------------
_AGGREGATED_EVENTS = ("gap", "corrupt")  # frequent under a bad line: summarised, not one STATUSTEXT each
DEVICE_POLL_INTERVAL_S = 0.2  # poll the session this often even without bytes (reconnects, stall checks)
CONNECTING_POLL_INTERVAL_S = 0.002  # ... and this often while it connects in its thread


# --- fewer wake-ups (issue 12 item 6) ------------------------------------------------------------------------
# A wake-up costs more CPU than a sample's processing (a nested VM here: the Python that runs after a wake runs
# cold, 5–8 times its warm cost): waking per frame alone costs 4–5 % of a core at 400 Hz. Only the samples that
# are sent must be read at once, so after each read the port leaves the wait until just after the next sent
# sample's earliest arrival (``clock.arrival_s``: its device time on the fitted line, the least delay seen),
# and that one read takes the backlog and the sample to send together: one wake-up per output. The lag after
# the line tracks a high percentile of what the wake-up and the sample's own delay add to it (a stochastic
# approximation: a wake that missed the sample moves it later by PARK_LAG_MISS_S, one that found it earlier by
# PARK_LAG_HIT_S, so that about one wake in PARK_LAG_MISS_S / PARK_LAG_HIT_S + 1 misses); a timer wakes this
# process 0.1–0.2 ms after its deadline here, so the lag settles below zero. A missed sample is waited for per
# frame (a second wake-up). Whenever the prediction cannot be trusted (the clock's first quarter second, no
# device clock, an event in the last read: a gap, a reconnect, garbage) it reads per frame. MAVLink input and
# timers stay in the wait.
PARK_LAG_S = 0.0  # s after the fitted arrival of the sample to send, at the start ...
PARK_LAG_MISS_S, PARK_LAG_HIT_S = 3e-5, 1e-5  # ... moved later by the first after a miss, earlier by the second
# (one wake in four misses: 400 Hz, loaded machine, 15 s runs, A/B: 3.0–3.2 % of a core and p50 0.34–0.44 ms; one in
# eleven (5e-5, 5e-6): 2.7–3.1 % and p50 0.53–0.78 ms, the latency then waits on the source's jitter) ...
PARK_LAG_MIN_S, PARK_LAG_MAX_S = -5e-4, 5e-4  # ... within these
PARK_LAG_MAX_PERIODS = 0.5  # and never further than this many sample periods from the line
PARK_MIN_SAMPLES = 2  # park when the sample to send is this many samples ahead or more: the frames up to it
# would each wake the loop, the park's one read takes them all
PARK_ONE_READ_MAX = 16  # ... up to this many. A longer backlog (2 kHz in: 40 samples an output) is read shortly
# before the sample to send arrives, which then has a read of its own (a per-frame wait): the backlog's processing
# stays out of its latency. That wake comes PARK_MARGIN_PERIODS (plus the backlog's processing) before the sample's
# fitted arrival, more (doubling up to PARK_MARGIN_MAX_PERIODS) after a wake that found it already there.
PARK_MARGIN_PERIODS = 0.5
PARK_MARGIN_MAX_PERIODS = 4.0
PARK_MARGIN_DECAY = 0.95  # (back towards PARK_MARGIN_PERIODS by this factor per wake in time)
PROCESSING_S_PER_SAMPLE = 30e-6  # the backlog's processing per sample, until measured
PARKED_BYTES_MAX = 3072  # what may queue on the port meanwhile: within the tty line discipline's 4 kB buffer
PARKED_FRAME_BYTES = 256  # a frame's size to assume for that when the session does not know it
PARK_MAX_S = 0.25  # never longer than this (a low output rate): stall checks and HUP stay timely
TIMER_QUIET_S = 0.002  # timers due this close before a sent sample's wake-up wait until it is out ...
TIMER_DEFER_MAX_S = 0.05  # ... by at most this much (their work, a HEARTBEAT's packing, is the latency tail)
BATCH_MIN_SAMPLES = 4  # a read of this many samples in a row goes through the estimator in one call per stretch
SLOW_OUTPUT_S = 1.5e-3  # at DEBUG, an output sent this long after its sample's stamp is logged with its wake's story


# --- the daemon ---------------------------------------------------------------------------------------------
class Daemon:
    def __init__(self, cfg: config_mod.Config, release_compiler_memory: bool = False):
        import estimators
        from bridge.xsens.session import MtiSession
        from estimators.rotations import parse_mounting

        from .clock import SampleClock
        from .commands import CommandServer
        from .mavlink_io import Links
        from .parameters import ParamServer, StateFile
        from .sdnotify import Notifier
        from .lean import lean_pymavlink
        from .signing import SigningPolicy, TimestampStore, load_key
        from .telemetry import Telemetry
        from .timesync import TimeSync
        from .warmup import dialect_bytecode

        self.cfg = cfg
        # the process is the daemon's alone (``run``): LLVM's pages are released once the kernels are loaded
        # (lean.py); not for a daemon built inside another program (tests), which may compile more kernels
        self.release_compiler_memory = release_compiler_memory
        self.t0 = time.monotonic()
        self.notifier = Notifier()
        # sd_notify hook (issue 12): a first start generates the dialect and compiles the kernels for tens of
        # seconds; EXTEND_TIMEOUT_USEC keeps systemd's start timeout away meanwhile
        with self.notifier.extending("generating the MAVLink dialect (first start after an install)"):
            self.dialect = d = dialect_bytecode()
        lean_pymavlink(self.dialect)  # memory hook (issue 12, bridge/daemon/lean.py): before mavutil's first import
        self.estimator = estimators.make(cfg.estimator, **cfg.estimator_params)
        self.component_id = cfg.component_id_effective
        self.vehicle = (cfg.system_id, self.component_id)
        protected = frozenset({d.MAVLINK_MSG_ID_PARAM_SET, d.MAVLINK_MSG_ID_COMMAND_LONG, d.MAVLINK_MSG_ID_COMMAND_INT})
        self.signing = SigningPolicy(load_key(cfg.signing_key_file) if cfg.signing_key_file else None,
                                     TimestampStore(cfg.signing_state_path), protected)
        self.links = Links(cfg.outputs, d, cfg.system_id, self.component_id, baud=cfg.serial_baud,
                           signing=self.signing, on_report=self.report, allow_peers=cfg.allow_peers)
        self.health = S.Health(d, STALE_AFTER_S)
        self.autopilot = S.AutopilotWatch(d, cfg.system_id, self.component_id)
        self.clock = SampleClock()
        self.timesync = TimeSync(d, self.boot_ns)
        self.telemetry = Telemetry(d, self.links, system_id=cfg.system_id, component_id=self.component_id,
                                   monitor_system_id=cfg.monitor_system_id, standalone=cfg.standalone,
                                   attitude_rate_hz=cfg.rate_hz, odometry_rate_hz=cfg.odometry_rate_hz,
                                   odometry=cfg.odometry, odometry_frame=cfg.odometry_frame,
                                   max_rate_hz=cfg.device_rate_hz, mavlink_us=self.mavlink_us,
                                   time_base_epoch=lambda: self.timesync.time_base_epoch)
        self.params = ParamServer(d, self.estimator, cfg.estimator, StateFile(cfg.state_path), cfg.system_id,
                                  self.component_id, notify=self.report)
        self.params.restore()
        self.commands = CommandServer(d, cfg.system_id, self.component_id, reset=self.reset_estimator,
                                      interval_us=self.interval_us, set_interval=self.telemetry.set_interval,
                                      notify=self.report)
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": self._on_param, "PARAM_REQUEST_READ": self._on_param, "PARAM_SET": self._on_param,
            "COMMAND_LONG": self._on_command, "COMMAND_INT": self._on_command,
        }
        self.recorder = None
        if cfg.record_dir:
            from .record import Recorder

            self.recorder = Recorder(cfg.record_dir, int(cfg.record_max_file_mb * (1 << 20)), cfg.record_max_files)
            self.links.tap_into(self.recorder.mavlink_sent)
        from bridge.xsens.samples import ImuSample

        self._sample_type = ImuSample
        from estimators.base import Attitude

        self._attitude_type = Attitude
        self.session = MtiSession(cfg.device_port, cfg.device_baud, cfg.device_rate_hz,
                                  q_body_from_sensor=parse_mounting(cfg.mounting), configure=cfg.device_configure,
                                  raw_sink=self.recorder.raw_bytes if self.recorder is not None else None)
        # the compiled per-read path (issue 12 item 6: bridge.xsens.fastread, fastpath): a read's common-case
        # samples as arrays; off with a recorder (it writes every estimate, one by one)
        self._block = self._plan = None
        if self.recorder is None:
            from bridge.xsens.fastread import SampleBlock

            from .fastpath import OUT_EULER, OUT_QUAT, OUT_RATES, Plan

            self._block = SampleBlock()
            self._plan = Plan(len(self._block.t_s))
            self._row = (OUT_QUAT, OUT_EULER, OUT_RATES)
        self._text_id = 0
        # stream state
        self.ever_connected = False
        self.last_sample_s: float | None = None
        self.prev_t_s: float | None = None
        self.dt_nominal_s = 1.0 / cfg.device_rate_hz
        self.samples_received = 0
        self.bad_samples = 0
        self.estimator_errors = 0
        self._pending_summary: dict[str, list] = {k: [0, 0, ""] for k in (*_AGGREGATED_EVENTS, "bad", "estimator")}
        self._last_summary_s: dict[str, float] = {}
        self.next_heartbeat_s = 0.0
        self.next_status_s = 0.0
        self.next_watchdog_s = 0.0
        self.next_device_poll_s = 0.0
        self.next_timer_s = 0.0  # the earliest of the deadlines above
        self.next_gc_s = 0.0
        # the port's place in the wait (see PARK_LAG_S)
        self.wakeups = 0  # the loop's returns from its wait
        self.device_wake_s: float | None = None  # monotonic: the port is out of the wait until then; None: per frame
        self.quiet_from_s = math.inf  # monotonic: from here timers wait until the next sent sample is out
        self.park_lag_s = PARK_LAG_S
        self.park_margin_periods = PARK_MARGIN_PERIODS
        self.processing_s_per_sample = PROCESSING_S_PER_SAMPLE
        self.parked_late = 0  # long backlogs' early wakes that found the sample to send already there
        self._park_samples = 1
        self.parked_wakes = 0  # wake-ups to read a backlog
        self.parked_early = 0  # ... that came before the sample to send (it was then waited for per frame)
        self._woke_parked = False
        # the wake's story, for the slow-output log (at DEBUG only: see _trace_output)
        self._trace = log.isEnabledFor(logging.DEBUG)
        self._wake_s = self._wake_deadline_s = 0.0
        self._wake_samples = 0

    @property
    def samples_sent(self) -> int:
        return self.telemetry.sent

    # --- start-up: the kernels compile while HEARTBEAT says BOOT ---
    def compile_kernels(self) -> None:
        """Compile the estimator's kernel now (numba), not on the first sample, then reset it; HEARTBEAT
        MAV_STATE_BOOT goes out once a second from a helper thread meanwhile, however long it takes (the
        thread ends with the compile: none is left behind), and systemd's start timeout is extended."""
        import threading

        from .warmup import compile_daemon_kernels, compile_in_child, is_warm, mark_warm

        done = threading.Event()
        last_beat = [time.monotonic()]

        def booting() -> None:
            while not done.is_set():
                last_beat[0] = time.monotonic()
                self.links.send(S.heartbeat(self.dialect, self.dialect.MAV_STATE_BOOT, self.cfg.standalone))
                done.wait(HEARTBEAT_INTERVAL_S)

        beat = threading.Thread(target=booting, name="boot-heartbeat", daemon=True)
        beat.start()
        # a cold start (no warm-up for these sources, e.g. just after an upgrade) compiles in a child, so that
        # LLVM's compile heap is not this process's to keep (warmup.py); a daemon inside a test compiles in-process
        cold = self.release_compiler_memory and not is_warm(self.cfg.estimator)
        what = ("compiling the estimator kernels in a child process (first start after an install or upgrade)"
                if cold else "loading the estimator kernels")
        try:
            with self.notifier.extending(what):
                if cold:
                    compile_in_child(self.cfg.estimator, self.cfg.estimator_params)  # else: compiled below
                took_s = compile_daemon_kernels(self.estimator, per_read=self._block is not None)
        finally:
            done.set()
            beat.join()
        if cold:
            mark_warm(self.cfg.estimator)  # (the child did, unless it failed and the daemon compiled them itself)
        if self.release_compiler_memory:
            from .lean import release_compiler_pages

            release_compiler_pages()  # memory (issue 12, lean.py): LLVM is not needed once the kernels are loaded
        now = time.monotonic()
        self.health.kernels_ready_s = now
        # the same 1 Hz grid, and due at once if the compile outlasted the boot beat's second: the helper thread
        # may have missed its last beat (it waits for the GIL that loading a kernel holds, then sees ``done``),
        # and a next beat a second from now would leave a 2 s gap (seen in CI: 7 beats in 8 s)
        self.next_heartbeat_s = last_beat[0] + HEARTBEAT_INTERVAL_S
        log.debug("estimator %s ready in %.2f s", self.cfg.estimator, took_s)

    # --- time & reports ---
    def time_boot_ms(self, now_s: float) -> int:
        return int((now_s - self.t0) * 1000.0)

    def boot_ns(self) -> int:
        return int((time.monotonic() - self.t0) * 1e9)

    def mavlink_us(self, stamp_s: float) -> int:
        """A boot-clock stamp on the bridge's MAVLink clock (the autopilot's once TIMESYNC converged), µs."""
        return self.timesync.to_mavlink_ns(int(stamp_s * 1e9)) // 1000

    def report(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link (the log line is the caller's)."""
        self._text_id = self._text_id % 65535 + 1
        for msg in S.statustexts(self.dialect, severity, text, self._text_id):
            self.links.send(msg)

    def _say(self, severity: int, text: str) -> None:
        d = self.dialect
        level = {d.MAV_SEVERITY_CRITICAL: logging.CRITICAL, d.MAV_SEVERITY_ERROR: logging.ERROR,
                 d.MAV_SEVERITY_WARNING: logging.WARNING}.get(severity, logging.INFO)
        log.log(level, "%s", text)
        self.report(severity, text)

    # --- health ---
    def samples_flowing(self, now_s: float) -> bool:
        return self.last_sample_s is not None and now_s - self.last_sample_s < STALE_AFTER_S

    def system_status(self, now_s: float) -> int:
        """HEARTBEAT system_status from the kernels, the port and the samples (``status.Health``)."""
        initialised = bool(self.estimator.diagnostics().get("initialised", True))
        return self.health.state(now_s, self.session.is_open, self.ever_connected, self.last_sample_s, initialised)

    def reset_estimator(self) -> None:
        self.estimator.reset()
        self.telemetry.daemon_resets += 1

    def interval_us(self, msg_id: int) -> int | None:
        d = self.dialect
        if msg_id == d.MAVLINK_MSG_ID_HEARTBEAT:
            return int(HEARTBEAT_INTERVAL_S * 1e6)
        if msg_id == d.MAVLINK_MSG_ID_ACF_STATUS:
            return int(1e6 / self.cfg.status_rate_hz) if self.cfg.status_rate_hz > 0 else -1
        return self.telemetry.interval_us(msg_id)

    # --- the device ---
    def _poll_device(self, now_s: float, readable: bool = False) -> None:
        """``readable``: the loop's poll reported input on the port (the session then reads without a select)."""
        ImuSample = self._sample_type
        outputs_before = self.telemetry.sent + self.telemetry.odometry_sent
        samples_before = self.samples_received
        block = self._block
        items = self.session.poll(0.0, readable, block)
        n_block = block.n if block is not None else 0
        if items or n_block:  # the time after the read (``session.read_s``): this poll's samples had all come by then
            now_s = max(now_s, self.session.read_s)
        # while the session connects (in its own thread) look often: the first samples wait for it
        self.next_device_poll_s = now_s + (CONNECTING_POLL_INTERVAL_S if self.session.connecting
                                           else DEVICE_POLL_INTERVAL_S)
        if self.next_device_poll_s < self.next_timer_s:
            self.next_timer_s = self.next_device_poll_s
        self._wake_samples = n_block + len(items)
        # the read's newest sample fixes the clock mapping for all of them (observed before the first is used,
        # after the events before it: "connected" restarts the clock)
        newest = next((x for x in reversed(items) if isinstance(x, ImuSample)), None) if items else None
        observed = False
        if n_block:  # the block's samples come first (fastread), then the items
            observed = True  # (by the block's plan, one compiled call, before its stamps)
            self._on_block(block, now_s, float(block.t_s[n_block - 1]) if newest is None else newest.t_s)
        run: list = []  # consecutive samples: through the estimator together (_on_samples)
        for item in items:
            if isinstance(item, ImuSample):
                if not observed:
                    observed = True
                    self.clock.observe(newest.t_s, now_s - self.t0)
                run.append(item)
            else:
                if run:
                    self._on_samples(run, now_s)
                    run = []
                self._on_event(item, now_s)
        if run:
            self._on_samples(run, now_s)
        self._plan_device_wake(now_s, len(items) + n_block != self.samples_received - samples_before,
                               self.telemetry.sent + self.telemetry.odometry_sent != outputs_before,
                               self.samples_received - samples_before)

    def _plan_device_wake(self, read_s: float, events: bool, sent: bool, samples: int) -> None:
        """After a read at ``read_s`` (``samples`` read, an output ``sent`` or not, ``events`` among them): leave
        the port out of the wait until just after the next sample to send can arrive (``device_wake_s``), or read
        per frame (None) when that time cannot be trusted."""
        woke_parked, self._woke_parked = self._woke_parked, False
        if woke_parked:
            self.parked_wakes += 1
            if not self._park_samples:
                pass  # a wake the port's buffer or PARK_MAX_S brought forward: it says nothing about the lag
            elif self._park_samples < 0:  # a long backlog's early wake (PARK_ONE_READ_MAX)
                if sent:  # the sample to send was there before the loop woke: its latency grew; wake earlier
                    self.parked_late += 1
                    self.park_margin_periods = min(PARK_MARGIN_MAX_PERIODS, 2.0 * self.park_margin_periods)
                else:
                    self.park_margin_periods = max(PARK_MARGIN_PERIODS, PARK_MARGIN_DECAY * self.park_margin_periods)
                if samples > 1:  # what a backlog costs to process, so that it is done before the sample arrives
                    # (a read preempted by another process counts at most twice the estimate)
                    took = min((time.monotonic() - read_s) / samples, 2.0 * self.processing_s_per_sample)
                    self.processing_s_per_sample += 0.1 * (took - self.processing_s_per_sample)
            elif samples >= self._park_samples:  # it was there: one wake up to it; try a shorter lag (less latency)
                self.park_lag_s = max(PARK_LAG_MIN_S, self.park_lag_s - PARK_LAG_HIT_S)
            else:  # not yet: the loop waits for it per frame; wake later next time
                self.parked_early += 1
                self.park_lag_s = min(PARK_LAG_MAX_S, self.park_lag_s + PARK_LAG_MISS_S)
        self.device_wake_s = None
        self.quiet_from_s = math.inf
        t_last = self.prev_t_s
        if events or t_last is None or not self.session.is_open:
            return
        dt = self.dt_nominal_s
        ahead = self.telemetry.samples_to_next_output(dt)
        arrival = self.clock.arrival_s(t_last + ahead * dt)
        if arrival is None or not math.isfinite(arrival):
            return
        period_s = self.clock.rate * dt
        early = ahead > PARK_ONE_READ_MAX
        if early:  # the backlog first, then the sample to send by a read of its own
            backlog_s = (ahead - 1) * self.processing_s_per_sample
            lag_s = -period_s * self.park_margin_periods - backlog_s
        else:  # the backlog and the sample to send in one read
            lag_s = max(-PARK_LAG_MAX_PERIODS * period_s, min(self.park_lag_s, PARK_LAG_MAX_PERIODS * period_s))
        wake = self.t0 + arrival + lag_s
        self.quiet_from_s = wake - TIMER_QUIET_S
        frame_bytes = self.session.frame_bytes or PARKED_FRAME_BYTES
        # never later than the samples' own spacing from now puts it (a read is never early: the sample to
        # send arrives by then unless the stream stalls), whatever the line says (a fit through a loaded
        # machine's late reads), nor than the port's buffer allows
        wake = min(wake, read_s + ahead * period_s + lag_s)
        capped = read_s + min(PARK_MAX_S, PARKED_BYTES_MAX / frame_bytes * period_s)
        if ahead >= PARK_MIN_SAMPLES and wake > read_s:
            self.device_wake_s = min(wake, capped)
            # the samples the parked read should find (-1: a long backlog's early wake)
            self._park_samples = 0 if wake > capped else -1 if early else ahead

    def _on_event(self, ev, now_s: float) -> None:
        d = self.dialect
        severity = {"info": d.MAV_SEVERITY_NOTICE, "warning": d.MAV_SEVERITY_WARNING,
                    "error": d.MAV_SEVERITY_ERROR}.get(ev.severity, d.MAV_SEVERITY_INFO)
        if ev.kind in _AGGREGATED_EVENTS:
            self._aggregate(ev.kind, severity, ev.message, int(ev.data.get("missing", ev.data.get("bytes", 1))))
            return
        if ev.kind == "connected":
            self.ever_connected = True
            self.prev_t_s = None  # do not integrate across the outage
            self.clock.restart()  # the device clock may have restarted
            self.notifier.status(f"streaming from {self.cfg.device_port}")
        elif ev.kind == "lost":
            self.notifier.status("MTi lost, reconnecting")
        self._say(severity, ev.message)

    def _aggregate(self, kind: str, severity: int, message: str, amount: int, now_s: float | None = None) -> None:
        """Say the first of a kind at once, then at most one summary per STREAM_REPORT_INTERVAL_S."""
        now_s = time.monotonic() if now_s is None else now_s
        pending = self._pending_summary[kind]
        pending[0] += 1
        pending[1] += amount
        pending[2] = message
        if now_s - self._last_summary_s.get(kind, -1e9) >= STREAM_REPORT_INTERVAL_S:
            self._flush_summary(kind, severity, now_s)

    def _flush_summary(self, kind: str, severity: int, now_s: float) -> None:
        count, amount, message = self._pending_summary[kind]
        if not count:
            return
        self._last_summary_s[kind] = now_s
        self._pending_summary[kind] = [0, 0, ""]
        if count == 1:
            self._say(severity, message)
        elif kind == "gap":
            self._say(severity, f"MTi: {amount} samples lost in {count} gaps")
        elif kind == "corrupt":
            self._say(severity, f"MTi stream: {amount} bytes of garbage dropped ({count} times)")
        elif kind == "estimator":
            self._say(severity, f"estimator failed on {count} samples (see the log)")
        else:
            self._say(severity, f"MTi: {count} samples with NaN/inf gyro or accelerometer values")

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
        self.dt_nominal_s += 0.02 * (dt - self.dt_nominal_s)
        return dt

    def _on_samples(self, samples: list, now_s: float) -> None:
        """``_on_sample`` for each of consecutive samples of one read: a backlog goes through the estimator in
        one ``batch`` call per stretch that ends at a sample that goes out (its diagnostics are then that
        sample's), which costs a few µs per sample instead of an ``update`` call's ~12 µs here. The same
        estimates (``Estimator.batch`` is N ``update`` calls); a failing batch skips its stretch, reported."""
        if len(samples) < BATCH_MIN_SAMPLES or self.recorder is not None:
            for s in samples:  # (the recorder writes every estimate: one by one)
                self._on_sample(s, now_s)
            return
        telemetry = self.telemetry
        start, dts = 0, []
        for k, s in enumerate(samples):
            dt = self._sample_dt(s.t_s)
            gyr, acc = s.gyr_rad_s, s.acc_m_s2
            if not math.isfinite(gyr[0] + gyr[1] + gyr[2] + acc[0] + acc[1] + acc[2]):  # as in _on_sample
                self._report_bad(s, now_s)
            dts.append(dt)
            monitor, odom = telemetry.due(dt if s.t_s == s.t_s else self.dt_nominal_s)
            if monitor or odom or k == len(samples) - 1:
                att = self._estimate(samples[start:k + 1], dts, now_s)
                start, dts = k + 1, []
                if att is not None and (monitor or odom):
                    stamp_s = self.clock.stamp(s.t_s, now_s - self.t0)
                    telemetry.send(stamp_s, monitor, odom, att, self.estimator.diagnostics, s.mag[0] == s.mag[0])
                    if self._trace:
                        self._trace_output(stamp_s, s.t_s, k + 1)
        self.samples_received += len(samples)
        self.last_sample_s = now_s

    def _estimate(self, samples: list, dts: list, now_s: float):
        """The estimator over ``samples`` in one call: the attitude after the last, None if it failed. A short
        stretch (every sample going out, or nearly) goes sample by sample: a batch call costs more there."""
        if len(samples) < BATCH_MIN_SAMPLES:
            att = None
            for s, dt in zip(samples, dts):
                att = self._update(s, dt, now_s)
            return att
        return self._batch(np.array([s.gyr_rad_s for s in samples]), np.array([s.acc_m_s2 for s in samples]),
                           np.array([s.mag for s in samples]), np.array(dts), now_s,
                           (samples[0].packet_counter, samples[-1].packet_counter))

    def _batch(self, gyr, acc, mag, dts, now_s: float, counters):
        """``Estimator.batch`` over (N, 3) arrays: the attitude after the last sample, None if it failed.
        ``counters``: the samples' packet counters (the first and the last are named if it fails)."""
        try:
            out = self.estimator.batch(gyr, acc, mag, dts)
        except Exception as exc:  # an estimator bug must not take the bridge down: skip them, say so
            self._estimator_failed(exc, len(dts), now_s, counters)
            return None
        return self._attitude_type(out.quat_wxyz[-1], out.euler_rpy_rad[-1], out.rates_rad_s[-1])

    def _estimator_failed(self, exc: Exception, n: int, now_s: float, counters) -> None:
        """The estimator raised on ``n`` samples: they are skipped, counted and reported (the first traceback once)."""
        self.estimator_errors += n
        self._aggregate("estimator", self.dialect.MAV_SEVERITY_ERROR, f"estimator failed on a sample: {exc!r}", n,
                        now_s)
        if self.estimator_errors == n:
            if n == 1:
                log.exception("estimator %s failed on sample %s", self.cfg.estimator, counters[0])
            else:
                log.exception("estimator %s failed on %d samples (counters %s..%s)", self.cfg.estimator, n,
                              counters[0], counters[-1])

    def _on_block(self, block, now_s: float, observe_t_s: float) -> None:
        """``_on_samples`` for a block of samples (``fastread.SampleBlock``, all finite and plausible): the
        intervals, the samples that go out and their stamps by one compiled call (``fastpath``; the clock first
        observes ``observe_t_s``, the read's newest sample, unless NaN), the estimator over each stretch that
        ends at one of them in one ``batch``, then its messages."""
        n = block.n
        plan = self._plan
        telemetry = self.telemetry
        att_stream, odom_stream = telemetry.attitude, telemetry.odometry_stream
        m, prev_t_s, self.dt_nominal_s, att_stream.phase, odom_stream.phase = plan.run(
            block.t_s, n, math.nan if self.prev_t_s is None else self.prev_t_s, self.dt_nominal_s, att_stream.phase,
            att_stream.rate_hz, odom_stream.phase, odom_stream.rate_hz, telemetry.odometry_on, self.clock,
            observe_t_s, now_s - self.t0)
        self.prev_t_s = prev_t_s
        t_s, gyr, acc, mag, counter = block.t_s, block.gyr_rad_s, block.acc_m_s2, block.mag, block.counter
        dts = plan.dts
        sent, stamps = plan.sent, plan.stamps
        est = self.estimator
        out = plan.out
        q_at, e_at, r_at = self._row
        start = 0
        for j in range(m + 1):
            end = int(sent[j, 0]) + 1 if j < m else n
            if end <= start:
                continue
            # the estimator's batch kernel (``Estimator.batch`` without its checks and copies: the block's arrays are
            # float64, C-contiguous, (N, 3)), its rows into ``out`` from the first
            try:
                est._batch(est._state, est._coeffs, gyr[start:end], acc[start:end], mag[start:end], dts[start:end],
                           out)
            except Exception as exc:
                self._estimator_failed(exc, end - start, now_s, counter[start:end])
                start = end
                continue
            if j < m:
                kind = int(sent[j, 1])
                i = end - 1
                row = out[end - 1 - start].tolist()
                stamp_s = float(stamps[j])  # (taken by the plan: also for a stretch whose estimator failed above)
                telemetry.send_values(stamp_s, bool(kind & 1), bool(kind & 2), row[q_at], row[e_at], row[r_at],
                                      est.diagnostics, bool(mag[i, 0] == mag[i, 0]))
                if self._trace:
                    self._trace_output(stamp_s, float(t_s[i]), i + 1)
            start = end
        self.samples_received += n
        self.last_sample_s = now_s

    def _update(self, s, dt: float, now_s: float):
        """One sample through the estimator's ``update``: the attitude, None if the estimator failed."""
        try:
            return self.estimator.update(s.gyr_rad_s, s.acc_m_s2, s.mag, dt)
        except Exception as exc:  # an estimator bug must not take the bridge down: skip the sample, say so
            self._estimator_failed(exc, 1, now_s, (s.packet_counter,))
            return None

    def _report_bad(self, s, now_s: float) -> None:
        # the estimator skips what it cannot use (its contract); the operator hears about it
        self.bad_samples += 1
        self._aggregate("bad", self.dialect.MAV_SEVERITY_WARNING,
                        f"MTi: a sample with NaN/inf gyro or accelerometer values (counter "
                        f"{s.packet_counter}): the estimator skipped it", 1, now_s)

    def _on_sample(self, s, now_s: float) -> None:
        self.samples_received += 1
        self.last_sample_s = now_s
        dt = self._sample_dt(s.t_s)
        gyr, acc, mag = s.gyr_rad_s, s.acc_m_s2, s.mag
        # NaN and ±inf propagate through the sum (inf − inf is NaN), and float32 values from the wire cannot
        # overflow it in float64 (6 · 3.4e38 < 1.8e308)
        if not math.isfinite(gyr[0] + gyr[1] + gyr[2] + acc[0] + acc[1] + acc[2]):
            self._report_bad(s, now_s)
        att = self._update(s, dt, now_s)
        if att is None:
            return
        # decimation by the device clock (a device without a clock: count samples at the nominal rate)
        telemetry = self.telemetry
        monitor, odom = telemetry.due(dt if s.t_s == s.t_s else self.dt_nominal_s)
        recorder = self.recorder
        if recorder is None and not (monitor or odom):
            return  # (most samples: no stamp needed)
        # the sample's own time on the boot clock: its device time, not when its bytes were read
        stamp_s = self.clock.stamp(s.t_s, now_s - self.t0)
        if recorder is not None:
            recorder.estimate(s.t_s, int(stamp_s * 1000.0), s.packet_counter, s.gap, att)
        if monitor or odom:
            telemetry.send(stamp_s, monitor, odom, att, self.estimator.diagnostics, mag[0] == mag[0])
            if self._trace:
                self._trace_output(stamp_s, s.t_s, None)

    def _trace_output(self, stamp_s: float, t_device_s: float, processed: int | None) -> None:
        """At DEBUG: an output sent more than SLOW_OUTPUT_S after its sample's stamp (the least delay the sample
        clock has seen: about when it arrived), with what the loop did in that wake (issue 12's p99 tail)."""
        done_s = time.monotonic()
        late_s = done_s - self.t0 - stamp_s
        if late_s <= SLOW_OUTPUT_S:
            return
        session = self.session
        log.debug("slow output: sent %.2f ms after its sample's stamp (device time %.4f s); its wake came %.2f ms "
                  "after its deadline (%s), the read %.2f ms after the wake: %d bytes, %d samples (%s of them "
                  "processed before this one), the send %.2f ms after the read [monotonic: wake %.6f, read %.6f, "
                  "sent %.6f s]",
                  1e3 * late_s, t_device_s,
                  1e3 * (self._wake_s - self._wake_deadline_s),
                  "a parked wake" if self._woke_parked else "waiting per frame",
                  1e3 * (session.read_s - self._wake_s), session.read_bytes, self._wake_samples,
                  "?" if processed is None else processed - 1, 1e3 * (done_s - session.read_s),
                  self._wake_s, session.read_s, done_s)

    # --- MAVLink input: routed by type to the microservices ---
    def _on_link_readable(self, ep) -> None:
        now_s = time.monotonic()
        for msg in ep.read_messages():
            handler = self._handlers.get(msg.get_type())
            if handler is None:
                continue
            try:
                handler(msg, ep, now_s)
            except Exception:  # one odd message from a ground station must not end the bridge
                log.exception("MAVLink %s: handling %s failed; ignored", ep.url, msg.get_type())

    def _on_heartbeat(self, msg, ep, now_s: float) -> None:
        if self.cfg.standalone:
            return
        if self.autopilot.on_heartbeat(msg, now_s):
            self.telemetry.autopilot_present = True
            source = self.telemetry.monitor_source
            where = (f"monitoring ATTITUDE now under system id {source[0]}" if source else
                     "monitoring ATTITUDE stays on the vehicle's id (mavlink.monitor_system_id = system_id)")
            self._say(self.dialect.MAV_SEVERITY_INFO,
                      f"autopilot {msg.get_srcSystem()}/{msg.get_srcComponent()} seen: "
                      f"ODOMETRY {'on' if self.telemetry.odometry_on else 'off'}, {where}")

    def _on_timesync(self, msg, ep, now_s: float) -> None:
        answer = self.timesync.handle(msg, *self.vehicle)
        if answer is not None:
            ep.send(answer)

    def _monitor_addressed(self, msg) -> tuple[int, int] | None:
        """The monitoring system's ids when ``msg`` is addressed to it (QGroundControl asks that vehicle for
        its parameters and AUTOPILOT_VERSION too): the bridge answers as it."""
        monitor = self.telemetry.monitor_source
        if monitor is not None and getattr(msg, "target_system", 0) == monitor[0]:
            return monitor
        return None

    def _on_param(self, msg, ep, now_s: float) -> None:
        monitor = self._monitor_addressed(msg)
        if monitor is None:
            self.params.handle(msg, reply=ep.send, broadcast=self.links.send)
        else:
            self.params.handle(msg, reply=lambda m: ep.send(m, monitor),
                               broadcast=lambda m: self.links.send(m, monitor), ids=monitor)

    def _on_command(self, msg, ep, now_s: float) -> None:
        monitor = self._monitor_addressed(msg)
        if monitor is None:
            self.commands.handle(msg, reply=ep.send)
        else:
            self.commands.handle(msg, reply=lambda m: ep.send(m, monitor), ids=monitor)

    # --- MAVLink input ---
    # --- timers ---
    def _timers(self, now_s: float) -> None:
        d = self.dialect
        if not self.cfg.standalone:
            present = self.autopilot.present(now_s)
            if present != self.telemetry.autopilot_present:
                self.telemetry.autopilot_present = present
                if not present:
                    self.timesync.reset()
                    self._say(d.MAV_SEVERITY_WARNING, "autopilot silent for 5 s: monitoring ATTITUDE back on "
                                                      "the vehicle's id, ODOMETRY as configured")
        if now_s >= self.next_heartbeat_s:
            self.next_heartbeat_s = _next_tick(self.next_heartbeat_s, HEARTBEAT_INTERVAL_S, now_s)
            state = self.system_status(now_s)
            self.links.send(S.heartbeat(d, state, self.cfg.standalone))
            monitor = self.telemetry.monitor_source
            if monitor is not None:  # the monitoring stream's own vehicle
                self.links.send(S.heartbeat(d, state, as_autopilot=True), source=monitor)
        if self.telemetry.autopilot_present and self.timesync.request_due(now_s):
            self.links.send(self.timesync.request(self.cfg.system_id, self.autopilot.component or 0))
        if self.cfg.status_rate_hz > 0 and now_s >= self.next_status_s:
            self.next_status_s = _next_tick(self.next_status_s, 1.0 / self.cfg.status_rate_hz, now_s)
            b = self.session.builder
            self.links.send(S.acf_status(d, self.time_boot_ms(now_s), self.estimator.diagnostics(),
                                         self.samples_received, b.missing, b.gap_events, self.signing.rejected))
        self.signing.tick(now_s)
        if now_s >= self.next_device_poll_s:
            self._poll_device(now_s)
        for kind in self._pending_summary:
            if now_s - self._last_summary_s.get(kind, -1e9) >= STREAM_REPORT_INTERVAL_S:
                self._flush_summary(kind, d.MAV_SEVERITY_WARNING, now_s)
        self.links.open_due(now_s)
        if self.recorder is not None:
            self.recorder.tick(now_s)
        if now_s >= self.next_gc_s:
            self.next_gc_s = now_s + GC_INTERVAL_S
            gc.collect(0)
        wd = self.notifier.watchdog_interval_s
        if wd and now_s >= self.next_watchdog_s:
            # Ping only while samples flow, or while the loop knowingly waits for an absent device
            # (a restart would not bring it back): a wedged loop or a silent open port gets restarted.
            if self.samples_flowing(now_s) or not self.session.is_open:
                self.notifier.watchdog()
            self.next_watchdog_s = now_s + wd / 3.0

    def _next_deadline(self) -> float:
        due = [self.next_heartbeat_s, self.next_device_poll_s, self.next_gc_s]
        if self.cfg.status_rate_hz > 0:
            due.append(self.next_status_s)
        if self.telemetry.autopilot_present:
            due.append(self.timesync.next_request_s())
        signing_due = self.signing.next_due_s()
        if signing_due is not None:
            due.append(signing_due)
        retry = self.links.next_retry_s()
        if retry is not None:
            due.append(retry)
        if self.recorder is not None:
            due.append(self.recorder.due_s())
        if self.notifier.watchdog_interval_s:
            due.append(self.next_watchdog_s)
        return min(due)

    # --- the loop ---
    def run(self) -> int:
        stop = StopSignals()  # SIGTERM/SIGINT noted (bridge/stop_signals.py); its socket wakes the select
        stopped = stop.signals
        self.links.open_due(time.monotonic())
        self.compile_kernels()
        log.info("acf-bridge running: config %s, MTi %s at %d baud / %g Hz, estimator %s, output %g Hz to %s "
                 "as %d/%d%s%s", self.cfg.source, self.cfg.device_port, self.cfg.device_baud,
                 self.cfg.device_rate_hz, self.cfg.estimator, self.cfg.rate_hz, ", ".join(self.cfg.outputs),
                 self.cfg.system_id, self.component_id,
                 " (standalone: generic autopilot)" if self.cfg.standalone else
                 f" (monitoring under system id {self.cfg.monitor_system_id} once an autopilot is seen)",
                 ", signing on" if self.signing.enabled else "")
        # READY once the kernels are ready and the links open, the MTi there or not (STATUS says which): a board
        # that boots without its sensor must not be killed by the start timeout
        self.notifier.ready(f"running; MTi on {self.cfg.device_port} " +
                            ("streaming" if self.samples_received else "not streaming yet (waiting for it)"))
        wake_fd = stop.fileno()
        link_fds: dict[int, object] = {}
        waiting = [wake_fd]  # what the wait always includes: the signal pipe and the MAVLink links
        # Steady state allocates many short-lived objects and no cycles: keep the collector out of the
        # sample path (its pauses were the latency tail), collecting at the slow timer instead.
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            while not stopped:
                fd = self.session.fileno()
                if self.links.changed():
                    link_fds = self.links.fds()
                    waiting = [wake_fd, *link_fds]
                now = time.monotonic()
                wake_s = self.device_wake_s if fd is not None else None
                timer_s = self.next_timer_s
                if max(now, timer_s) >= self.quiet_from_s:
                    timer_s += TIMER_DEFER_MAX_S  # a sample to send is about to arrive: timers wait for it
                if wake_s is None:
                    deadline, wanted = timer_s, (waiting if fd is None else [*waiting, fd])
                else:  # the port is out of the wait until wake_s
                    deadline, wanted = min(timer_s, wake_s), waiting
                # select: a timeout in µs (poll's is in ms, too coarse at 2 kHz); a handful of descriptors
                timeout = deadline - now
                ready = select.select(wanted, (), (), timeout if timeout > 0.0 else 0.0)[0]
                self.wakeups += 1
                now = time.monotonic()
                if self._trace:
                    self._wake_s, self._wake_deadline_s = now, deadline
                # the sensor first: its latency is the product (HUP/ERR read as readable: the session finds out why)
                if wake_s is None:
                    if fd is not None and fd in ready:
                        self._poll_device(now, True)
                elif now >= wake_s:
                    self._woke_parked = True
                    self._poll_device(now)
                for r in ready:
                    if r == wake_fd:
                        stop.drain()
                    elif r != fd:
                        ep = link_fds.get(r)
                        if ep is not None:
                            self._on_link_readable(ep)
                due = self.next_timer_s
                if now >= self.quiet_from_s:
                    due += TIMER_DEFER_MAX_S
                if now >= due:
                    self._timers(now)
                    self.next_timer_s = self._next_deadline()
        finally:
            gc.enable()
            signame = signal.Signals(stopped[0]).name if stopped else "exit"
            b = self.session.builder
            log.info("stopping (%s): %d samples received, %d sent, %d ODOMETRY, %d with NaN, %d gaps (%d missing), "
                     "%d unsigned commands ignored; %d wake-ups in %.1f s (%d to read a backlog, %d of them before "
                     "the sample to send, %d long backlogs' after it)",
                     signame, self.samples_received, self.samples_sent, self.telemetry.odometry_sent,
                     self.bad_samples, b.gap_events, b.missing, self.signing.rejected, self.wakeups,
                     time.monotonic() - self.t0, self.parked_wakes, self.parked_early, self.parked_late)
            self.notifier.stopping()
            try:
                self.links.send(S.heartbeat(self.dialect, self.dialect.MAV_STATE_POWEROFF, self.cfg.standalone))
            except Exception:
                pass
            self.signing.persist()
            self.session.close()
            self.links.close()
            if self.recorder is not None:
                self.recorder.close()
            stop.restore()
            self.notifier.close()
        return 0


def _next_tick(due_s: float, interval_s: float, now_s: float) -> float:
    """The next deadline of a periodic timer: on its grid, unless it fell behind (then from now)."""
    nxt = due_s + interval_s
    return nxt if nxt > now_s else now_s + interval_s


def _tight_timer_slack() -> None:
    """This thread's timer slack down to 1 µs (Linux ``prctl(PR_SET_TIMERSLACK)``; the default 50 µs is added to
    every timed wake, and the loop's parked wakes are timed): the daemon's own process only."""
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, in ns
    except (OSError, AttributeError):
        pass  # not Linux: the platform's slack


def run(args) -> int:
    _setup_journal_logging()
    try:
        cfg = config_mod.load(args)
    except config_mod.ConfigError as exc:
        log.error("configuration error: %s", exc)
        return 2
    try:
        daemon = Daemon(cfg, release_compiler_memory=True)
    except config_mod.ConfigError as exc:
        log.error("configuration error: %s", exc)
        return 2
    except OSError as exc:
        log.error("cannot start: %s", exc)
        return 2  # a path or device the configuration names: the CLI's input-error status (issue 13)
    _tight_timer_slack()
    return daemon.run()


def main(argv: list[str] | None = None) -> int:
    from bridge.cli import main as cli_main

    return cli_main(["run", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
