"""The MTi over a serial port (pyserial): wake-up, config mode, identification, output configuration,
measurement, and a stream of samples that survives the device vanishing (MT0101P, "communication flow").

Two ways to use it:
- ``poll()`` (or iterate ``stream()``), with or without ``connect()`` first: ``poll(timeout_s)`` waits at
  most that long and returns a list of ``ImuSample`` and ``Event`` items. It never raises for a lost or
  absent device: it reports ``Event("lost", …)``, closes the port and reconnects with exponential backoff
  (each attempt in a background thread, so the caller's loop never blocks on it), reporting ``connected``
  when the device is back. A daemon calls it from its main loop (``fileno()`` is there for
  ``select``); ``raw_sink(bytes)`` receives every byte read, for recording.
- the config-mode steps one by one (``go_to_config``, ``identify``, ``configure_outputs``,
  ``go_to_measurement``, ``request``), which raise ``XsensError`` subclasses whose message says what to fix.

Events are plain data (kind, severity, message, data) the daemon turns into STATUSTEXT: ``connected``,
``lost``, ``error`` (a device Error message, with its meaning, or a failed reconnection), ``gap`` (samples
missing per the packet counter), ``restarted`` (WakeUp during measurement), ``baudrate`` (the device
answered at another baud rate than configured), ``corrupt`` (bytes dropped by the parser), ``stalled`` and
``resumed`` (no sample for ``stall_timeout_s``; after ``reconnect_after_stall_s`` of silence the session
reconnects as if the device had been lost), ``corrupt_frames`` (messages dropped because their counter or
clock does not fit the elapsed time) and ``implausible`` (samples out of the sensor's range dropped), the
last two at most once per ``COUNT_REPORT_INTERVAL_S`` with the counts since the previous report.
"""
from __future__ import annotations

import errno
import logging
import os
import select
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

from . import codec, fastread, legacy, messages as xm, mtdata2, stream
from .layout import FrameLayout
from .samples import ImuSample, SampleBuilder, limits_for_product

log = logging.getLogger(__name__)

COUNT_REPORT_INTERVAL_S = 1.0  # corrupt-frame and implausible-sample events: at most one of each this often
MAX_LAYOUTS = 16  # data frame layouts kept compiled (layout.FrameLayout)


class XsensError(Exception):
    """A problem with the MTi or its port; the message says what to do about it."""


class PortError(XsensError):
    """The serial port cannot be opened or used."""


class NoResponse(XsensError):
    """The device did not answer in time."""


class DeviceErrorReply(XsensError):
    """The device answered a request with an Error message."""

    def __init__(self, code: int, request_mid: int):
        self.code = code
        self.request_mid = request_mid
        super().__init__(f"{xm.mid_name(request_mid)} refused: {xm.error_text(code)}")


@dataclass(frozen=True)
class DeviceInfo:
    device_id: int
    product_code: str
    firmware: str
    legacy: bool
    baudrate: int

    def text(self) -> str:
        gen = "legacy MTData" if self.legacy else "MTData2"
        return (f"{self.product_code} id {self.device_id:08X} firmware {self.firmware} ({gen}, "
                f"{self.baudrate} baud)")


@dataclass(frozen=True)
class Event:
    kind: str  # connected, lost, error, gap, restarted, baudrate, corrupt, stalled, resumed, corrupt_frames, implausible
    severity: str  # info, warning, error
    message: str
    data: dict = field(default_factory=dict)


def imu_outputs(rate_hz: float, magnetometer: bool = True, fmt: int = mtdata2.FLOAT32) -> list[tuple[int, int]]:
    """The SetOutputConfiguration entries the estimators need, at ``rate_hz``."""
    rate = int(round(rate_hz))
    if not 1 <= rate <= 0xFFFE:
        raise ValueError(f"output rate {rate_hz} Hz: give a rate between 1 Hz and the device's maximum")
    every = mtdata2.EVERY_SAMPLE
    out = [(mtdata2.PACKET_COUNTER, every), (mtdata2.SAMPLE_TIME_FINE, every), (mtdata2.STATUS_WORD, every),
           (mtdata2.ACCELERATION | fmt, rate), (mtdata2.RATE_OF_TURN | fmt, rate)]
    if magnetometer:
        out.append((mtdata2.MAGNETIC_FIELD | fmt, rate))
    return out


def _port_error(port: str, exc: BaseException) -> PortError:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return PortError(f"serial port {port}: does not exist — check that the MTi is plugged in and the path "
                         "(ls -l /dev/serial/by-id/ shows the names of USB serial devices)")
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return PortError(f"serial port {port}: permission denied — add the service user to the dialout group "
                         "(sudo usermod -aG dialout USER, then log in again)")
    if code == errno.EBUSY or "busy" in text.lower() or "lock" in text.lower():
        return PortError(f"serial port {port}: in use by another process — stop it (fuser -v {port} names it)")
    return PortError(f"serial port {port}: {text} — check the device and the port name")


class MtiSession:
    """One MTi on one serial port. See the module docstring for the two ways to drive it."""

    def __init__(
        self,
        port: str,
        baudrate: int = 115200,
        rate_hz: float = 100.0,
        q_body_from_sensor=None,
        *,
        configure: bool = True,
        magnetometer: bool = True,
        timeout_s: float = 0.5,
        retries: int = 3,
        baud_search: bool = True,
        target_baudrate: int | None = None,
        backoff_s: tuple[float, float] = (0.25, 5.0),
        stall_timeout_s: float = 1.0,
        reconnect_after_stall_s: float = 5.0,
        raw_sink: Callable[[bytes], None] | None = None,
        serial_factory: Callable[[], Any] | None = None,
    ):
        self.port = port
        self.baudrate = baudrate  # configured; the one found is in self.info.baudrate
        self.rate_hz = float(rate_hz)
        self.configure = configure
        self.magnetometer = magnetometer
        self.timeout_s = timeout_s
        self.retries = retries
        self.baud_search = baud_search
        self.target_baudrate = target_baudrate
        self.backoff_s = backoff_s
        self.stall_timeout_s = stall_timeout_s
        self.reconnect_after_stall_s = reconnect_after_stall_s
        self.raw_sink = raw_sink
        self._serial_factory = serial_factory
        self.builder = SampleBuilder(q_body_from_sensor=q_body_from_sensor, rate_hz=rate_hz)
        self.parser = codec.FrameParser()
        self.info: DeviceInfo | None = None
        self._ser = None
        self._fd: int | None = None
        self._legacy_format: legacy.LegacyFormat | None = None
        self._pending: list[codec.Frame] = []  # frames read while waiting for an answer
        # the stream's data frame, once decoded by the general path: later frames of it are read by one struct
        self._layout: FrameLayout | None = None
        self._layouts: dict[tuple, FrameLayout | None] = {}  # by (length, first packet header): a stream may mix
        self._fast: fastread.FastReader | None = None  # the compiled common case (poll's ``block``)
        self.fast_samples = 0  # samples it took
        self._failures = 0
        self._next_attempt_s = 0.0
        self._last_failure_text = ""
        self._stopped = False
        self._worker: threading.Thread | None = None
        self._worker_result: DeviceInfo | Exception | None = None
        self._abort = threading.Event()
        self._last_sample_s: float | None = None
        self._stalled = False
        self._reported_dropped = 0
        self._last_rx_s = 0.0
        self.read_s = 0.0  # monotonic time just after the last read that returned bytes (see poll) ...
        self.read_bytes = 0  # ... and how many it returned
        self._reported_corrupt = 0
        self._reported_implausible = 0
        self._last_count_report_s = -1e9
        self.connects = 0

    # ------------------------------------------------------------------------------------------ the port
    @property
    def is_open(self) -> bool:
        """Connected and measuring (not while poll()'s background connection attempt runs)."""
        return self._ser is not None and self._worker is None

    @property
    def connecting(self) -> bool:
        return self._worker is not None

    @property
    def frame_bytes(self) -> int | None:
        """The size on the wire of the stream's data frame, once known."""
        layout = self._layout
        return layout.size if layout is not None else None

    def fileno(self) -> int | None:
        """The port's descriptor for select/poll, None while closed or still connecting."""
        return self._fd if self._worker is None else None

    def _open(self, baudrate: int) -> None:
        import serial

        ser = self._serial_factory() if self._serial_factory else serial.Serial()
        ser.port = self.port
        ser.baudrate = baudrate
        ser.timeout = 0
        ser.write_timeout = 1.0
        try:
            ser.exclusive = True
        except (AttributeError, ValueError):
            pass
        try:
            ser.open()
        except (serial.SerialException, OSError) as exc:
            raise _port_error(self.port, exc) from exc
        self._ser = ser
        self._fd = ser.fileno()
        os.set_blocking(self._fd, False)
        self._flush_input()

    def _flush_input(self) -> None:
        try:
            self._ser.reset_input_buffer()
        except Exception:  # a pty may refuse TCFLSH on some kernels; the parser copes with stale bytes
            pass
        self.parser.reset()
        self._pending.clear()
        self._layout = None  # the device may be configured otherwise now
        self._layouts.clear()

    def _set_port_baud(self, baudrate: int) -> None:
        self._ser.baudrate = baudrate
        self._flush_input()

    def close(self) -> None:
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            self._abort.set()  # the connection attempt ends at its next wait
            worker.join(timeout=5.0)
            self._abort.clear()
            self._worker = None
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:
                pass
        self._ser = None
        self._fd = None

    def _read_chunk(self, timeout_s: float, readable: bool = False) -> bytes:
        """Bytes available within timeout_s (b"" if none). Raises PortError when the device is gone.
        ``readable``: the caller's own poll has just reported input on the port: no select (one syscall less
        per read). Only then may an empty read mean end of file: a serial port reads b"" when it has nothing
        (VMIN = VTIME = 0)."""
        if self._fd is None:
            raise PortError(f"serial port {self.port}: not open")
        if not readable:
            try:
                ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
            except (OSError, ValueError) as exc:
                raise PortError(f"serial port {self.port}: {exc}") from exc
            if not ready:
                return b""
        try:
            chunk = os.read(self._fd, 65536)
        except BlockingIOError:
            return b""
        except OSError as exc:
            raise PortError(f"serial port {self.port}: {exc.strerror or exc} — the device was unplugged or "
                            "lost power") from exc
        if not chunk:
            raise PortError(f"serial port {self.port}: end of file — the device was unplugged")
        if self.raw_sink is not None:
            self.raw_sink(chunk)
        return chunk

    def _frames(self, chunk: bytes, now_s: float | None = None) -> list[codec.Frame]:
        """The frames a chunk completes; with no bytes, those held for a look-ahead once the line is idle.
        ``now_s``: the read's time (monotonic), when the caller has it."""
        if now_s is None:
            now_s = time.monotonic()
        if chunk:
            self._last_rx_s = now_s
            return self.parser.feed(chunk)
        if self.parser.pending and now_s - self._last_rx_s >= codec.IDLE_RELEASE_S:
            return self.parser.flush()
        return []

    def _write(self, data: bytes) -> None:
        if self._fd is None:
            raise PortError(f"serial port {self.port}: not open")
        view = memoryview(data)
        deadline = time.monotonic() + 1.0
        while view:
            try:
                view = view[os.write(self._fd, view):]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise PortError(f"serial port {self.port}: write timed out — is the device "
                                    "powered and the cable connected?") from None
                select.select([], [self._fd], [], 0.05)
            except OSError as exc:
                raise PortError(f"serial port {self.port}: {exc.strerror or exc}") from exc

    def send(self, mid: int, data: bytes = b"") -> None:
        self._write(codec.encode(mid, data))

    # ------------------------------------------------------------------------------------ config mode
    def request(self, mid: int, data: bytes = b"", timeout_s: float | None = None,
                expect: int | None = None) -> codec.Frame:
        """Send a message and wait for its answer (MID + 1 unless ``expect``); raise on Error or timeout."""
        want = mid + 1 if expect is None else expect
        self.send(mid, data)
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            for i, frame in enumerate(self._pending):
                if frame.mid == want:
                    del self._pending[: i + 1]
                    return frame
                if frame.mid == xm.ERROR:
                    del self._pending[: i + 1]
                    raise DeviceErrorReply(frame.data[0] if frame.data else 0, mid)
                if frame.mid == xm.WAKEUP:
                    self.send(xm.WAKEUP_ACK)  # the device just powered up: keep it in config mode
            self._pending = [f for f in self._pending if f.mid in (want, xm.ERROR)]
            left = deadline - time.monotonic()
            if self._abort.is_set():
                raise NoResponse(f"{self.port}: closed while waiting for {xm.mid_name(mid)}")
            if left <= 0:
                raise NoResponse(f"{self.port}: no answer to {xm.mid_name(mid)} within "
                                 f"{self.timeout_s if timeout_s is None else timeout_s:.2f} s")
            self._pending += self._frames(self._read_chunk(min(left, 0.05)))

    def go_to_config(self, tries: int | None = None, timeout_s: float | None = None) -> None:
        tries = self.retries if tries is None else tries
        last: Exception | None = None
        for _ in range(max(1, tries)):
            try:
                self.request(xm.GO_TO_CONFIG, timeout_s=timeout_s)
                return
            except NoResponse as exc:
                last = exc
        raise NoResponse(f"{self.port}: the MTi did not enter config mode after {tries} GoToConfig "
                         f"({last})")

    def find_baudrate(self) -> int:
        """Enter config mode at the configured baud rate, or search the others; returns the one that works."""
        try:
            self.go_to_config()
            return self.baudrate
        except NoResponse:
            if not self.baud_search:
                raise NoResponse(f"{self.port}: no answer from an MTi at {self.baudrate} baud — check the "
                                 "cable, the power and the baud rate (or enable the baud-rate search)") from None
        tried = [self.baudrate]
        for baud in xm.BAUD_SEARCH_ORDER:
            if baud == self.baudrate:
                continue
            tried.append(baud)
            self._set_port_baud(baud)
            try:
                self.go_to_config(tries=2, timeout_s=min(self.timeout_s, 0.3))
            except NoResponse:
                continue
            log.warning("%s: the MTi answers at %d baud, not the configured %d", self.port, baud, self.baudrate)
            return baud
        self._set_port_baud(self.baudrate)
        raise NoResponse(f"{self.port}: no answer from an MTi at any of {tried} baud — check the cable, the power "
                         "and that this port is the MTi's")

    def identify(self, baudrate: int) -> DeviceInfo:
        did = xm.decode_device_id(self.request(xm.REQ_DID).data)
        product = xm.decode_product_code(self.request(xm.REQ_PRODUCT_CODE).data)
        firmware = xm.decode_firmware(self.request(xm.REQ_FW_REV).data)
        return DeviceInfo(did, product, firmware, xm.is_legacy_product(product), baudrate)

    def configure_outputs(self, info: DeviceInfo) -> DeviceInfo:
        """Ask for the estimators' outputs at ``rate_hz`` (MTData2 devices) or their legacy equivalents."""
        if not info.legacy:
            wanted = imu_outputs(self.rate_hz, self.magnetometer)
            try:
                ack = self.request(xm.SET_OUTPUT_CONFIGURATION, xm.encode_output_configuration(wanted))
                self._legacy_format = None
                if ack.data and xm.decode_output_configuration(ack.data) != wanted:
                    # the device echoes what it applied: it may round a rate to one it can do
                    log.warning("%s: asked for outputs %s, the device applied %s", self.port, wanted,
                                xm.decode_output_configuration(ack.data))
                return info
            except DeviceErrorReply as exc:
                if exc.code != xm.ERR_MESSAGE_INVALID:
                    raise
                log.info("%s: SetOutputConfiguration not supported: configuring as a legacy MTi", self.port)
                info = DeviceInfo(info.device_id, info.product_code, info.firmware, True, info.baudrate)
        mode = legacy.IMU_OUTPUT_MODE
        settings = legacy.IMU_OUTPUT_SETTINGS | (0 if self.magnetometer else legacy.SETTINGS_NO_MAG)
        self.request(xm.SET_OUTPUT_MODE, mode.to_bytes(2, "big"))
        self.request(xm.SET_OUTPUT_SETTINGS, settings.to_bytes(4, "big"))
        self.request(xm.SET_PERIOD, legacy.period_ticks(self.rate_hz).to_bytes(2, "big"))
        self.request(xm.SET_OUTPUT_SKIP_FACTOR, (0).to_bytes(2, "big"))
        self._legacy_format = legacy.LegacyFormat(mode, settings)
        return info

    def read_legacy_format(self) -> legacy.LegacyFormat:
        """The layout a legacy device is in (ReqConfiguration), when the session does not configure it."""
        fmt, period_s, _ = stream.legacy_layout(self.request(xm.CONFIGURATION_REQ).data)
        self.builder.rate_hz = 1.0 / period_s
        return fmt

    def output_configuration(self) -> list[tuple[int, int]]:
        """What an MTData2 device outputs now (an empty SetOutputConfiguration reads it back)."""
        return xm.decode_output_configuration(self.request(xm.SET_OUTPUT_CONFIGURATION).data)

    def set_baudrate(self, baudrate: int) -> None:
        """Change the device's baud rate: SetBaudrate, then Reset (it applies it on restart), then follow it."""
        code = xm.baud_code(baudrate)
        self.request(xm.SET_BAUDRATE, bytes((code,)))
        self.request(xm.RESET)
        self._set_port_baud(baudrate)
        time.sleep(0.05)
        self.go_to_config(tries=max(self.retries, 6))  # the device boots for a moment after a Reset

    def go_to_measurement(self) -> None:
        self.request(xm.GO_TO_MEASUREMENT)

    def connect(self) -> DeviceInfo:
        """Open the port and run the whole flow up to measurement. Raises ``XsensError`` with the fix."""
        self.close()
        self._open(self.baudrate)
        try:
            baud = self.find_baudrate()
            info = self.identify(baud)
            if self.target_baudrate and self.target_baudrate != baud:
                self.set_baudrate(self.target_baudrate)
                info = DeviceInfo(info.device_id, info.product_code, info.firmware, info.legacy,
                                  self.target_baudrate)
            if self.configure:
                info = self.configure_outputs(info)
            elif info.legacy:
                self._legacy_format = self.read_legacy_format()
            self.go_to_measurement()
        except BaseException:
            self.close()
            raise
        self.info = info
        self.builder.limits = limits_for_product(info.product_code)
        self.connects += 1
        self._last_sample_s = time.monotonic()
        self._stalled = False
        self._reported_dropped = self.parser.bytes_dropped  # noise of the baud search is not stream damage
        log.info("%s: %s, measuring at %g Hz", self.port, info.text(), self.rate_hz)
        return info

    # ----------------------------------------------------------------------------------------- streaming
    def stop(self) -> None:
        """Make ``stream()`` end and close the port."""
        self._stopped = True

    def stream(self, timeout_s: float = 0.05) -> Iterator[ImuSample | Event]:
        self._stopped = False
        try:
            while not self._stopped:
                yield from self.poll(timeout_s)
        finally:
            self.close()

    def _schedule_retry(self, now: float) -> float:
        lo, hi = self.backoff_s
        delay = min(hi, lo * (2 ** min(self._failures, 16)))
        self._failures += 1
        self._next_attempt_s = now + delay
        return delay

    def poll(self, timeout_s: float = 0.05, readable: bool = False,
             block: "fastread.SampleBlock | None" = None) -> list[ImuSample | Event]:
        """What arrived within ``timeout_s``: samples and events. Reconnects by itself; never raises for
        the device (a programming error still raises). ``readable``: the caller's poll has just reported
        input (POLLIN) on ``fileno()``, so the port is read without waiting on it again. ``block``: the
        read's first samples may come in it instead (``fastread``: its ``n`` samples, then the list's items,
        in stream order)."""
        now = time.monotonic()
        out: list[ImuSample | Event] = []
        if block is not None:
            block.n = 0
        if self._worker is None and self._ser is None:
            if now < self._next_attempt_s:
                time.sleep(max(0.0, min(timeout_s, self._next_attempt_s - now)))
                return out
            # connecting takes a while (wake-up, retries, a baud-rate search): in a thread, so that the
            # caller's loop keeps running; poll() reports the outcome when it is there
            self._worker_result = None
            self._worker = threading.Thread(target=self._connect_worker, name="mti-connect", daemon=True)
            self._worker.start()
        if self._worker is not None:
            self._worker.join(timeout_s)
            if self._worker.is_alive():
                return out
            self._worker = None
            self._finish_connect(now, out)
            return out
        try:
            chunk = self._read_chunk(timeout_s, readable)
        except PortError as exc:
            self.close()
            delay = self._schedule_retry(now)
            out.append(Event("lost", "error", f"MTi lost: {exc}; reconnecting", {"retry_in_s": delay}))
            return out
        if chunk:
            # the read's time is taken after it returned: every byte read had arrived by then, so a read time
            # is only ever late (the sample clock's lower envelope relies on it). The time before the read
            # can be earlier than the newest frame's arrival by however long the process was preempted in
            # between (4 ms, measured on a loaded machine: the clock then took that point for the least delay)
            now = self.read_s = time.monotonic()
            self.read_bytes = len(chunk)
        if self._pending:  # read while a request waited for its answer: before this chunk's frames
            pending, self._pending = self._pending, []
            for frame in pending:
                self._on_frame(frame, out, now)
            block = None  # (their samples come first: in the list)
        layout = self._layout
        if layout is not None and chunk:
            # the stream's own frames by one struct each; whatever else the chunk holds by the general path
            self._last_rx_s = now
            parser = self.parser
            if block is not None and not self._stalled and self._fast_applies(layout):
                # the common case compiled (fastread): the frames it takes are the block's samples; from the
                # first it does not take on, the path below, unchanged, in Python
                parser.bytes_fed += len(chunk)
                parser._buf += chunk
                if len(parser._buf) >= parser._need:
                    self._fast.read(block, now)
                    if block.n:
                        self.fast_samples += block.n
                        self._last_sample_s = now
                known, frames = parser.feed_known(b"", layout) if parser._buf else ([], [])
            else:
                known, frames = parser.feed_known(chunk, layout)
            build = self.builder.build_values
            for values in known:
                sample = build(*values, now)
                if sample is not None:
                    self._on_sample(sample, out, now)
        else:
            frames = self._frames(chunk, now)  # (this poll's time: one clock call per read)
        for frame in frames:
            self._on_frame(frame, out, now)
        self._check_stream(now, out)
        return out

    def _fast_applies(self, layout: FrameLayout) -> bool:
        fast = self._fast
        if fast is None:
            fast = self._fast = fastread.FastReader(self.builder, self.parser)
        return fast.usable and fast.applies(layout)

    def _connect_worker(self) -> None:
        try:
            self._worker_result = self.connect()
        except XsensError as exc:
            self._worker_result = exc
        except Exception as exc:  # a bug must not kill the caller's loop silently: report it as an error
            log.exception("%s: connecting failed unexpectedly", self.port)
            self._worker_result = XsensError(f"{self.port}: unexpected {type(exc).__name__}: {exc}")

    def _finish_connect(self, now: float, out: list) -> None:
        result = self._worker_result
        if not isinstance(result, DeviceInfo):
            delay = self._schedule_retry(now)
            text = str(result)
            if text != self._last_failure_text:  # say it once, not at every retry
                out.append(Event("error", "error", f"MTi: {text}; retrying every ≤{self.backoff_s[1]:g} s",
                                 {"retry_in_s": delay}))
                self._last_failure_text = text
            log.debug("%s: connect failed (%s); next try in %.2f s", self.port, text, delay)
            return
        info = result
        self._failures = 0
        self._last_failure_text = ""
        out.append(Event("connected", "info", f"MTi connected: {info.text()}", {"info": info}))
        if info.baudrate != self.baudrate:
            out.append(Event("baudrate", "warning",
                             f"MTi answers at {info.baudrate} baud, not the configured {self.baudrate}: "
                             f"set the device baud rate to {info.baudrate} in the configuration",
                             {"found": info.baudrate, "configured": self.baudrate}))

    def _on_frame(self, frame: codec.Frame, out: list, now_s: float | None = None) -> None:
        mid = frame.mid
        if mid == xm.MTDATA2:
            packets = mtdata2.decode(frame.data)
        elif mid == xm.MTDATA and self._legacy_format is not None:
            try:
                packets = self._legacy_format.decode(frame.data)
            except ValueError as exc:
                out.append(Event("error", "warning", f"MTi: {exc}"))
                return
        elif mid == xm.ERROR:
            code = frame.data[0] if frame.data else 0
            out.append(Event("error", "error", f"MTi {xm.error_text(code)}", {"code": code}))
            return
        elif mid == xm.WAKEUP:
            self.builder.forget_continuity()
            self._layout = None
            self._layouts.clear()
            out.append(Event("restarted", "warning", "MTi restarted (WakeUp): configuring it again"))
            self._reconfigure_after_wakeup(out)
            return
        else:
            return
        sample = self.builder.build(packets, now_s)
        if sample is None:
            return
        if mid == xm.MTDATA2:
            layout = self._layout
            if layout is None or len(frame.data) != layout.data_length:
                self._learn_layout(frame)
        self._on_sample(sample, out, now_s)

    def _learn_layout(self, frame: codec.Frame) -> None:
        """Read the next frames like this one by one struct (``layout.FrameLayout``), if they can be."""
        key = (len(frame.data), frame.data[:3])
        layouts = self._layouts
        if key in layouts:
            self._layout = layouts[key]  # compiled (or found not to compile) before: a stream that mixes layouts
            return
        if len(layouts) >= MAX_LAYOUTS:
            return  # garbage that passed a checksum must not grow the cache without bound
        layout = layouts[key] = FrameLayout.compile(frame)
        if layout is not None:
            self._layout = layout
            log.debug("%s: data frames of %d bytes read by one struct", self.port, layout.size)

    def _on_sample(self, sample: ImuSample, out: list, now_s: float | None) -> None:
        if sample.gap:
            out.append(Event("gap", "warning", f"MTi: {sample.gap} sample(s) lost before counter "
                                               f"{sample.packet_counter}", {"missing": sample.gap}))
        self._last_sample_s = time.monotonic() if now_s is None else now_s  # (the read's time: one clock call per read)
        if self._stalled:
            self._stalled = False
            out.append(Event("resumed", "info", "MTi stream resumed"))
        out.append(sample)

    def _reconfigure_after_wakeup(self, out: list) -> None:
        try:
            self.send(xm.WAKEUP_ACK)
            self.go_to_config()
            info = self.info
            if self.configure and info is not None:
                self.configure_outputs(info)
            self.go_to_measurement()
        except XsensError as exc:
            self.close()
            delay = self._schedule_retry(time.monotonic())
            out.append(Event("lost", "error", f"MTi restarted and could not be configured: {exc}; reconnecting",
                             {"retry_in_s": delay}))

    def _report_counts(self, now: float, out: list) -> None:
        b = self.builder
        corrupt = b.corrupt_frames - self._reported_corrupt
        implausible = b.implausible - self._reported_implausible
        if not (corrupt or implausible) or now - self._last_count_report_s < COUNT_REPORT_INTERVAL_S:
            return
        self._last_count_report_s = now
        if corrupt > 0:
            out.append(Event("corrupt_frames", "warning",
                             f"MTi: {corrupt} message(s) with a counter or clock that does not fit the elapsed time "
                             f"dropped as corrupt ({b.corrupt_frames} so far)", {"frames": corrupt}))
        if implausible > 0:
            per = ", ".join(f"{k} {v}" for k, v in b.implausible_by_sensor.items() if v)
            out.append(Event("implausible", "warning",
                             f"MTi: {implausible} sample(s) dropped: not finite (NaN/inf) or outside the sensor's "
                             f"range ({per} so far)", {"samples": implausible}))
        self._reported_corrupt = b.corrupt_frames
        self._reported_implausible = b.implausible

    def _check_stream(self, now: float, out: list) -> None:
        dropped = self.parser.bytes_dropped
        if dropped > self._reported_dropped:
            out.append(Event("corrupt", "warning", f"MTi stream: {dropped - self._reported_dropped} byte(s) "
                                                   f"outside valid frames ({self.parser.bad_checksums} bad "
                                                   "checksums so far)", {"bytes": dropped - self._reported_dropped}))
            self._reported_dropped = dropped
        b = self.builder
        if b.corrupt_frames != self._reported_corrupt or b.implausible != self._reported_implausible:
            self._report_counts(now, out)  # (only then: this runs once per read)
        if self._last_sample_s is None:
            return
        silent_s = now - self._last_sample_s
        if not self._stalled and silent_s > self.stall_timeout_s:
            self._stalled = True
            out.append(Event("stalled", "warning", f"MTi: no sample for {silent_s:.1f} s"))
        elif self._stalled and self.reconnect_after_stall_s and silent_s > self.reconnect_after_stall_s:
            # the port is there but the device says nothing: start it again from config mode
            self.close()
            self._schedule_retry(now)
            out.append(Event("lost", "error", f"MTi silent for {silent_s:.1f} s: reconnecting and "
                                              "configuring it again"))
