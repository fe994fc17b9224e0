"""Raw Xsens MTi byte streams (``.bin``: the bytes read from the serial port, e.g. ``acf-bridge run --record``).

The stream is cut into XBus frames and each data frame decoded by ``bridge.xsens.stream`` (the driver's own
codec and time base, which the emulator's raw replay uses too, so that a recording loads exactly as the
daemon would read it):

- MTData2 (MID 0x36, MTi 1/10/100/600 families): a frame becomes a sample when it carries ``Acceleration``
  and ``RateOfTurn`` (or their ``HR`` variants); time from ``SampleTimeFine`` (10 kHz ticks, a u32 that
  wraps every 4.97 days: unwrapped; a clock going back means the device restarted, and time then continues
  one sample period later);
- legacy MTData (MID 0x32, the thesis's MTi / MTi-G): its layout follows the device's OutputMode and
  OutputSettings, read from the Configuration message (MID 0x0D) the stream must hold (a recording started
  with the daemon has it: the driver asks for it); time from the sample counter and the configured period.

``MagneticField`` (arbitrary units, about 1 at calibration) is NaN where absent. The MTi's sensor frame has z
up, so the mounting is ``MOUNTING_Z_UP``. The device's own orientation output (``Quaternion``, else
``EulerAngles``), when recorded, is the reference, converted to NED from the earth frame its data id names
(MTData2) or the NED bit of OutputSettings (legacy: NED, else the legacy default X north, Y west, Z up). It is
the MTi's Kalman filter, the thesis's baseline, not a ground truth.

Lost samples (``meta["packet_counter_gaps"]``) are judged by the driver's own rule
(``bridge.xsens.samples.SampleBuilder.continuity_holds``), over every data message's packet counter (IMU or
not: a GNSS-only message takes a count too): a counter jump the elapsed device time cannot explain
(backwards while the clock goes on, or more counts than the time allows) is a corrupt frame
(``meta["corrupt_frames"]``), not a loss. The frames stay in the recording; only the count changes.

The bytes are kept in ``raw_bytes`` so that the emulator can replay them as recorded, with each frame's byte
span in ``meta["frame_spans"]`` so that ``Recording.slice`` can keep the bytes of its window.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from bridge.xsens import mtdata2, stream
from bridge.xsens.messages import MTDATA, MTDATA2
from bridge.xsens.samples import SampleBuilder
from estimators.rotations import MOUNTING_Z_UP, enu_to_ned_quat, euler_to_quat, quat_mul
from sitl.loaders import Recording, RecordingError

log = logging.getLogger(__name__)

Q_NED_FROM_NWU = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about north: NWU → NED
NAN3 = (np.nan,) * 3
NAN4 = (np.nan,) * 4


def _ref_to_ned(q: np.ndarray, coord: int) -> np.ndarray:
    if coord == mtdata2.NED:
        return q
    if coord == mtdata2.NWU:
        return quat_mul(Q_NED_FROM_NWU, q)
    return enu_to_ned_quat(q)


def _orientation(values: dict, coord: int) -> tuple[tuple, str | None]:
    """The device's orientation output as a NED quaternion, and which packet it came from."""
    if "Quaternion" in values:
        return tuple(_ref_to_ned(np.asarray(values["Quaternion"], dtype=np.float64), coord)), "Quaternion"
    if "EulerAngles" in values:
        # Xsens Euler angles: ZYX, degrees, of the sensor relative to the earth frame of the output
        q_earth = euler_to_quat(np.deg2rad(np.asarray(values["EulerAngles"], dtype=np.float64)))
        return tuple(_ref_to_ned(q_earth, coord)), "EulerAngles"
    return NAN4, None


def counter_gaps(continuity, rate_hz: float) -> tuple[int, int]:
    """(samples lost, corrupt frames) from (packet counter, SampleTimeFine or None, IMU?) per data message,
    by the driver's rule: ``SampleBuilder.continuity_holds``, the elapsed time from the device clock."""
    judge = SampleBuilder(rate_hz=rate_hz if np.isfinite(rate_hz) and rate_hz > 0 else None)
    for counter, ticks, imu in continuity:
        judge.continuity_holds(counter, ticks, imu, None)
    return judge.missing, judge.corrupt_frames


def load_xsens(path: Path) -> Recording:
    """Decode an MTi byte stream into a Recording (keeping the bytes for replay)."""
    raw = path.read_bytes()
    ticks: list[int] = []
    gyr: list[tuple] = []
    acc: list[tuple] = []
    mag: list[tuple] = []
    ref: list[tuple] = []
    counters: list[int] = []
    status: list[int] = []
    ref_kind = None
    skipped = legacy_unknown = 0
    legacy_period_s = None
    kinds: set[str] = set()
    spans: list[tuple[int, int, int]] = []  # start byte, end byte, sample index (−1: no sample)
    n_frames = 0
    continuity: list[tuple[int, int | None, bool]] = []  # (packet counter, SampleTimeFine, IMU?) per data message
    for msg in stream.messages(raw):
        n_frames += 1
        if msg.start >= 0:
            spans.append((msg.start, msg.end, -1))
        mid = msg.frame.mid
        if mid not in (MTDATA, MTDATA2):
            continue
        values = msg.packets
        if values is None:
            if mid == MTDATA and msg.legacy is None:
                legacy_unknown += 1
            else:
                skipped += 1
            continue
        acc_gyr = stream.inertial(values)
        if "PacketCounter" in values:
            continuity.append((int(values["PacketCounter"]), values.get("SampleTimeFine"), acc_gyr is not None))
        if mid == MTDATA2 and "SampleTimeFine" not in values:
            skipped += 1
            continue
        if mid == MTDATA:
            legacy_period_s = msg.legacy_period_s
        if acc_gyr is None:
            skipped += 1
            continue
        if msg.start >= 0:
            spans[-1] = (spans[-1][0], spans[-1][1], len(gyr))
        kinds.add("MTData2" if mid == MTDATA2 else "MTData")
        ticks.append(int(values.get("SampleTimeFine", -1)))
        acc.append(tuple(acc_gyr[0]))
        gyr.append(tuple(acc_gyr[1]))
        mag.append(tuple(values["MagneticField"]) if "MagneticField" in values else NAN3)
        counters.append(int(values.get("PacketCounter", -1)))
        status.append(int(values.get("StatusWord", values.get("StatusByte", 0))))
        q, kind = _orientation(values, msg.coord)
        ref_kind = ref_kind or kind
        ref.append(q)
    frames_count = n_frames
    parser_dropped = len(raw) - sum(b - a for a, b, _ in spans)
    if not gyr:
        if legacy_unknown:
            raise RecordingError(
                f"{path}: {legacy_unknown} legacy MTData (0x32) frames but no Configuration (0x0D) message telling "
                "their layout; record from the daemon's start (it asks the device for its configuration), or "
                "switch the device to MTData2 output"
            )
        raise RecordingError(
            f"{path}: no data frame with time, Acceleration and RateOfTurn among {frames_count} frame(s) "
            f"({parser_dropped} byte(s) outside frames); configure the MTi to output SampleTimeFine, "
            "Acceleration and RateOfTurn (acf-bridge xsens info shows the output configuration)"
        )
    if len(kinds) > 1:
        raise RecordingError(f"{path}: the stream mixes MTData2 and legacy MTData samples; split it per device mode")
    cnt = np.asarray(counters, dtype=np.int64)
    tick_arr = np.asarray(ticks, dtype=np.int64)
    if (tick_arr >= 0).all():
        t_s = stream.unwrap_ticks(tick_arr)
        t0_s = float(tick_arr[0] / stream.TICKS_PER_S)
        time_source = "SampleTimeFine"
    elif (cnt >= 0).all() and legacy_period_s:
        steps = np.diff(cnt) % stream.COUNTER_MODULUS
        steps[steps == 0] = 1  # a repeated counter: keep time moving; it is reported as a duplicate below
        t_s = np.concatenate(([0.0], np.cumsum(steps) * legacy_period_s))
        t0_s = 0.0
        time_source = "sample counter × configured period"
    else:
        raise RecordingError(
            f"{path}: the samples carry neither SampleTimeFine nor a sample counter with a known period; "
            "configure the device to output SampleTimeFine (MTData2) or the sample counter (legacy)"
        )
    keep = np.concatenate(([True], np.diff(t_s) > 0))
    if not keep.all():
        log.warning("%s: dropped %d frame(s) repeating the previous sample time", path, int((~keep).sum()))
    dt = np.diff(t_s[keep])
    rate_hz = float(np.round(1.0 / np.median(dt), 3)) if dt.size else float("nan")
    gaps, corrupt = counter_gaps(continuity, rate_hz)
    if corrupt:
        log.warning("%s: %d frame(s) carry a packet counter the elapsed device time cannot explain: counted as "
                    "corrupt, not as lost samples", path, corrupt)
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
        ref_quat_wxyz=np.asarray(ref, dtype=np.float64)[keep] if ref_kind else None,
        movement=None,
        rate_hz=rate_hz,
        raw_bytes=raw,
        meta={
            "format": "xsens",
            "message": kinds.pop(),
            "time_source": time_source,
            "t0_s": t0_s,
            "reference": f"MTi {ref_kind} (the device's own filter)" if ref_kind else None,
            "frames": frames_count,
            "frames_without_imu": skipped,
            "bytes_dropped": parser_dropped,
            "packet_counter_gaps": gaps,
            "corrupt_frames": corrupt,
            "packet_counter": cnt[keep],
            "status_word": np.asarray(status, dtype=np.int64)[keep],
            "frame_spans": frame_spans,
        },
    )
