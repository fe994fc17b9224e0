"""Raw Xsens MTi byte streams (``.bin``: the bytes read from the serial port in measurement mode).

The stream is cut into XBus frames and each MTData2 (MID 0x36) frame decoded by ``bridge.xsens`` (the
driver's own codec, so that a recording loads exactly as the daemon would read it). A frame becomes a sample
when it carries ``Acceleration`` and ``RateOfTurn`` (sensor frame, m/s² and rad/s); ``MagneticField``
(arbitrary units, about 1 at calibration) is NaN where absent. Time comes from ``SampleTimeFine``
(10 kHz ticks, a u32 that wraps every 4.97 days; unwrapped here). The MTi's sensor frame has z up, so the
mounting is ``MOUNTING_Z_UP``. The device's own orientation output (``Quaternion``, or else
``EulerAngles``), when recorded, is the reference (converted to NED from the coordinate system its data id
names): it is the MTi's Kalman filter, the thesis's baseline, not a ground truth.

The bytes themselves are kept in ``raw_bytes`` so that the emulator can replay them as recorded.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from bridge.xsens import codec, mtdata2
from bridge.xsens.messages import MTDATA, MTDATA2
from estimators.rotations import MOUNTING_Z_UP, enu_to_ned_quat, euler_to_quat, quat_mul
from sitl.loaders import Recording, RecordingError

log = logging.getLogger(__name__)

TICK_S = 1e-4  # SampleTimeFine counts 10 kHz ticks (xbus.md)
Q_NED_FROM_NWU = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about north: NWU → NED


def _ref_to_ned(q: np.ndarray, coord: int) -> np.ndarray:
    if coord == mtdata2.NED:
        return q
    if coord == mtdata2.NWU:
        return quat_mul(Q_NED_FROM_NWU, q)
    return enu_to_ned_quat(q)


def load_xsens(path: Path) -> Recording:
    """Decode an MTi byte stream into a Recording (keeping the bytes for replay)."""
    raw = path.read_bytes()
    parser = codec.FrameParser(bid=None)
    frames = parser.feed(raw)
    t_ticks: list[int] = []
    gyr: list[tuple] = []
    acc: list[tuple] = []
    mag: list[tuple] = []
    ref: list[tuple] = []
    counters: list[int] = []
    status: list[int] = []
    ref_kind = None
    skipped = legacy = 0
    # byte span of every frame in the stream, and the sample it became (−1: none), so that a slice of the
    # recording can keep the bytes of its window (Recording.slice)
    spans: list[tuple[int, int, int]] = []
    pos = 0
    nan3 = (np.nan,) * 3
    nan4 = (np.nan,) * 4
    for frame in frames:
        wire = codec.encode_frame(frame)
        start = raw.find(wire, pos)
        if start >= 0:
            pos = start + len(wire)
            spans.append((start, pos, -1))
        if frame.mid == MTDATA:
            legacy += 1
            continue
        if frame.mid != MTDATA2:
            continue
        packets = mtdata2.parse(frame.data)
        values = {p.name: p.value for p in packets}
        if "Acceleration" not in values or "RateOfTurn" not in values or "SampleTimeFine" not in values:
            skipped += 1
            continue
        if start >= 0:
            spans[-1] = (spans[-1][0], spans[-1][1], len(t_ticks))
        t_ticks.append(int(values["SampleTimeFine"]))
        acc.append(tuple(values["Acceleration"]))
        gyr.append(tuple(values["RateOfTurn"]))
        mag.append(tuple(values["MagneticField"]) if "MagneticField" in values else nan3)
        counters.append(int(values.get("PacketCounter", -1)))
        status.append(int(values.get("StatusWord", values.get("StatusByte", 0))))
        q = nan4
        for p in packets:
            if p.name == "Quaternion":
                q = tuple(_ref_to_ned(np.asarray(p.value, dtype=np.float64), mtdata2.coordinate_system(p.data_id)))
                ref_kind = "Quaternion"
                break
            if p.name == "EulerAngles":
                # Xsens Euler angles: ZYX, degrees, of the sensor relative to the id's earth frame.
                q_earth = euler_to_quat(np.deg2rad(np.asarray(p.value, dtype=np.float64)))
                q = tuple(_ref_to_ned(q_earth, mtdata2.coordinate_system(p.data_id)))
                ref_kind = ref_kind or "EulerAngles"
        ref.append(q)
    if legacy and not t_ticks:
        raise RecordingError(
            f"{path}: the stream holds {legacy} legacy MTData (0x32) frames, which cannot be decoded without "
            "the device's output settings; record it in MTData2 mode (SetOutputConfiguration) instead"
        )
    if not t_ticks:
        raise RecordingError(
            f"{path}: no MTData2 frame with SampleTimeFine, Acceleration and RateOfTurn among {len(frames)} "
            f"frame(s) ({parser.bytes_dropped} byte(s) outside frames); configure the MTi to output those "
            "packets (acf-bridge xsens info shows the output configuration)"
        )
    ticks = np.asarray(t_ticks, dtype=np.int64)
    dticks = np.diff(ticks) % (1 << 32)  # u32 wrap of SampleTimeFine
    t_s = np.concatenate(([0.0], np.cumsum(dticks) * TICK_S))
    keep = np.concatenate(([True], dticks > 0))
    if not keep.all():
        log.warning("%s: dropped %d frame(s) repeating the previous SampleTimeFine", path, int((~keep).sum()))
    gaps = 0
    cnt = np.asarray(counters, dtype=np.int64)
    if (cnt >= 0).all() and cnt.size > 1:
        gaps = int(((np.diff(cnt) % (1 << 16)) - 1).clip(min=0).sum())
    rate_hz = float(np.round(1.0 / (np.median(dticks[dticks > 0]) * TICK_S), 3)) if (dticks > 0).any() else float("nan")
    ref_arr = np.asarray(ref, dtype=np.float64)[keep]
    # renumber the spans' samples after dropping repeated times
    new_index = np.cumsum(keep) - 1
    frame_spans = np.array([(a, b, new_index[i] if i >= 0 and keep[i] else -1) for a, b, i in spans],
                           dtype=np.int64).reshape(-1, 3)
    has_mag = any(np.isfinite(m[0]) for m in mag)
    return Recording(
        name=f"{path.parent.name}_{path.stem}" if path.parent.name else path.stem,
        t_s=t_s[keep],
        gyr_rad_s=np.asarray(gyr, dtype=np.float64)[keep],
        acc_m_s2=np.asarray(acc, dtype=np.float64)[keep],
        mag=np.asarray(mag, dtype=np.float64)[keep],
        mag_unit="a.u." if has_mag else "",
        q_body_from_sensor=MOUNTING_Z_UP,
        ref_quat_wxyz=ref_arr if ref_kind else None,
        movement=None,
        rate_hz=rate_hz,
        raw_bytes=raw,
        meta={
            "format": "xsens",
            "t0_s": float(ticks[0] * TICK_S),
            "reference": f"MTi {ref_kind} (the device's own filter)" if ref_kind else None,
            "frames": len(frames),
            "frames_without_imu": skipped,
            "legacy_frames": legacy,
            "bytes_dropped": parser.bytes_dropped,
            "packet_counter_gaps": gaps,
            "packet_counter": cnt[keep],
            "status_word": np.asarray(status, dtype=np.int64)[keep],
            "frame_spans": frame_spans,  # (frames, 3): start byte, end byte, sample index or −1
        },
    )
