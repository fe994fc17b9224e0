"""PX4 ULog flight logs, read with pyulog (the format's reference reader).

- IMU time base: ``sensor_combined.timestamp`` (µs since boot); gyro ``gyro_rad[0..2]`` (rad/s) and
  accelerometer ``accelerometer_m_s2[0..2]`` (m/s²), both in PX4's FRD body frame, so the mounting is the
  identity. The first instance (multi_id 0) is used.
- Magnetometer (gauss): ``sensor_combined.magnetometer_ga[0..2]`` in older logs (PX4 ≤ 1.9); newer logs
  carry it in the separate, slower ``vehicle_magnetometer`` topic (``magnetometer_ga[0..2]``; ``sensor_mag``
  ``x, y, z`` as a last resort). A separate topic is resampled onto the IMU times by holding the latest
  sample (what an estimator running on the IMU clock sees); before the first one, and when the relative
  timestamp says invalid, the field is NaN.
- Reference: ``vehicle_attitude.q[0..3]`` (EKF2's NED-from-FRD quaternion) at ``timestamp_sample`` where
  the log has it (else ``timestamp``), interpolated onto the IMU times by slerp; NaN outside its time span.
"""
from __future__ import annotations

import logging
import struct
from pathlib import Path

import numpy as np

from estimators.rotations import quat_conj, quat_exp, quat_log, quat_mul
from sitl.extras import require
from sitl.recording import Recording, RecordingError

log = logging.getLogger(__name__)

TOPICS = ["sensor_combined", "vehicle_attitude", "vehicle_magnetometer", "sensor_mag"]
RELATIVE_TIMESTAMP_INVALID = 0x7FFFFFFF  # PX4's marker for "no sample of this sensor in the message"
ULOG_MAGIC = b"ULog\x01\x12\x35"  # the file header's first 7 bytes (PX4 ULog file format)
ULOG_HEADER_BYTES = 16  # magic, version, u64 timestamp


def slerp_onto(t_ref: np.ndarray, q_ref: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Quaternions q_ref (M, 4) at times t_ref, interpolated by slerp at t (N,); NaN outside [t_ref[0], t_ref[-1]]."""
    out = np.full((t.shape[0], 4), np.nan)
    if t_ref.shape[0] == 0:
        return out
    inside = (t >= t_ref[0]) & (t <= t_ref[-1])
    if t_ref.shape[0] == 1:
        out[t == t_ref[0]] = q_ref[0]
        return out
    tt = t[inside]
    i = np.clip(np.searchsorted(t_ref, tt, side="right") - 1, 0, t_ref.shape[0] - 2)
    q0, q1 = q_ref[i], q_ref[i + 1]
    q1 = np.where((np.sum(q0 * q1, axis=1) < 0)[:, None], -q1, q1)  # the short way round
    u = (tt - t_ref[i]) / (t_ref[i + 1] - t_ref[i])
    step = quat_log(quat_mul(quat_conj(q0), q1))
    out[inside] = quat_mul(q0, quat_exp(u[:, None] * step))
    return out


def hold_onto(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Values (M, k) sampled at t_src, held (zero-order) onto t (N,); NaN before the first sample."""
    i = np.searchsorted(t_src, t, side="right") - 1
    out = np.full((t.shape[0], values.shape[1]), np.nan)
    ok = i >= 0
    out[ok] = values[i[ok]]
    return out


def _vec(data: dict, base: str) -> np.ndarray | None:
    names = [f"{base}[{k}]" for k in range(3)]
    if not all(n in data for n in names):
        return None
    return np.column_stack([np.asarray(data[n], dtype=np.float64) for n in names])


def whole_bytes(path: Path) -> tuple[int, int]:
    """(bytes up to the end of the last whole message, file size): a log cut while being written or copied
    ends inside a message, which pyulog drops without a word. Walks the messages' 3-byte headers
    (u16 payload size, u8 type) from the 16-byte file header."""
    data = path.read_bytes()
    pos, size = ULOG_HEADER_BYTES, len(data)
    while pos + 3 <= size:
        (length,) = struct.unpack_from("<H", data, pos)
        if pos + 3 + length > size:
            break
        pos += 3 + length
    return min(pos, size), size


def load_ulog(path: Path) -> Recording:
    """Load gyro, accelerometer, magnetometer and the EKF2 attitude from a PX4 ULog."""
    ULog = require("pyulog").ULog

    with open(path, "rb") as fh:
        magic = fh.read(len(ULOG_MAGIC))
    if magic != ULOG_MAGIC:
        raise RecordingError(f"{path}: not a PX4 ULog file (it does not start with the ULog header); give a .ulg "
                             "log as PX4 writes it, or convert the data to the CSV columns of sitl/loaders/csvfile.py")
    try:
        ulog = ULog(str(path), TOPICS)
    except Exception as exc:  # pyulog raises plain Exceptions on corrupt files
        raise RecordingError(f"{path}: pyulog cannot read this file ({exc}); is it a complete .ulg log?") from exc
    topics = {}
    for d in ulog.data_list:
        if d.name not in topics or d.multi_id < topics[d.name].multi_id:
            topics[d.name] = d
    if "sensor_combined" not in topics:
        found = sorted({d.name for d in ulog.data_list})
        raise RecordingError(
            f"{path}: the log has no sensor_combined topic (found: {', '.join(found) or 'none of interest'}); "
            "log it with SDLOG_PROFILE's default set, or export the IMU to the CSV columns of sitl/loaders/csvfile.py"
        )
    sc = topics["sensor_combined"].data
    ts_us = np.asarray(sc["timestamp"], dtype=np.int64)
    gyr = _vec(sc, "gyro_rad")
    acc = _vec(sc, "accelerometer_m_s2")
    if gyr is None or acc is None:
        raise RecordingError(
            f"{path}: sensor_combined lacks gyro_rad[0..2] or accelerometer_m_s2[0..2] "
            f"(fields: {', '.join(sorted(sc))}); this PX4 version's layout is not supported"
        )
    # drop repeated timestamps (a logger restart can repeat one) so that time increases strictly
    keep = np.concatenate(([True], np.diff(ts_us) > 0))
    if not keep.all():
        log.warning("%s: dropped %d sensor_combined rows with non-increasing timestamps", path, int((~keep).sum()))
    ts_us, gyr, acc = ts_us[keep], gyr[keep], acc[keep]
    t_abs_s = ts_us * 1e-6
    n = ts_us.shape[0]

    mag_source = "none"
    mag = np.full((n, 3), np.nan)
    sc_mag = _vec(sc, "magnetometer_ga")
    if sc_mag is not None:
        sc_mag = sc_mag[keep]
        valid = np.linalg.norm(sc_mag, axis=1) > 0
        if "magnetometer_timestamp_relative" in sc:
            rel = np.asarray(sc["magnetometer_timestamp_relative"], dtype=np.int64)[keep]
            valid &= rel != RELATIVE_TIMESTAMP_INVALID
        if valid.any():
            mag[valid] = sc_mag[valid]
            mag_source = "sensor_combined"
    if mag_source == "none":
        for topic, base in (("vehicle_magnetometer", "magnetometer_ga"), ("sensor_mag", None)):
            if topic not in topics:
                continue
            d = topics[topic].data
            values = _vec(d, base) if base else (
                np.column_stack([d[c] for c in "xyz"]).astype(np.float64) if all(c in d for c in "xyz") else None
            )
            if values is None:
                continue
            stamp = d["timestamp_sample"] if "timestamp_sample" in d else d["timestamp"]
            t_mag = np.asarray(stamp, dtype=np.int64) * 1e-6
            order = np.argsort(t_mag, kind="stable")
            mag = hold_onto(t_mag[order], values[order], t_abs_s)
            mag_source = topic
            break

    ref = None
    if "vehicle_attitude" in topics:
        va = topics["vehicle_attitude"].data
        q = np.column_stack([np.asarray(va[f"q[{k}]"], dtype=np.float64) for k in range(4)])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        # newer logs stamp the attitude with the IMU sample it was computed from: the better time base
        stamp = va["timestamp_sample"] if "timestamp_sample" in va else va["timestamp"]
        t_att = np.asarray(stamp, dtype=np.int64) * 1e-6
        ok = np.concatenate(([True], np.diff(t_att) > 0))
        # vehicle_attitude is NED from FRD body and the IMU is FRD, so it is the sensor's reference as is.
        ref = slerp_onto(t_att[ok], q[ok], t_abs_s)
    else:
        log.warning("%s: no vehicle_attitude topic: the recording has no reference", path)

    rate_hz = float((n - 1) / (t_abs_s[-1] - t_abs_s[0])) if n > 1 else float("nan")
    whole, size = whole_bytes(path)
    if whole < size:
        log.warning("%s: the file ends inside a message: the tail was cut; read %d of %d bytes, %d IMU samples "
                    "(%.2f s)", path, whole, size, n, (t_abs_s[-1] - t_abs_s[0]) if n else 0.0)
    return Recording(
        name=path.stem,
        t_s=t_abs_s - t_abs_s[0],
        gyr_rad_s=gyr,
        acc_m_s2=acc,
        mag=mag,
        mag_unit="gauss" if mag_source != "none" else "",
        q_body_from_sensor=np.array([1.0, 0.0, 0.0, 0.0]),
        ref_quat_wxyz=ref,
        movement=None,
        rate_hz=rate_hz,
        meta={
            "format": "ulog",
            "t0_s": float(t_abs_s[0]),
            "mag_source": mag_source,
            "reference": "vehicle_attitude (PX4 EKF2)" if ref is not None else None,
            "sys_name": ulog.msg_info_dict.get("sys_name"),
            "ver_sw": ulog.msg_info_dict.get("ver_sw"),
        },
    )
