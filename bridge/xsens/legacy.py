"""Legacy MTData (MID 0x32) of the MTi / MTi-G generation (the thesis's device), MT0101P / xbus.md.

A legacy message carries no packet ids: its layout follows the configured OutputMode and OutputSettings.
``LegacyFormat(output_mode, output_settings)`` computes that layout once and decodes a message into the
same packet names as MTData2 (``Acceleration``, ``RateOfTurn``, ``MagneticField``, ``Quaternion`` …,
``StatusByte``, ``PacketCounter``), so ``samples.SampleBuilder`` treats both generations alike; it also
encodes, for the emulator. ``decode_configuration`` reads the 118-byte Configuration message that tells
a driver which mode and settings the device is in.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

from . import codec
from .messages import MTDATA
from .mtdata2 import FLOAT32, FP1220, FP1632, _encode_numbers, _number_decoder

# OutputMode bits
MODE_TEMPERATURE = 0x0001
MODE_CALIBRATED = 0x0002
MODE_ORIENTATION = 0x0004
MODE_AUXILIARY = 0x0008
MODE_POSITION = 0x0010
MODE_VELOCITY = 0x0020
MODE_STATUS = 0x0800
MODE_RAW_GPS = 0x1000
MODE_RAW = 0x4000

# OutputSettings fields
SETTINGS_SAMPLE_COUNTER = 0x1  # bits 0–1 timestamp: 1 sample counter, 2 UTC time (3: both)
SETTINGS_UTC_TIME = 0x2
SETTINGS_ORIENTATION_SHIFT = 2  # bits 2–3: 0 quaternion, 1 Euler, 2 matrix
SETTINGS_NO_ACC = 0x10
SETTINGS_NO_GYR = 0x20
SETTINGS_NO_MAG = 0x40
SETTINGS_FORMAT_SHIFT = 8  # bits 8–9: 0 float32, 1 fixed 12.20, 2 fixed 16.32
SETTINGS_NO_AIN1 = 0x400
SETTINGS_NO_AIN2 = 0x800
SETTINGS_NED = 0x80000000

TICKS_PER_S = 115200.0  # SetPeriod unit (MT0101P: period in 1/115200 s)
RAW_GPS_SIZE = 44
_UTC = struct.Struct(">IHBBBBBB")
_UTC_NAMES = ("ns", "year", "month", "day", "hour", "minute", "second", "flags")
_NUMBER_SIZE = {FLOAT32: 4, FP1220: 4, FP1632: 6}


@dataclass(frozen=True)
class LegacyFormat:
    """The layout of an MTData message for one OutputMode / OutputSettings pair."""

    output_mode: int
    output_settings: int
    fields: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        fmt = (self.output_settings >> SETTINGS_FORMAT_SHIFT) & 0x3
        if fmt not in _NUMBER_SIZE:
            raise ValueError(
                f"OutputSettings 0x{self.output_settings:08X}: number format {fmt} is not one of "
                "0 float32, 1 fixed 12.20, 2 fixed 16.32"
            )
        orient = (self.output_settings >> SETTINGS_ORIENTATION_SHIFT) & 0x3
        if orient == 3:
            raise ValueError(f"OutputSettings 0x{self.output_settings:08X}: orientation mode 3 is undefined")
        mode, st = self.output_mode, self.output_settings
        f: list[tuple[str, str, int]] = []  # (name, kind, count)
        if mode & MODE_RAW:
            f.append(("RawInertial", "raw10", 10))
        if mode & MODE_RAW_GPS:
            f.append(("RawGps", "bytes", RAW_GPS_SIZE))
        if mode & MODE_TEMPERATURE:
            f.append(("Temperature", "num", 1))
        if mode & MODE_CALIBRATED:
            if not st & SETTINGS_NO_ACC:
                f.append(("Acceleration", "num", 3))
            if not st & SETTINGS_NO_GYR:
                f.append(("RateOfTurn", "num", 3))
            if not st & SETTINGS_NO_MAG:
                f.append(("MagneticField", "num", 3))
        if mode & MODE_ORIENTATION:
            f.append((("Quaternion", "EulerAngles", "RotationMatrix")[orient], "num", (4, 3, 9)[orient]))
        if mode & MODE_AUXILIARY:
            n_ain = (not st & SETTINGS_NO_AIN1) + (not st & SETTINGS_NO_AIN2)
            if n_ain:
                f.append(("Auxiliary", "u16s", n_ain))
        if mode & MODE_POSITION:
            f.append(("Position", "position", 3))
        if mode & MODE_VELOCITY:
            f.append(("VelocityXYZ", "num", 3))
        if mode & MODE_STATUS:
            f.append(("StatusByte", "u8", 1))
        if st & SETTINGS_SAMPLE_COUNTER:
            f.append(("PacketCounter", "u16", 1))
        if st & SETTINGS_UTC_TIME:
            f.append(("UtcTime", "utc", 1))
        size = _NUMBER_SIZE[fmt]
        compiled = []
        offset = 0
        for name, kind, count in f:
            if kind in ("num", "position"):
                n = size * count
                compiled.append((name, kind, count, offset, _number_decoder(fmt, count, n)))
            elif kind == "raw10":
                n = 20
                compiled.append((name, kind, count, offset, struct.Struct(">10H").unpack_from))
            elif kind == "bytes":
                n = count
                compiled.append((name, kind, count, offset, None))
            elif kind == "u16s":
                n = 2 * count
                compiled.append((name, kind, count, offset, struct.Struct(f">{count}H").unpack_from))
            elif kind == "u8":
                n = 1
                compiled.append((name, kind, count, offset, None))
            elif kind == "u16":
                n = 2
                compiled.append((name, kind, count, offset, struct.Struct(">H").unpack_from))
            else:  # utc
                n = _UTC.size
                compiled.append((name, kind, count, offset, _UTC.unpack_from))
            offset += n
        object.__setattr__(self, "fields", tuple(compiled))
        object.__setattr__(self, "_length", offset)
        object.__setattr__(self, "_fmt", fmt)

    @property
    def data_length(self) -> int:
        """Bytes of one MTData message in this layout."""
        return self._length  # type: ignore[attr-defined]

    @property
    def ned(self) -> bool:
        return bool(self.output_settings & SETTINGS_NED)

    def decode(self, data: bytes) -> dict[str, Any]:
        if len(data) != self._length:  # type: ignore[attr-defined]
            raise ValueError(
                f"MTData of {len(data)} bytes, but OutputMode 0x{self.output_mode:04X} / OutputSettings "
                f"0x{self.output_settings:08X} make {self._length}: the device's configuration differs from "
                "the one assumed; read it with ReqConfiguration"  # type: ignore[attr-defined]
            )
        out: dict[str, Any] = {}
        for name, kind, count, off, fn in self.fields:
            if kind == "num":
                out[name] = fn(data, off)
            elif kind == "position":
                lat, lon, alt = fn(data, off)
                out["LatLon"] = {"lat": lat, "lon": lon}
                out["AltitudeEllipsoid"] = alt
            elif kind == "raw10":
                v = fn(data, off)
                out[name] = {"acc": v[0:3], "gyr": v[3:6], "mag": v[6:9], "temp": v[9]}
            elif kind == "bytes":
                out[name] = bytes(data[off : off + count])
            elif kind == "u16s":
                out[name] = fn(data, off)
            elif kind == "u8":
                out[name] = data[off]
            elif kind == "u16":
                out[name] = fn(data, off)[0]
            else:
                out[name] = dict(zip(_UTC_NAMES, fn(data, off)))
        return out

    def encode(self, values: dict[str, Any]) -> bytes:
        """MTData data from packet values (the inverse of ``decode``); a missing field raises KeyError."""
        out = bytearray()
        fmt = self._fmt  # type: ignore[attr-defined]
        for name, kind, count, _off, _fn in self.fields:
            if kind == "num":
                out += _encode_numbers(fmt, values[name], count)
            elif kind == "position":
                ll = values["LatLon"]
                out += _encode_numbers(fmt, (ll["lat"], ll["lon"], values["AltitudeEllipsoid"]), 3)
            elif kind == "raw10":
                v = values[name]
                out += struct.pack(">10H", *v["acc"], *v["gyr"], *v["mag"], v["temp"])
            elif kind == "bytes":
                b = bytes(values[name])
                if len(b) != count:
                    raise ValueError(f"{name}: {len(b)} bytes, expected {count}")
                out += b
            elif kind == "u16s":
                out += struct.pack(f">{count}H", *values[name])
            elif kind == "u8":
                out.append(values[name])
            elif kind == "u16":
                out += struct.pack(">H", values[name])
            else:
                v = values[name]
                out += _UTC.pack(*(v[k] for k in _UTC_NAMES))
        return bytes(out)

    def encode_frame(self, values: dict[str, Any]) -> bytes:
        return codec.encode(MTDATA, self.encode(values))


# what the session configures on a legacy device: calibrated data + status, float32, sample counter
IMU_OUTPUT_MODE = MODE_CALIBRATED | MODE_STATUS
IMU_OUTPUT_SETTINGS = SETTINGS_SAMPLE_COUNTER


PERIOD_TICKS_RANGE = (225, 0xFFFF)  # SetPeriod values an MTi / MTi-G accepts: 512 Hz … 1.76 Hz


def period_ticks(rate_hz: float) -> int:
    """SetPeriod value for an output rate (u16 ticks of 1/115200 s)."""
    ticks = round(TICKS_PER_S / rate_hz)
    lo, hi = PERIOD_TICKS_RANGE
    if not lo <= ticks <= hi:
        raise ValueError(f"output rate {rate_hz} Hz is outside what a legacy MTi supports (1.76 to 512 Hz)")
    return ticks


# Configuration (MID 0x0D), 118 bytes (MT0101P, "Configuration"): the offsets of what a driver needs
_CONFIG = struct.Struct(">IHHHHI8s8s64sH" + "IHHI8s")
CONFIGURATION_SIZE = _CONFIG.size  # 118


def decode_configuration(data: bytes) -> dict[str, int]:
    if len(data) < CONFIGURATION_SIZE:
        raise ValueError(f"Configuration of {len(data)} bytes: expected {CONFIGURATION_SIZE}")
    (master_id, period, skip, _sync_mode, _sync_skip, _sync_offset, _date, _time, _res, num_devices,
     device_id, data_length, output_mode, output_settings, _res2) = _CONFIG.unpack_from(data, 0)
    return {
        "master_device_id": master_id, "period_ticks": period, "skip_factor": skip,
        "num_devices": num_devices, "device_id": device_id, "data_length": data_length,
        "output_mode": output_mode, "output_settings": output_settings,
    }


def encode_configuration(device_id: int, period: int, output_mode: int, output_settings: int,
                         data_length: int, skip_factor: int = 0) -> bytes:
    return _CONFIG.pack(device_id, period, skip_factor, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 64, 1,
                        device_id, data_length, output_mode, output_settings, b"\0" * 8)

