"""What the emulated MTi sends: one sensor-frame sample as an MTData2 frame for the configured outputs (or
as legacy MTData for the configured OutputMode / OutputSettings), clipped at the device's ranges with the
StatusWord clipping bits set; and the two edits of recorded frames (a sign error, a later loop's counter
and clock). The packet ids and the encoders are ``bridge.xsens``'s."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from bridge.xsens import codec, legacy, messages as xm, mtdata2
from bridge.xsens.stream import STF_MODULUS, TICKS_PER_S, COUNTER_MODULUS

_CLIP_ACC_BIT0, _CLIP_GYR_BIT0 = 8, 11  # StatusWord bits 8–10: acc x/y/z clipped, 11–13: gyr x/y/z
_TEMPERATURE_C = 25.0
_OK = mtdata2.STATUS_SELFTEST_OK_FILTER_VALID


def clip(acc, gyr, acc_range_m_s2: float, gyr_range_rad_s: float) -> tuple[tuple, tuple, int]:
    """Saturate at the device's ranges; returns the StatusWord clipping bits that say so."""
    flags = 0
    acc_out, gyr_out = [], []
    for k, v in enumerate(acc):
        if abs(v) > acc_range_m_s2:
            flags |= 1 << (_CLIP_ACC_BIT0 + k)
            v = math.copysign(acc_range_m_s2, v)
        acc_out.append(v)
    for k, v in enumerate(gyr):
        if abs(v) > gyr_range_rad_s:
            flags |= 1 << (_CLIP_GYR_BIT0 + k)
            v = math.copysign(gyr_range_rad_s, v)
        gyr_out.append(v)
    return tuple(acc_out), tuple(gyr_out), flags


def field_to_au(mag, unit: str) -> np.ndarray:
    """A recording's magnetic field in the MTi's arbitrary units: normalised to the field where the MTi was
    calibrated, so that the local earth field reads about 1 (the driver's plausibility limit is ±8 G over
    the weakest earth field, about 40 a.u.). An MTi is calibrated where it is used, so a field in µT or gauss
    is divided by its own median strength; "a.u." and an absent field (NaN) pass unchanged. Sent as µT, the
    earth's 49 µT would read 49 a.u.: beyond the limit on the axis the field lies along, and dropped."""
    mag = np.asarray(mag, dtype=float)
    if unit in ("a.u.", "") or mag.size == 0:
        return mag
    norm = np.linalg.norm(mag.reshape(-1, 3), axis=1)
    norm = norm[np.isfinite(norm) & (norm > 0)]
    return mag / float(np.median(norm)) if norm.size else mag


def quat_in(did: int, q_ned) -> tuple:
    """The reference (NED from sensor) in the coordinate system the data id asks for."""
    from estimators.rotations import ned_to_enu_quat, quat_mul

    q = np.asarray(q_ned, dtype=float)
    coord = mtdata2.coordinate_system(did)
    if coord == mtdata2.ENU:
        q = ned_to_enu_quat(q)
    elif coord == mtdata2.NWU:
        q = quat_mul(np.array([0.0, 1.0, 0.0, 0.0]), q)  # 180° about north: NED -> NWU
    return tuple(float(v) for v in q)


def sample_packets(outputs, rate_hz: float, counter: int, ticks: int, gyr, acc, mag, quat_ned,
                   clip_flags: int) -> list[tuple[int, Any]]:
    """MTData2 packets of one sample for the configured ``outputs`` ((data id, rate) pairs); packets
    configured at a lower rate go out on every n-th frame (n from ``counter``)."""
    g = mtdata2
    out = []
    for did, rate in outputs:
        group = did & g.GROUP_MASK
        if rate != g.EVERY_SAMPLE and rate < rate_hz and counter % max(1, round(rate_hz / rate)):
            continue
        if group == g.PACKET_COUNTER:
            out.append((did, counter % COUNTER_MODULUS))
        elif group == g.SAMPLE_TIME_FINE:
            out.append((did, ticks))
        elif group == g.SAMPLE_TIME_COARSE:
            out.append((did, int(ticks // TICKS_PER_S)))
        elif group == g.STATUS_WORD:
            out.append((did, _OK | clip_flags))
        elif group == g.STATUS_BYTE:
            out.append((did, _OK))
        elif group in (g.ACCELERATION, g.ACCELERATION_HR):
            out.append((did, acc))
        elif group in (g.RATE_OF_TURN, g.RATE_OF_TURN_HR):
            out.append((did, gyr))
        elif group == g.MAGNETIC_FIELD and mag is not None and all(math.isfinite(v) for v in mag):
            out.append((did, mag))
        elif group == g.TEMPERATURE:
            out.append((did, _TEMPERATURE_C))
        elif group == g.QUATERNION and quat_ned is not None and all(math.isfinite(v) for v in quat_ned):
            out.append((did, quat_in(did, quat_ned)))
    return out


def ticks_at(stf0: int, t_s: float) -> int:
    """The SampleTimeFine of recording time ``t_s`` for a clock that started at ``stf0``."""
    return (stf0 + int(round(t_s * TICKS_PER_S))) % STF_MODULUS


def legacy_frame(fmt: legacy.LegacyFormat, counter: int, gyr, acc, mag) -> bytes:
    """A legacy MTData frame in the layout ``fmt``, the fields the emulator does not model at rest values."""
    nan_mag = mag is None or not all(math.isfinite(v) for v in mag)
    values = {
        "RawInertial": {"acc": (0, 0, 0), "gyr": (0, 0, 0), "mag": (0, 0, 0), "temp": 0},
        "RawGps": bytes(legacy.RAW_GPS_SIZE), "Temperature": _TEMPERATURE_C, "Acceleration": acc,
        "RateOfTurn": gyr, "MagneticField": (0.0, 0.0, 0.0) if nan_mag else mag,
        "Quaternion": (1.0, 0.0, 0.0, 0.0), "EulerAngles": (0.0, 0.0, 0.0),
        "RotationMatrix": (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0), "Auxiliary": (0, 0),
        "LatLon": {"lat": 0.0, "lon": 0.0}, "AltitudeEllipsoid": 0.0, "VelocityXYZ": (0.0, 0.0, 0.0),
        "StatusByte": _OK, "PacketCounter": counter % COUNTER_MODULUS,
        "UtcTime": {"ns": 0, "year": 2026, "month": 1, "day": 1, "hour": 0, "minute": 0, "second": 0, "flags": 0},
    }
    aux = next((f[2] for f in fmt.fields if f[0] == "Auxiliary"), None)
    if aux is not None:
        values["Auxiliary"] = (0,) * aux
    return fmt.encode_frame(values)


def flip(signs: dict[str, list[float]], gyr, acc, mag):
    """The sign error of ``Faults.flip_axes`` applied to one sample (the sensor frame, as sent)."""
    gyr = [v * s for v, s in zip(gyr, signs["gyr"])]
    acc = [v * s for v, s in zip(acc, signs["acc"])]
    if mag is not None:
        mag = [v * s for v, s in zip(mag, signs["mag"])]
    return gyr, acc, mag


def flip_recorded(frame: bytes, signs: dict[str, list[float]]) -> bytes:
    """A recorded MTData2 frame with the sign error of ``Faults.flip_axes`` in its inertial packets."""
    f = codec.decode(frame)
    if f.mid != xm.MTDATA2:
        return frame
    g = mtdata2
    by_group = {g.RATE_OF_TURN: signs["gyr"], g.RATE_OF_TURN_HR: signs["gyr"], g.ACCELERATION: signs["acc"],
                g.ACCELERATION_HR: signs["acc"], g.MAGNETIC_FIELD: signs["mag"]}
    packets = []
    for p in g.parse(f.data):
        s = by_group.get(p.data_id & g.GROUP_MASK)
        if s is not None and isinstance(p.value, tuple) and len(p.value) == 3:
            p = p._replace(value=tuple(v * k for v, k in zip(p.value, s)))
        packets.append(p)
    return g.encode_frame(packets)


def continue_recorded(frame: bytes, loops: int, counter_span: int, ticks_span: int) -> bytes:
    """A recorded MTData2 frame on a later loop: counter and SampleTimeFine moved on, so the stream stays
    continuous (a loop is not a device restart)."""
    f = codec.decode(frame)
    packets = []
    for p in mtdata2.parse(f.data):
        group = p.data_id & mtdata2.GROUP_MASK
        if group == mtdata2.PACKET_COUNTER:
            p = p._replace(value=(p.value + loops * counter_span) % COUNTER_MODULUS)
        elif group == mtdata2.SAMPLE_TIME_FINE:
            p = p._replace(value=(p.value + loops * ticks_span) % STF_MODULUS)
        packets.append(p)
    return mtdata2.encode_frame(packets)
