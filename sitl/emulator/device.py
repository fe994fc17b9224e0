"""The emulated MTi's identity and its state machine (MT0101P, "communication flow"):

- power-up: WakeUp once a reader has the port open (so that opening, which flushes the input, does not
  swallow it); a WakeUpAck within ``wakeup_window_s`` keeps it in config mode, otherwise it measures with
  its stored configuration, as a real MTi does;
- config mode: GoToConfig, ReqDID, ReqProductCode, ReqFWRev, SetOutputConfiguration (MTData2 devices) or
  SetOutputMode / SetOutputSettings / SetPeriod / SetOutputSkipFactor / ReqConfiguration (legacy), SetBaudrate
  (applied at the next Reset, as on the device), GoToMeasurement, Reset; an Error (message invalid,
  parameter invalid, baud rate, period) for what a device would refuse.

``DeviceBehaviour`` is the ``Emulator``'s part that answers the driver; it uses the emulator's ``_send``,
``_event`` and its configuration fields.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from bridge.xsens import codec, legacy, messages as xm, mtdata2

WAKEUP_DELAY_S = 0.05  # between a reader opening the port and the WakeUp
LEGACY_MAX_RATE_HZ = 512.0

# what a device outputs before the driver configures it (PacketCounter, SampleTimeFine: every sample)
DEFAULT_OUTPUTS = (
    (mtdata2.PACKET_COUNTER, mtdata2.EVERY_SAMPLE), (mtdata2.SAMPLE_TIME_FINE, mtdata2.EVERY_SAMPLE),
    (mtdata2.STATUS_WORD, mtdata2.EVERY_SAMPLE), (mtdata2.ACCELERATION, 100), (mtdata2.RATE_OF_TURN, 100),
    (mtdata2.MAGNETIC_FIELD, 100),
)


@dataclass
class DeviceProfile:
    """What the emulated device says it is."""

    device_id: int = 0x03782A5B
    product_code: str = "MTi-680G"  # a 600-series MTi: ±2000 °/s, the range gyr_range_rad_s says and recordings need
    firmware: tuple = (1, 8, 2, 47, 53476)  # major, minor, revision, build, svn
    legacy: bool = False  # an MTi / MTi-G of the thesis's generation: MTData 0x32, OutputMode/Settings
    max_rate_hz: float = 400.0
    acc_range_m_s2: float = 160.0  # ±16 g: beyond, the value is clipped and StatusWord flags it
    gyr_range_rad_s: float = math.radians(2000.0)

    @classmethod
    def legacy_mti(cls) -> "DeviceProfile":
        return cls(device_id=0x00500B3C, product_code="MTi-28A53G35", firmware=(2, 5, 1), legacy=True,
                   max_rate_hz=LEGACY_MAX_RATE_HZ)


class DeviceBehaviour:
    """The device side of the protocol, mixed into ``Emulator``."""

    def _error(self, code: int) -> None:
        self._send(xm.ERROR, bytes((code,)))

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
        if self._wake_deadline is None:
            if not self._line.reader_present():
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
            self._error(self._error_on.pop(mid))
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
            self._error(xm.ERR_MESSAGE_INVALID)  # not valid in measurement mode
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
                self._error(xm.ERR_BAUDRATE_INVALID)
        elif mid == xm.SET_OUTPUT_CONFIGURATION and not dev.legacy:
            self._set_output_configuration(data)
        elif dev.legacy and mid in (xm.SET_OUTPUT_MODE, xm.SET_OUTPUT_SETTINGS, xm.SET_PERIOD,
                                    xm.SET_OUTPUT_SKIP_FACTOR, xm.CONFIGURATION_REQ):
            self._legacy_config(mid, data)
        else:
            self._error(xm.ERR_MESSAGE_INVALID)

    def _set_output_configuration(self, data: bytes) -> None:
        if not data:
            self._send(xm.SET_OUTPUT_CONFIGURATION_ACK, xm.encode_output_configuration(self.outputs))
            return
        if len(data) % 4:
            self._error(xm.ERR_MESSAGE_INVALID)
            return
        entries = xm.decode_output_configuration(data)
        for did, rate in entries:
            if did & mtdata2.GROUP_MASK not in mtdata2.PACKETS or not (
                    rate == mtdata2.EVERY_SAMPLE or 0 < rate <= self.device.max_rate_hz):
                self._error(xm.ERR_PARAMETER_INVALID)
                self._event("config_refused", data_id=did, rate=rate)
                return
        self.outputs = entries
        rates = [r for did, r in entries if r != mtdata2.EVERY_SAMPLE]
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
            self._error(xm.ERR_MESSAGE_INVALID)
            return
        value = int.from_bytes(data, "big")
        if mid == xm.SET_OUTPUT_MODE:
            self.output_mode = value
        elif mid == xm.SET_OUTPUT_SETTINGS:
            try:
                legacy.LegacyFormat(self.output_mode, value)
            except ValueError:
                self._error(xm.ERR_PARAMETER_INVALID)
                return
            self.output_settings = value
        elif mid == xm.SET_PERIOD:
            lo, hi = legacy.PERIOD_TICKS_RANGE
            if not lo <= value <= hi:
                self._error(xm.ERR_PERIOD_INVALID)
                return
            self.period_ticks = value
            self.rate_hz = legacy.TICKS_PER_S / value
        else:
            self.skip_factor = value
        self._send(mid + 1)

    def _become_legacy(self, cfg: dict) -> None:
        """A recorded legacy stream: answer as the legacy device that produced it."""
        if not self.device.legacy:
            self.device = DeviceProfile.legacy_mti()
            self.device.device_id = cfg["device_id"] or self.device.device_id
        self.output_mode, self.output_settings = cfg["output_mode"], cfg["output_settings"]
        self.period_ticks, self.skip_factor = cfg["period_ticks"], cfg["skip_factor"]
        self.rate_hz = legacy.TICKS_PER_S / cfg["period_ticks"] / (cfg["skip_factor"] + 1)
