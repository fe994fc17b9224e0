"""An Xsens MTi on a pseudo-terminal: the driver's mirror, for tests, the SITL harness and ``acf-bridge emulate``.

``Emulator(recording, link_path, ...)`` opens a pty (``os.openpty``), links ``link_path`` to its slave and
behaves like an MTi there, in a thread:

- power-up: sends WakeUp (once a reader has the port open, so that it is not lost); a WakeUpAck within
  ``wakeup_window_s`` keeps it in config mode, otherwise it starts measuring with its stored configuration
  (what a real MTi does);
- config mode: answers GoToConfig, ReqDID, ReqProductCode, ReqFWRev, SetOutputConfiguration (MTData2
  devices) or SetOutputMode / SetOutputSettings / SetPeriod / SetOutputSkipFactor / ReqConfiguration
  (legacy devices), SetBaudrate (applied at the next Reset, as on the device), GoToMeasurement, Reset, and an
  Error (0x04 message invalid, 0x21 parameter invalid, 0x20 baud rate) for what a device would refuse;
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

Every frame written is logged (``write_log()``: the recording sample it carried and the CLOCK_MONOTONIC time
its last byte was written) for the harness's latency figures; ``events()`` lists what happened.
"""
from __future__ import annotations

import logging
import math
import os
import random
import select
import struct
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from bridge.xsens import codec, legacy, messages as xm, mtdata2

log = logging.getLogger(__name__)

_SPEED_TO_BAUD = {
    getattr(termios, f"B{b}"): b
    for b in (4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
    if hasattr(termios, f"B{b}")
}
STF_MODULUS = 1 << 32
WAKEUP_DELAY_S = 0.05  # between a reader opening the port and the WakeUp
WRITE_PATIENCE_S = 1.0  # how long a frame waits for room in the pty before it is lost (event "overflow")
TICKS_PER_S = 10_000.0


@dataclass
class DeviceProfile:
    """What the emulated device says it is."""

    device_id: int = 0x03782A5B
    product_code: str = "MTi-G-710-2A8G4"
    firmware: tuple = (1, 8, 2, 47, 53476)  # major, minor, revision, build, svn
    legacy: bool = False  # an MTi / MTi-G of the thesis's generation: MTData 0x32, OutputMode/Settings
    max_rate_hz: float = 400.0
    acc_range_m_s2: float = 160.0  # ±16 g: beyond, the value is clipped and StatusWord flags it
    gyr_range_rad_s: float = math.radians(2000.0)

    @classmethod
    def legacy_mti(cls) -> "DeviceProfile":
        return cls(device_id=0x00500B3C, product_code="MTi-28A53G35", firmware=(2, 5, 1), legacy=True,
                   max_rate_hz=512.0)


@dataclass
class Faults:
    """Faults to inject while measuring. Probabilities are per frame; ``*_at_s`` are positions in the
    recording (its time from the start, s), durations are wall-clock seconds."""

    drop_prob: float = 0.0  # frames not written (the counter still advances: the driver sees a gap)
    corrupt_prob: float = 0.0  # frames with a few bytes flipped
    stall_at_s: float | None = None  # the stream stops for stall_s (frames lost, counter advances)
    stall_s: float = 0.0
    vanish_at_s: float | None = None  # the port disappears for vanish_s, then the device powers up again
    vanish_s: float = 0.0
    flip_axes: tuple = ()  # e.g. ("gyr_y",): that axis of that sensor (gyr, acc, mag; x, y, z) negated
    seed: int = 0

    def __post_init__(self):
        if isinstance(self.flip_axes, str):
            object.__setattr__(self, "flip_axes", tuple(a for a in self.flip_axes.split(",") if a))
        for axis in self.flip_axes:
            parse_axis(axis)


SIGN_SENSORS = ("gyr", "acc", "mag")


def parse_axis(text: str) -> tuple[str, int]:
    """``"gyr_y"`` -> ``("gyr", 1)``; a ValueError names what is accepted."""
    sensor, _, axis = text.strip().lower().partition("_")
    if sensor not in SIGN_SENSORS or axis not in ("x", "y", "z"):
        raise ValueError(f"{text!r}: expected SENSOR_AXIS with SENSOR one of gyr, acc, mag and AXIS one of "
                         "x, y, z (e.g. gyr_y)")
    return sensor, "xyz".index(axis)


class WriteLog(NamedTuple):
    sample_index: np.ndarray  # (N,) recording sample carried by each frame written
    t_write_s: np.ndarray  # (N,) CLOCK_MONOTONIC time its last byte was written


# what a device outputs before the driver configures it (PacketCounter, SampleTimeFine: every sample)
DEFAULT_OUTPUTS = (
    (0x1020, 0xFFFF), (0x1060, 0xFFFF), (0xE020, 0xFFFF),
    (0x4020, 100), (0x8020, 100), (0xC020, 100),
)
_KNOWN_GROUPS = set(mtdata2.PACKETS)


class Emulator:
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
        stf_start_ticks: int = 10_000_000,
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
        self.check_baud = check_baud
        self.pause_without_reader = pause_without_reader
        self._rng = random.Random(self.faults.seed)
        self._signs = {name: [1.0, 1.0, 1.0] for name in SIGN_SENSORS}
        for axis in self.faults.flip_axes:
            sensor, k = parse_axis(axis)
            self._signs[sensor][k] = -1.0
        self._flipping = bool(self.faults.flip_axes)
        rate = rate_hz or (getattr(recording, "rate_hz", None) if recording is not None else None) or 100.0
        if not math.isfinite(rate) or rate <= 0:
            rate = 100.0
        self.rate_hz = float(min(rate, self.device.max_rate_hz))
        self.outputs: list[tuple[int, int]] = [
            (did, 0xFFFF if r == 0xFFFF else int(round(self.rate_hz))) for did, r in DEFAULT_OUTPUTS
        ]
        # legacy configuration
        self.output_mode = legacy.IMU_OUTPUT_MODE
        self.output_settings = legacy.IMU_OUTPUT_SETTINGS
        self.period_ticks = legacy.period_ticks(min(self.rate_hz, 512.0)) if self.device.legacy else 1152
        self.skip_factor = 0
        # state
        self.mode = "off"  # off, wakeup, config, measurement, vanished
        self._stf0 = int(stf_start_ticks)
        self._counter = 0
        self._stream_t_s = 0.0  # time of the next frame, recording clock
        self._stream_index = 0  # next recording sample (or raw frame)
        self._stream_started_wall: float | None = None
        self._stall_until_s: float | None = None  # set while stalled
        self._stall_until_wall = 0.0
        self._loop_offset = 0.0  # recording time added per completed loop
        self._t_rec: list[float] | None = None
        self._rows: tuple[list, list, list] = ([], [], [])
        self._loops = 0
        self._raw_spans = (0, 0)  # raw replay: packet counts and SampleTimeFine ticks per loop
        self._last_raw_t = 0.0
        self._stall_done = False
        self._vanish_done = False
        self._manual: deque = deque()  # run-time fault requests (kind, count or seconds)
        self._manual_lock = threading.Lock()
        self._fed: deque = deque()
        self._fed_count = 0
        self._master: int | None = None
        self._poll = None
        self._parser = codec.FrameParser(bid=None)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._log_index: list[int] = []
        self._log_t: list[float] = []
        self._events: list[dict] = []
        self.received: list[codec.Frame] = []  # every frame the driver sent (for tests)
        self.finished = threading.Event()  # the recording has been played to its end (no loop)
        self.measuring = threading.Event()
        self._raw_frames = self._prepare_raw() if recording is not None and getattr(recording, "raw_bytes", None) else None
        if self._flipping and self._raw_frames is not None and self.device.legacy:
            raise ValueError("a sign error (flip_axes) cannot be put into a recorded legacy MTData stream; "
                             "replay it as samples (a .npz/.csv/scenario input) instead")
        self._wake_deadline: float | None = None
        self._reader_since: float | None = None
        self._error_on: dict[int, int] = {}  # mid -> error code to answer instead (tests)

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
        self._close_pty(unlink=True)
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
        self._request("drop", n)

    def corrupt(self, n: int = 1) -> None:
        """Flip bytes in the next n frames."""
        self._request("corrupt", n)

    def stall(self, seconds: float) -> None:
        """Stop the stream for this long (frames lost, the counter advances), then carry on."""
        self._request("stall", seconds)

    def vanish(self, seconds: float) -> None:
        """Remove the port (symlink and pty) for this long, then power up again on a new pty."""
        self._request("vanish", seconds)

    def restart(self) -> None:
        """Power-cycle the device in place (same port): it sends WakeUp and starts again, counter at 0."""
        self._request("restart", 1)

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

    # ------------------------------------------------------------------------------------------- the pty
    def _event(self, kind: str, **data: Any) -> None:
        with self._lock:
            self._events.append({"kind": kind, "t_s": time.monotonic(), **data})
        log.debug("emulator event %s %s", kind, data)

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation before the driver sets its own mode
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = termios.B115200
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        name = os.ttyname(slave)
        # The slave is closed here: the master then polls POLLHUP until a reader opens the port, which tells
        # the emulator when someone listens (the termios settings stay with the pty).
        os.close(slave)
        self._master = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN)
        tmp = f"{self.link_path}.{os.getpid()}.tmp"
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        os.symlink(name, tmp)
        os.replace(tmp, self.link_path)
        self._parser.reset()
        log.info("MTi emulator on %s -> %s", self.link_path, name)

    def _close_pty(self, unlink: bool) -> None:
        if unlink:
            try:
                if os.path.islink(self.link_path):
                    os.unlink(self.link_path)
            except OSError:
                pass
        if self._master is not None:
            try:
                os.close(self._master)
            except OSError:
                pass
        self._master = None

    def reader_present(self) -> bool:
        """Whether a process has the port open (the pty's slave side)."""
        if self._master is None:
            return False
        events = self._poll.poll(0)
        return not any(ev & select.POLLHUP for _, ev in events)

    def _line_baud(self) -> int | None:
        """The speed the driver set on the slave (None: unknown)."""
        if self._master is None:
            return None
        try:
            return _SPEED_TO_BAUD.get(termios.tcgetattr(self._master)[5])
        except termios.error:
            return None

    def _baud_matches(self) -> bool:
        return not self.check_baud or self._line_baud() == self.baudrate

    def _write(self, data: bytes) -> bool:
        """Write one message to the line; False if it could not be written (reader too slow or gone)."""
        if self._master is None:
            return False
        if not self._baud_matches():
            # at the wrong speed the reader sees framing errors: bytes, but never a frame
            data = bytes(self._rng.choice(_NOISE) for _ in range(len(data)))
        view = memoryview(data)
        # a reader that does not keep up: in real time the device's buffer overflows (the frame is lost
        # after WRITE_PATIENCE_S: generous, since a pty holds only a few kB and a loaded machine may not
        # schedule the reader for a while); "as fast as possible" (speed <= 0) waits for the reader
        deadline = time.monotonic() + (WRITE_PATIENCE_S if self.speed > 0 else 3600.0)
        while view:
            try:
                n = os.write(self._master, view)
                view = view[n:]
            except BlockingIOError:
                if time.monotonic() > deadline or self._stop.is_set() or not self.reader_present():
                    self._event("overflow")
                    return False
                select.select([], [self._master], [], 0.02)
            except OSError:
                return False
        return True

    def _send(self, mid: int, data: bytes = b"") -> None:
        self._write(codec.encode(mid, data))

    # ----------------------------------------------------------------------------------------- the device
    def _power_up(self) -> None:
        if self._pending_baudrate is not None:
            self.baudrate, self._pending_baudrate = self._pending_baudrate, None
        self.mode = "wakeup"
        self.measuring.clear()
        self._wake_deadline = None  # set when the WakeUp goes out
        self._reader_since = None
        self._counter = 0
        self._event("power_up", baudrate=self.baudrate)

    def _wakeup_step(self, now: float) -> None:
        """WakeUp goes out once a reader has had the port open for a moment (so that opening, which
        flushes the input, does not swallow it); no WakeUpAck within the window: measurement."""
        if self._wake_deadline is None:
            if not self.reader_present():
                self._reader_since = None
                return
            if self._reader_since is None:
                self._reader_since = now
            if now - self._reader_since >= WAKEUP_DELAY_S:
                self._send(xm.WAKEUP)
                self._wake_deadline = now + self.wakeup_window_s
        elif now >= self._wake_deadline:
            self._enter_measurement()

    def _enter_measurement(self) -> None:
        self.mode = "measurement"
        self._stream_started_wall = None
        self.measuring.set()
        self._event("measurement")

    def _handle(self, frame: codec.Frame) -> None:
        self.received.append(frame)
        mid, data = frame.mid, frame.data
        if mid in self._error_on:
            self._send(xm.ERROR, bytes((self._error_on.pop(mid),)))
            self._event("error_sent", mid=mid)
            return
        if mid == xm.WAKEUP_ACK:
            if self.mode == "wakeup":
                self.mode = "config"
                self._event("config")
            return
        if mid == xm.GO_TO_CONFIG:
            self.mode = "config"
            self.measuring.clear()
            self._send(xm.GO_TO_CONFIG_ACK)
            self._event("config")
            return
        if mid == xm.RESET:
            self._send(xm.RESET_ACK)
            self._event("reset")
            self._power_up()
            return
        if self.mode != "config":
            if self.mode == "wakeup":  # any message other than WakeUpAck ends the wake-up window
                self._enter_measurement()
            self._send(xm.ERROR, bytes((0x04,)))  # not valid in measurement mode
            return
        dev = self.device
        if mid == xm.GO_TO_MEASUREMENT:
            self._send(xm.GO_TO_MEASUREMENT_ACK)
            self._enter_measurement()
        elif mid == xm.REQ_DID:
            self._send(xm.DEVICE_ID, struct.pack(">I", dev.device_id))
        elif mid == xm.REQ_PRODUCT_CODE:
            self._send(xm.PRODUCT_CODE, dev.product_code.encode("ascii"))
        elif mid == xm.REQ_FW_REV:
            fw = dev.firmware
            payload = bytes(fw[:3]) + (struct.pack(">II", *fw[3:5]) if len(fw) >= 5 else b"")
            self._send(xm.FIRMWARE_REV, payload)
        elif mid == xm.SET_BAUDRATE:
            if not data:
                self._send(xm.SET_BAUDRATE_ACK, bytes((xm.BAUD_TO_CODE[self.baudrate],)))
            elif len(data) == 1 and data[0] in xm.BAUD_CODES:
                self._pending_baudrate = xm.BAUD_CODES[data[0]]
                self._send(xm.SET_BAUDRATE_ACK)
                self._event("baudrate_set", baudrate=self._pending_baudrate)
            else:
                self._send(xm.ERROR, bytes((0x20,)))
        elif mid == xm.SET_OUTPUT_CONFIGURATION and not dev.legacy:
            self._set_output_configuration(data)
        elif dev.legacy and mid in (xm.SET_OUTPUT_MODE, xm.SET_OUTPUT_SETTINGS, xm.SET_PERIOD,
                                    xm.SET_OUTPUT_SKIP_FACTOR, xm.CONFIGURATION_REQ):
            self._legacy_config(mid, data)
        else:
            self._send(xm.ERROR, bytes((0x04,)))

    def _set_output_configuration(self, data: bytes) -> None:
        if not data:
            self._send(xm.SET_OUTPUT_CONFIGURATION_ACK, xm.encode_output_configuration(self.outputs))
            return
        if len(data) % 4:
            self._send(xm.ERROR, bytes((0x04,)))
            return
        entries = xm.decode_output_configuration(data)
        for did, rate in entries:
            if did & 0xFFF0 not in _KNOWN_GROUPS or not (rate == 0xFFFF or 0 < rate <= self.device.max_rate_hz):
                self._send(xm.ERROR, bytes((0x21,)))
                self._event("config_refused", data_id=did, rate=rate)
                return
        self.outputs = entries
        rates = [r for did, r in entries if r != 0xFFFF]
        if rates:
            self.rate_hz = float(max(rates))
        self._send(xm.SET_OUTPUT_CONFIGURATION_ACK, data)
        self._event("configured", outputs=entries, rate_hz=self.rate_hz)

    def _legacy_config(self, mid: int, data: bytes) -> None:
        if mid == xm.CONFIGURATION_REQ:
            fmt = legacy.LegacyFormat(self.output_mode, self.output_settings)
            self._send(xm.CONFIGURATION, legacy.encode_configuration(
                self.device.device_id, self.period_ticks, self.output_mode, self.output_settings,
                fmt.data_length, self.skip_factor))
            return
        sizes = {xm.SET_OUTPUT_MODE: 2, xm.SET_OUTPUT_SETTINGS: 4, xm.SET_PERIOD: 2, xm.SET_OUTPUT_SKIP_FACTOR: 2}
        current = {xm.SET_OUTPUT_MODE: self.output_mode, xm.SET_OUTPUT_SETTINGS: self.output_settings,
                   xm.SET_PERIOD: self.period_ticks, xm.SET_OUTPUT_SKIP_FACTOR: self.skip_factor}
        n = sizes[mid]
        if not data:
            self._send(mid + 1, current[mid].to_bytes(n, "big"))
            return
        if len(data) != n:
            self._send(xm.ERROR, bytes((0x04,)))
            return
        value = int.from_bytes(data, "big")
        if mid == xm.SET_OUTPUT_MODE:
            self.output_mode = value
        elif mid == xm.SET_OUTPUT_SETTINGS:
            try:
                legacy.LegacyFormat(self.output_mode, value)
            except ValueError:
                self._send(xm.ERROR, bytes((0x21,)))
                return
            self.output_settings = value
        elif mid == xm.SET_PERIOD:
            if not 225 <= value <= 0xFFFF:
                self._send(xm.ERROR, bytes((0x03,)))
                return
            self.period_ticks = value
            self.rate_hz = legacy.TICKS_PER_S / value
        else:
            self.skip_factor = value
        self._send(mid + 1)

    # ------------------------------------------------------------------------------------------ streaming
    def _prepare_raw(self) -> list[tuple[bytes, float | None, int | None]]:
        """Raw replay: (frame bytes, recording time of the frame, sample index or None) per recorded frame."""
        frames = codec.parse_stream(self.recording.raw_bytes, bid=None)
        out = []
        index = 0
        last_ticks = None
        t_rel = 0.0
        seen_ids: dict[int, None] = {}
        legacy_format = None  # from a Configuration message in the stream (legacy MTi)
        legacy_period_s = None
        last_counter = None
        for f in frames:
            t_s = None
            sample = None
            if f.mid == xm.CONFIGURATION:
                cfg = legacy.decode_configuration(f.data)
                legacy_format = legacy.LegacyFormat(cfg["output_mode"], cfg["output_settings"])
                legacy_period_s = cfg["period_ticks"] * (cfg["skip_factor"] + 1) / legacy.TICKS_PER_S
                self._become_legacy(cfg)
            elif f.mid == xm.MTDATA and legacy_format is not None:
                try:
                    values = legacy_format.decode(f.data)
                except ValueError:
                    values = {}
                if "Acceleration" in values and "RateOfTurn" in values:
                    counter = values.get("PacketCounter")
                    if index:
                        step = 1 if counter is None or last_counter is None else (counter - last_counter) % (1 << 16)
                        t_rel += max(step, 1) * legacy_period_s
                    last_counter = counter
                    t_s, sample = t_rel, index
                    index += 1
            elif f.mid == xm.MTDATA2:
                values = mtdata2.decode(f.data)
                for p in mtdata2.parse(f.data):
                    seen_ids.setdefault(p.data_id, None)
                ticks = values.get("SampleTimeFine")
                if "Acceleration" in values and "RateOfTurn" in values and ticks is not None:
                    if last_ticks is not None:
                        step = (ticks - last_ticks) % STF_MODULUS
                        if step == 0:
                            out.append((codec.encode_frame(f), None, None))
                            continue
                        t_rel += step / TICKS_PER_S
                    last_ticks = ticks
                    t_s, sample = t_rel, index
                    index += 1
            out.append((codec.encode_frame(f), t_s, sample))
        if not any(s is not None for _, _, s in out):
            raise ValueError("the recording's raw bytes hold no data message with inertial data to replay "
                             "(legacy MTData needs the device's Configuration message in the stream)")
        if legacy_format is not None:
            self._raw_spans = (0, 0)  # legacy frames are replayed as recorded, also when looping
            return out
        counters = [mtdata2.decode(codec.decode(b).data).get("PacketCounter")
                    for b, _, _ in out if b[2] == xm.MTDATA2]
        counters = [c for c in counters if c is not None]
        counter_span = ((counters[-1] - counters[0]) % (1 << 16)) + 1 if counters else 0
        ticks_span = int(round((t_rel + 1.0 / self.rate_hz) * TICKS_PER_S))
        self._raw_spans = (counter_span, ticks_span)
        # what the recorded device was configured to output (reported by an empty SetOutputConfiguration)
        rate = int(round(self.rate_hz))
        self.outputs = [(did, 0xFFFF if did & 0xFFF0 in (0x1010, 0x1020, 0x1060, 0x1070, 0xE010, 0xE020) else rate)
                        for did in seen_ids if did & 0xFFF0 in _KNOWN_GROUPS]
        return out

    def _become_legacy(self, cfg: dict) -> None:
        """A recorded legacy stream: answer as the legacy device that produced it."""
        if not self.device.legacy:
            self.device = DeviceProfile.legacy_mti()
            self.device.device_id = cfg["device_id"] or self.device.device_id
        self.output_mode, self.output_settings = cfg["output_mode"], cfg["output_settings"]
        self.period_ticks, self.skip_factor = cfg["period_ticks"], cfg["skip_factor"]
        self.rate_hz = legacy.TICKS_PER_S / cfg["period_ticks"] / (cfg["skip_factor"] + 1)

    def _next_due(self) -> tuple[float | None, Any]:
        """(recording time of the next frame, what to send) or (None, None) when the recording is over."""
        rec = self.recording
        if self._raw_frames is not None:
            if self._stream_index >= len(self._raw_frames):
                if not self.loop:
                    return None, None
                self._loop_offset = self._loop_offset + self._raw_span() + 1.0 / self.rate_hz
                self._loops += 1
                self._stream_index = 0
            frame, t_s, sample = self._raw_frames[self._stream_index]
            if t_s is None:
                t_s = self._last_raw_t
            else:
                t_s += self._loop_offset
            return t_s, ("raw", frame, sample)
        t_s = self._stream_t_s
        if self._t_rec is None:  # the recording as plain Python numbers, once (numpy scalars pack slowly)
            self._t_rec = (np.asarray(rec.t_s, dtype=float) - float(rec.t_s[0])).tolist()
            self._rows = (np.asarray(rec.gyr_rad_s, dtype=float).tolist(),
                          np.asarray(rec.acc_m_s2, dtype=float).tolist(),
                          np.asarray(rec.mag, dtype=float).tolist())
        t_rec = self._t_rec
        n = len(t_rec)
        span = t_rec[-1] + 1.0 / max(rec.rate_hz, 1e-9) if math.isfinite(rec.rate_hz) else t_rec[-1]
        step = self._decimation()
        if self._stream_index >= n or (not step and (t_s - self._loop_offset) > t_rec[-1] + 1e-9):
            if not self.loop:
                return None, None
            self._loop_offset = self._loop_offset + span
            self._stream_index = 0
        if step:
            # the output rate is the recording's (or a whole fraction of it): every step-th sample, at its
            # own recorded time, so that each is written once and a gap in the recording stays a gap
            idx = self._stream_index
            return t_rec[idx] + self._loop_offset, ("sample", idx)
        t_local = t_s - self._loop_offset + 1e-9
        # the latest recording sample at or before this output time (playback moves forward: a short walk)
        idx = max(self._stream_index - 1, 0)
        while idx + 1 < n and t_rec[idx + 1] <= t_local:
            idx += 1
        return t_s, ("sample", idx)

    def _raw_span(self) -> float:
        ts = [t for _, t, _ in self._raw_frames if t is not None]
        return ts[-1] if ts else 0.0

    def _advance(self, what) -> None:
        if what[0] == "raw":
            _, t_s, _ = self._raw_frames[self._stream_index]
            if t_s is not None:
                self._last_raw_t = t_s + self._loop_offset
            self._stream_index += 1
        elif self._decimation():
            self._stream_index = what[1] + self._decimation()
            self._stream_t_s = self._t_rec[what[1]] + self._loop_offset + 1.0 / self.rate_hz
        else:
            self._stream_index = what[1] + 1
            self._stream_t_s += 1.0 / self.rate_hz

    def _decimation(self) -> int:
        """N when the output rate is the recording's divided by a whole N (within 2 %), else 0 (resample)."""
        rec_rate = getattr(self.recording, "rate_hz", math.nan)
        if not math.isfinite(rec_rate) or rec_rate <= 0:
            return 0
        ratio = rec_rate / self.rate_hz
        step = round(ratio)
        return step if step >= 1 and abs(ratio - step) <= 0.02 * step else 0

    def _clip(self, acc, gyr) -> tuple[tuple, tuple, int]:
        """Saturate at the device's ranges; the StatusWord clipping bits (8–10 acc, 11–13 gyr) say so."""
        flags = 0
        a_max, g_max = self.device.acc_range_m_s2, self.device.gyr_range_rad_s
        acc_out, gyr_out = [], []
        for k, v in enumerate(acc):
            if abs(v) > a_max:
                flags |= 1 << (8 + k)
                v = math.copysign(a_max, v)
            acc_out.append(v)
        for k, v in enumerate(gyr):
            if abs(v) > g_max:
                flags |= 1 << (11 + k)
                v = math.copysign(g_max, v)
            gyr_out.append(v)
        return tuple(acc_out), tuple(gyr_out), flags

    def _sample_packets(self, t_s: float, gyr, acc, mag, quat_ned=None) -> list[tuple[int, Any]]:
        ticks = (self._stf0 + int(round(t_s * TICKS_PER_S))) % STF_MODULUS
        acc, gyr, clip_flags = self._clip(acc, gyr)
        frame_index = self._counter  # packets configured at a lower rate go out on every n-th frame
        out = []
        for did, rate in self.outputs:
            group = did & 0xFFF0
            if rate != 0xFFFF and rate < self.rate_hz and frame_index % max(1, round(self.rate_hz / rate)):
                continue
            if group == 0x1020:
                out.append((did, self._counter & 0xFFFF))
            elif group == 0x1060:
                out.append((did, ticks))
            elif group == 0x1070:
                out.append((did, ticks // 10_000))
            elif group == 0xE020:
                out.append((did, 0x3 | clip_flags))  # self test passed, filter valid, clipping
            elif group == 0xE010:
                out.append((did, 0x3))
            elif group in (0x4020, 0x4040):
                out.append((did, acc))
            elif group in (0x8020, 0x8040):
                out.append((did, gyr))
            elif group == 0xC020 and mag is not None and all(math.isfinite(v) for v in mag):
                out.append((did, mag))
            elif group == 0x0810:
                out.append((did, 25.0))
            elif group == 0x2010 and quat_ned is not None and all(math.isfinite(v) for v in quat_ned):
                out.append((did, _quat_in(did, quat_ned)))
        return out

    def _legacy_values(self, gyr, acc, mag) -> dict[str, Any]:
        nan_mag = mag is None or not all(math.isfinite(v) for v in mag)
        return {
            "RawInertial": {"acc": (0, 0, 0), "gyr": (0, 0, 0), "mag": (0, 0, 0), "temp": 0},
            "RawGps": bytes(legacy.RAW_GPS_SIZE), "Temperature": 25.0, "Acceleration": acc, "RateOfTurn": gyr,
            "MagneticField": (0.0, 0.0, 0.0) if nan_mag else mag, "Quaternion": (1.0, 0.0, 0.0, 0.0),
            "EulerAngles": (0.0, 0.0, 0.0), "RotationMatrix": (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0),
            "Auxiliary": (0, 0), "LatLon": {"lat": 0.0, "lon": 0.0}, "AltitudeEllipsoid": 0.0,
            "VelocityXYZ": (0.0, 0.0, 0.0), "StatusByte": 0x3, "PacketCounter": self._counter & 0xFFFF,
            "UtcTime": {"ns": 0, "year": 2026, "month": 1, "day": 1, "hour": 0, "minute": 0, "second": 0,
                        "flags": 0},
        }

    def _flip(self, gyr, acc, mag):
        """The sign error of ``Faults.flip_axes`` applied to one sample (the sensor frame, as sent)."""
        sg, sa, sm = self._signs["gyr"], self._signs["acc"], self._signs["mag"]
        gyr = [v * s for v, s in zip(gyr, sg)]
        acc = [v * s for v, s in zip(acc, sa)]
        if mag is not None:
            mag = [v * s for v, s in zip(mag, sm)]
        return gyr, acc, mag

    def _flip_raw(self, frame: bytes) -> bytes:
        """A recorded MTData2 frame with the sign error of ``Faults.flip_axes`` in its inertial packets."""
        f = codec.decode(frame)
        if f.mid != xm.MTDATA2:
            return frame
        by_group = {0x8020: self._signs["gyr"], 0x8040: self._signs["gyr"], 0x4020: self._signs["acc"],
                    0x4040: self._signs["acc"], 0xC020: self._signs["mag"]}
        packets = []
        for p in mtdata2.parse(f.data):
            signs = by_group.get(p.data_id & 0xFFF0)
            if signs is not None and isinstance(p.value, tuple) and len(p.value) == 3:
                p = p._replace(value=tuple(v * s for v, s in zip(p.value, signs)))
            packets.append(p)
        return mtdata2.encode_frame(packets)

    def _encode_sample(self, t_s, gyr, acc, mag, quat=None) -> bytes:
        if self._flipping:
            gyr, acc, mag = self._flip(gyr, acc, mag)
        if self.device.legacy:
            fmt = legacy.LegacyFormat(self.output_mode, self.output_settings)
            values = self._legacy_values(gyr, acc, mag)
            if fmt.fields and any(f[0] == "Auxiliary" for f in fmt.fields):
                n = next(f[2] for f in fmt.fields if f[0] == "Auxiliary")
                values["Auxiliary"] = (0,) * n
            return fmt.encode_frame(values)
        return mtdata2.encode_frame(self._sample_packets(t_s, gyr, acc, mag, quat))

    def _frame_for(self, what, t_s: float) -> tuple[bytes, int | None]:
        if what[0] == "raw":
            frame = what[1]
            if self._loops and frame[2] == xm.MTDATA2:
                frame = self._continue_raw(frame)
            if self._flipping:
                frame = self._flip_raw(frame)
            return frame, what[2]
        idx = what[1]
        rec = self.recording
        quat = rec.ref_quat_wxyz[idx] if getattr(rec, "ref_quat_wxyz", None) is not None else None
        gyr, acc, mag = self._rows
        return self._encode_sample(t_s, gyr[idx], acc[idx], mag[idx], quat), idx

    def _continue_raw(self, frame: bytes) -> bytes:
        """A recorded frame on a later loop: counter and SampleTimeFine moved on, so the stream stays
        continuous (a loop is not a device restart)."""
        counter_span, ticks_span = self._raw_spans
        f = codec.decode(frame)
        packets = []
        for p in mtdata2.parse(f.data):
            group = p.data_id & 0xFFF0
            if group == 0x1020:
                p = p._replace(value=(p.value + self._loops * counter_span) % (1 << 16))
            elif group == 0x1060:
                p = p._replace(value=(p.value + self._loops * ticks_span) % STF_MODULUS)
            packets.append(p)
        return mtdata2.encode_frame(packets)

    def _emit(self, frame: bytes, sample: int | None) -> None:
        """Apply the faults to one frame and write it; log it when it went out intact or not."""
        self._counter += 1
        if self._stall_until_s is not None:
            return
        if self._take_manual("drop") or (self.faults.drop_prob and self._rng.random() < self.faults.drop_prob):
            self._event("dropped", sample=sample)
            return
        if self._take_manual("corrupt") or (self.faults.corrupt_prob and self._rng.random() < self.faults.corrupt_prob):
            f = bytearray(frame)
            for _ in range(self._rng.randint(1, 3)):
                f[self._rng.randrange(len(f))] ^= self._rng.randint(1, 255)
            frame = bytes(f)
            self._event("corrupted", sample=sample)
        if self._write(frame) and sample is not None:
            with self._lock:
                self._log_index.append(sample)
                self._log_t.append(time.monotonic())

    def _request(self, kind: str, value: float) -> None:
        with self._manual_lock:
            self._manual.append((kind, value))

    def _take_manual(self, kind: str) -> bool:
        """Consume one count of a pending run-time fault of this kind (drop, corrupt, restart)."""
        with self._manual_lock:
            for i, (k, v) in enumerate(self._manual):
                if k == kind:
                    if v <= 1:
                        del self._manual[i]
                    else:
                        self._manual[i] = (k, v - 1)
                    return True
        return False

    def _take_whole(self, kind: str) -> float | None:
        """Remove a pending stall or vanish request and return its duration."""
        with self._manual_lock:
            for i, (k, v) in enumerate(self._manual):
                if k == kind:
                    del self._manual[i]
                    return v
        return None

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

    def _vanish_now(self, seconds: float) -> None:
        self._event("vanished", seconds=seconds)
        self.mode = "vanished"
        self.measuring.clear()
        self._close_pty(unlink=True)
        if self._stop.wait(seconds):
            return
        self._open_pty()
        self._event("reappeared")
        self._power_up()

    def _loop(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            # run-time stalls and vanishing ports
            if self._take_manual("restart"):
                self._event("restart")
                self._power_up()
            stall = self._take_whole("stall")
            if stall is not None:
                self._stall_until_wall = now + stall
                self._stall_until_s = stall
                self._event("stall", seconds=stall)
            vanish = self._take_whole("vanish")
            if vanish is not None:
                self._vanish_now(vanish)
            if self._stall_until_s is not None and now >= self._stall_until_wall:
                self._stall_until_s = None
                self._event("stall_end")
            if self._master is None:
                self._stop.wait(0.05)
                continue
            if self.mode == "wakeup":
                self._wakeup_step(now)
            if self.pause_without_reader and not self.reader_present():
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
                    t_s, what = self._next_due()
                    if what is None:
                        if not self.finished.is_set():
                            self.finished.set()
                            self._event("finished")
                    else:
                        if self._stream_started_wall is None:
                            self._stream_started_wall = now - (t_s / self.speed if self.speed > 0 else 0.0)
                        due_wall = self._stream_started_wall + (t_s / self.speed if self.speed > 0 else 0.0)
                        timeout = max(0.0, min(timeout, due_wall - now))
            try:
                readable, _, _ = select.select([self._master], [], [], timeout)
            except (OSError, ValueError):
                readable = []
            if readable:
                try:
                    chunk = os.read(self._master, 4096)
                except BlockingIOError:
                    chunk = b""
                except OSError:
                    chunk = b""  # EIO: nobody has the slave open (we hold one, so rare)
                if chunk and self._baud_matches():
                    for frame in self._parser.feed(chunk):
                        self._handle(frame)
                # at the wrong baud rate the device receives noise: ignored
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
            self._advance(what)
            self._emit(frame, sample)

    def _check_scheduled_faults(self, t_s: float) -> None:
        f = self.faults
        if f.stall_at_s is not None and not self._stall_done and t_s >= f.stall_at_s:
            self._stall_done = True
            self._request("stall", f.stall_s)
        if f.vanish_at_s is not None and not self._vanish_done and t_s >= f.vanish_at_s:
            self._vanish_done = True
            self._vanish_now(f.vanish_s)


def _quat_in(did: int, q_ned) -> tuple:
    """The reference (NED from sensor) in the coordinate system the data id asks for."""
    from estimators.rotations import ned_to_enu_quat, quat_mul

    q = np.asarray(q_ned, dtype=float)
    coord = mtdata2.coordinate_system(did)
    if coord == mtdata2.ENU:
        q = ned_to_enu_quat(q)
    elif coord == mtdata2.NWU:
        q = quat_mul(np.array([0.0, 1.0, 0.0, 0.0]), q)  # 180° about north: NED -> NWU
    return tuple(float(v) for v in q)


_NOISE = bytes(b for b in range(256) if b != codec.PREAMBLE)
