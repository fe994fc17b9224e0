"""An Xsens MTi on a pseudo-terminal: the driver's mirror, for tests, the SITL harness and ``acf-bridge emulate``.

``Emulator(recording, link_path, ...)`` opens a pty (``os.openpty``), links ``link_path`` to its slave and
behaves like an MTi there, in a thread:

- power-up: sends WakeUp (once a reader has the port open, so that it is not lost); a WakeUpAck within
  ``wakeup_window_s`` keeps it in config mode, otherwise it starts measuring with its stored configuration
  (what a real MTi does);
- config mode: answers GoToConfig, ReqDID, ReqProductCode, ReqFWRev, SetOutputConfiguration (MTData2
  devices) or SetOutputMode / SetOutputSettings / SetPeriod / SetOutputSkipFactor / ReqConfiguration
  (legacy devices), SetBaudrate (applied at the next Reset, as on the device), GoToMeasurement, Reset, and an
  Error (message invalid, parameter invalid, baud rate, period) for what a device would refuse;
- measurement: streams MTData2 (or legacy MTData) frames built from the recording's sensor-frame samples at
  the configured rate, paced at ``speed`` × real time (``speed <= 0``: as fast as the reader takes them);
  a recording with ``raw_bytes`` (an Xsens ``.bin``) is replayed as recorded instead, paced by its
  SampleTimeFine. The recording waits while nobody has the port open (``pause_without_reader``). Without a recording, ``feed()`` writes samples as they come (the closed loop).
- baud rate: a pty has none, but the termios speed the driver set on the slave is readable from the master;
  while it differs from the emulated device's baud rate, what the device sends is line noise and what it
  receives is ignored, as on a real wire, so baud discovery is testable.
- faults (``Faults``, or ``drop()``/``corrupt()``/``stall()``/``vanish()`` at run time): dropped frames,
  corrupted bytes, a stall, a port that vanishes (symlink removed, pty closed) and comes back, and a sign
  error (``flip_axes``: one axis of one sensor negated in every frame sent, as a miswired or misconfigured
  sensor would give; recorded MTData2 frames are re-encoded with it, a recorded legacy stream refuses it).

The parts live beside this module: ``pty`` (the line), ``device`` (identity and state machine),
``playback`` (what plays when), ``encoder`` (samples to frames), ``faults`` (what goes wrong on purpose).
Every frame written is logged (``write_log()``: the recording sample it carried and the CLOCK_MONOTONIC time
its last byte was written) for the harness's latency figures; ``events()`` lists what happened.
"""
from __future__ import annotations

import logging
import math
import os
import random
import threading
import time
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from bridge.xsens import codec, legacy, messages as xm, mtdata2, stream

from . import encoder
from .device import DEFAULT_OUTPUTS, LEGACY_MAX_RATE_HZ, DeviceBehaviour, DeviceProfile
from .faults import FaultBehaviour, FaultQueue, Faults, parse_axis
from .playback import Playback, prepare_raw, recorded_outputs
from .pty import OVERFLOW, PtyLine

log = logging.getLogger(__name__)

__all__ = ["DeviceProfile", "Emulator", "Faults", "WriteLog", "parse_axis"]

WRITE_PATIENCE_S = 1.0  # how long a frame waits for room in the pty before it is lost (event "overflow")
STF_START_TICKS = int(1000 * stream.TICKS_PER_S)  # the emulated clock's SampleTimeFine at power-up (1000 s)
_LEGACY_DEFAULT_PERIOD_TICKS = legacy.period_ticks(100.0)


class WriteLog(NamedTuple):
    sample_index: np.ndarray  # (N,) recording sample carried by each frame written
    t_write_s: np.ndarray  # (N,) CLOCK_MONOTONIC time its last byte was written


class Emulator(DeviceBehaviour, FaultBehaviour):
    """An MTi on a pseudo-terminal, run in a thread (``start()``/``stop()``, or as a context manager)."""

    def __init__(
        self,
        recording=None,
        link_path: str | os.PathLike = "/tmp/ttyMTi",
        rate_hz: float | None = None,
        speed: float = 1.0,
        loop: bool = False,
        faults: Faults | None = None,
        baudrate: int = 115200,
        device: DeviceProfile | None = None,
        wakeup_window_s: float = 0.5,
        stf_start_ticks: int = STF_START_TICKS,
        check_baud: bool = True,
        pause_without_reader: bool = True,
    ):
        self.recording = recording
        self.link_path = os.fspath(link_path)
        self.speed = float(speed)
        self.loop = loop
        self.faults = faults or Faults()
        self.device = device or DeviceProfile()
        self.baudrate = baudrate
        self._pending_baudrate: int | None = None
        self.wakeup_window_s = wakeup_window_s
        self.pause_without_reader = pause_without_reader
        self._rng = random.Random(self.faults.seed)
        self._signs = self.faults.signs()
        self._flipping = bool(self.faults.flip_axes)
        rate = rate_hz or (getattr(recording, "rate_hz", None) if recording is not None else None) or 100.0
        if not math.isfinite(rate) or rate <= 0:
            rate = 100.0
        self.rate_hz = float(min(rate, self.device.max_rate_hz))
        self.outputs: list[tuple[int, int]] = [
            (did, r if r == mtdata2.EVERY_SAMPLE else int(round(self.rate_hz))) for did, r in DEFAULT_OUTPUTS
        ]
        # legacy configuration
        self.output_mode = legacy.IMU_OUTPUT_MODE
        self.output_settings = legacy.IMU_OUTPUT_SETTINGS
        self.period_ticks = (legacy.period_ticks(min(self.rate_hz, LEGACY_MAX_RATE_HZ)) if self.device.legacy
                             else _LEGACY_DEFAULT_PERIOD_TICKS)
        self.skip_factor = 0
        # state
        self.mode = "off"  # off, wakeup, config, measurement, vanished
        self._stf0 = int(stf_start_ticks)
        self._counter = 0
        self._stream_started_wall: float | None = None
        self._stall_until_s: float | None = None  # set while stalled
        self._stall_until_wall = 0.0
        self._stall_done = False
        self._vanish_done = False
        self._manual = FaultQueue()  # run-time fault requests
        self._fed: deque = deque()
        self._fed_count = 0
        self._line = PtyLine(self.link_path, self._rng, check_baud)
        self._parser = codec.FrameParser(bid=None)
        self._last_rx_s = 0.0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._log_index: list[int] = []
        self._log_t: list[float] = []
        self._events: list[dict] = []
        self.received: list[codec.Frame] = []  # every frame the driver sent (for tests)
        self.finished = threading.Event()  # the recording has been played to its end (no loop)
        self.measuring = threading.Event()
        raw = None
        if recording is not None and getattr(recording, "raw_bytes", None):
            raw = prepare_raw(recording.raw_bytes, self.rate_hz)
            if raw.legacy_configuration is not None:
                self._become_legacy(raw.legacy_configuration)
            else:
                self.outputs = recorded_outputs(raw.data_ids, self.rate_hz)
        self._playback = Playback(recording, raw, loop) if recording is not None else None
        if self._flipping and raw is not None and self.device.legacy:
            raise ValueError("a sign error (flip_axes) cannot be put into a recorded legacy MTData stream; "
                             "replay it as samples (a .npz/.csv/scenario input) instead")
        self._wake_deadline: float | None = None
        self._reader_since: float | None = None
        self._error_on: dict[int, int] = {}  # mid -> error code to answer instead (tests)

    @property
    def check_baud(self) -> bool:
        return self._line.check_baud

    # ------------------------------------------------------------------------------------------ public API
    def start(self) -> "Emulator":
        self._open_pty()
        self._power_up()
        self._thread = threading.Thread(target=self._run, name="mti-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._line.close(unlink=True)
        self.mode = "off"

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def feed(self, t_s: float, gyr_rad_s, acc_m_s2, mag=None) -> None:
        """Closed loop: one sensor-frame sample to write now (if measuring); its index is the feed count."""
        self._fed.append((float(t_s), tuple(map(float, gyr_rad_s)), tuple(map(float, acc_m_s2)),
                          None if mag is None else tuple(map(float, mag))))

    def drop(self, n: int = 1) -> None:
        """Do not write the next n frames (the packet counter still advances)."""
        self._manual.request("drop", n)

    def corrupt(self, n: int = 1) -> None:
        """Flip bytes in the next n frames."""
        self._manual.request("corrupt", n)

    def stall(self, seconds: float) -> None:
        """Stop the stream for this long (frames lost, the counter advances), then carry on."""
        self._manual.request("stall", seconds)

    def vanish(self, seconds: float) -> None:
        """Remove the port (symlink and pty) for this long, then power up again on a new pty."""
        self._manual.request("vanish", seconds)

    def restart(self) -> None:
        """Power-cycle the device in place (same port): it sends WakeUp and starts again, counter at 0."""
        self._manual.request("restart", 1)

    def answer_error(self, mid: int, code: int) -> None:
        """Answer the next request with this MID with an Error of this code (tests of error reporting)."""
        self._error_on[mid] = code

    def write_log(self) -> WriteLog:
        with self._lock:
            return WriteLog(np.asarray(self._log_index, dtype=np.int64), np.asarray(self._log_t, dtype=float))

    def events(self) -> list[dict]:
        with self._lock:
            return list(self._events)

    def wait_measuring(self, timeout_s: float) -> bool:
        return self.measuring.wait(timeout_s)

    @property
    def frames_written(self) -> int:
        return len(self._log_t)

    def reader_present(self) -> bool:
        """Whether a process has the port open (the pty's slave side)."""
        return self._line.reader_present()

    # ------------------------------------------------------------------------------------------- the line
    def _event(self, kind: str, **data: Any) -> None:
        with self._lock:
            self._events.append({"kind": kind, "t_s": time.monotonic(), **data})
        log.debug("emulator event %s %s", kind, data)

    def _open_pty(self) -> None:
        self._line.open()
        self._parser.reset()

    def _write(self, data: bytes) -> bool:
        """Write one message to the line; False if it could not be written (reader too slow or gone). In
        real time a reader that does not keep up overflows the device's buffer (the frame is lost after
        WRITE_PATIENCE_S: generous, since a pty holds only a few kB and a loaded machine may not schedule
        the reader for a while); "as fast as possible" (speed <= 0) waits for the reader."""
        outcome = self._line.write(data, self.baudrate, WRITE_PATIENCE_S if self.speed > 0 else 3600.0, self._stop)
        if outcome == OVERFLOW:
            self._event("overflow")
        return outcome == "written"

    def _send(self, mid: int, data: bytes = b"") -> None:
        self._write(codec.encode(mid, data))

    # ------------------------------------------------------------------------------------------ streaming
    def _encode_sample(self, t_s, gyr, acc, mag, quat=None) -> bytes:
        if self._flipping:
            gyr, acc, mag = encoder.flip(self._signs, gyr, acc, mag)
        if self.device.legacy:
            fmt = legacy.LegacyFormat(self.output_mode, self.output_settings)
            return encoder.legacy_frame(fmt, self._counter, gyr, acc, mag)
        dev = self.device
        acc, gyr, clip_flags = encoder.clip(acc, gyr, dev.acc_range_m_s2, dev.gyr_range_rad_s)
        packets = encoder.sample_packets(self.outputs, self.rate_hz, self._counter, encoder.ticks_at(self._stf0, t_s),
                                         gyr, acc, mag, quat, clip_flags)
        return mtdata2.encode_frame(packets)

    def _frame_for(self, what, t_s: float) -> tuple[bytes, int | None]:
        pb = self._playback
        if what[0] == "raw":
            frame = what[1]
            if pb.loops and frame[2] == xm.MTDATA2:
                frame = encoder.continue_recorded(frame, pb.loops, pb.raw.counter_span, pb.raw.ticks_span)
            if self._flipping:
                frame = encoder.flip_recorded(frame, self._signs)
            return frame, what[2]
        idx = what[1]
        rec = self.recording
        quat = rec.ref_quat_wxyz[idx] if getattr(rec, "ref_quat_wxyz", None) is not None else None
        gyr, acc, mag = pb.rows
        return self._encode_sample(t_s, gyr[idx], acc[idx], mag[idx], quat), idx

    # --------------------------------------------------------------------------------------------- thread
    def _run(self) -> None:
        try:
            self._loop()
        except Exception:  # the emulator must never die silently: say why, and stop
            log.exception("MTi emulator failed")
            self._event("crashed")
        finally:
            if self.recording is not None:
                self.finished.set()

    def _loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            # run-time stalls and vanishing ports
            if self._manual.take_one("restart"):
                self._event("restart")
                self._power_up()
            stall = self._manual.take_whole("stall")
            if stall is not None:
                self._stall_until_wall = now + stall
                self._stall_until_s = stall
                self._event("stall", seconds=stall)
            vanish = self._manual.take_whole("vanish")
            if vanish is not None:
                self._vanish_now(vanish)
            if self._stall_until_s is not None and now >= self._stall_until_wall:
                self._stall_until_s = None
                self._event("stall_end")
            if not self._line.is_open:
                self._stop.wait(0.05)
                continue
            if self.mode == "wakeup":
                self._wakeup_step(now)
            if self.pause_without_reader and not self._line.reader_present():
                # nobody listens: the recording waits (a real device would stream into the void)
                self._stream_started_wall = None
                self._stop.wait(0.01)
                continue
            timeout = 0.05
            due_wall = None
            what = None
            t_s = None
            if self.mode == "measurement":
                if self.recording is None:
                    timeout = 0.005
                else:
                    t_s, what = self._playback.next_due(self.rate_hz)
                    if what is None:
                        if not self.finished.is_set():
                            self.finished.set()
                            self._event("finished")
                    else:
                        if self._stream_started_wall is None:
                            self._stream_started_wall = now - (t_s / self.speed if self.speed > 0 else 0.0)
                        due_wall = self._stream_started_wall + (t_s / self.speed if self.speed > 0 else 0.0)
                        timeout = max(0.0, min(timeout, due_wall - now))
            chunk = self._line.read(timeout)
            if chunk:
                self._last_rx_s = time.monotonic()
                if self._line.baud_matches(self.baudrate):
                    for frame in self._parser.feed(chunk):
                        self._handle(frame)
                # at the wrong baud rate the device receives noise: ignored
            elif self._parser.pending and time.monotonic() - self._last_rx_s >= codec.IDLE_RELEASE_S:
                for frame in self._parser.flush():  # a request held for the parser's look-ahead
                    self._handle(frame)
            if self.mode != "measurement":
                continue
            if self.recording is None:
                while self._fed:
                    t, gyr, acc, mag = self._fed.popleft()
                    self._emit(self._encode_sample(t, gyr, acc, mag), self._fed_count)
                    self._fed_count += 1
                continue
            if what is None or time.monotonic() < due_wall:
                continue
            self._check_scheduled_faults(t_s)
            if self.mode != "measurement":
                continue
            frame, sample = self._frame_for(what, t_s)
            self._playback.advance(what, self.rate_hz)
            self._emit(frame, sample)
