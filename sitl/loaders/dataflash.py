"""ArduPilot DataFlash logs (``.BIN``), read with pymavlink's ``DFReader`` (what MAVExplorer and mavlogdump use).

What is read, as ArduPilot's logger declares it (checked in ArduPilot's ``libraries/AP_InertialSensor/
LogStructure.h``, ``libraries/AP_Compass/LogStructure.h``, ``libraries/AP_AHRS/LogStructure.h`` and the unit /
multiplier tables of ``libraries/AP_Logger/LogStructure.h``):

- ``IMU`` (``TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,…``): ``TimeUS`` µs since boot; ``GyrX..Z`` rad/s (unit
  ``E``), ``AccX..Z`` m/s² (unit ``o``), multiplier 1. The axes are ArduPilot's body frame, FRD (x forward, y
  right, z down), after the board orientation (``AHRS_ORIENTATION``) is applied: so the mounting declared here
  is the identity. The accelerometer is the specific force (about ``(0, 0, −9.81)`` at rest), the project's
  convention. The first instance (``I == 0``; logs older than the ``I`` field write instance 0 as ``IMU`` and
  the others as ``IMU2``/``IMU3``) is used.
- ``MAG`` (``TimeUS,I,MagX,MagY,MagZ,…``): int16, unit Gauss with multiplier ``C`` = 1e-3, i.e. milligauss,
  body frame; converted here to gauss (``mag_unit = "gauss"``), instance 0, held onto the IMU times (the
  latest sample, as an estimator running on the IMU clock sees it); NaN before the first one.
- ``ATT`` (``TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,…``): the vehicle's attitude in degrees (older logs
  store centidegrees, which DFReader scales to degrees), ZYX Euler angles of FRD relative to NED: the
  reference, interpolated onto the IMU times (slerp), NaN outside its span.

A log cut short (the board lost power while writing, a partial download) is read up to the last complete
record; the loader says how much was read and how many bytes of the tail were cut (a warning, and
``meta["truncated"]``), and goes on with what it has.
"""
from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from estimators.rotations import euler_to_quat
from sitl.loaders import Recording, RecordingError
from sitl.loaders.ulog import hold_onto, slerp_onto

log = logging.getLogger(__name__)

#: A DataFlash log starts with a record header (0xA3 0x95) and the FMT record's own id (128).
MAGIC = b"\xa3\x95\x80"
MILLIGAUSS_TO_GAUSS = 1e-3  # MAG's multiplier "C" (LogStructure.h)
TYPES = ["IMU", "MAG", "ATT"]


def is_dataflash(path: Path) -> bool:
    """Whether the file starts like a DataFlash log (an Xsens stream starts with 0xFA 0xFF instead)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _instance0(msg) -> bool:
    return getattr(msg, "I", 0) == 0


def _read(path: Path):
    """Rows of IMU, MAG and ATT (instance 0), and the reader (for the byte counts)."""
    import contextlib
    import io

    from pymavlink import DFReader

    # DFReader prints its complaints about damaged bytes; its Python prints are kept out of the terminal (the
    # compiled indexer of newer pymavlink writes its "bad header" lines to the process's stderr directly)
    chatter = io.StringIO()
    with contextlib.redirect_stderr(chatter), contextlib.redirect_stdout(chatter):
        try:
            reader = DFReader.DFReader_binary(str(path), zero_time_base=False)
        except Exception as exc:  # DFReader raises plain Exceptions (and struct.error) on damaged files
            raise RecordingError(f"{path}: pymavlink's DFReader cannot read this file ({exc}); is it a complete "
                                 "ArduPilot DataFlash .BIN log?") from exc
        imu, mag, att = _records(reader, path)
    if chatter.getvalue():
        log.debug("%s: DFReader reported %d lines (damaged bytes skipped), first: %s", path,
                  chatter.getvalue().count("\n"), chatter.getvalue().splitlines()[0])
    return imu, mag, att, reader


def _records(reader, path: Path):
    imu, mag, att = [], [], []
    try:
        while True:
            m = reader.recv_match(type=TYPES)
            if m is None:
                break
            kind = m.get_type()
            if kind == "IMU" and _instance0(m):
                imu.append((m.TimeUS, m.GyrX, m.GyrY, m.GyrZ, m.AccX, m.AccY, m.AccZ))
            elif kind == "MAG" and _instance0(m):
                mag.append((m.TimeUS, m.MagX, m.MagY, m.MagZ))
            elif kind == "ATT":
                att.append((m.TimeUS, m.Roll, m.Pitch, m.Yaw))
    except Exception as exc:  # a damaged record in the middle: keep what came before it, say so below
        log.warning("%s: DFReader stopped on a damaged record (%s)", path, exc)
    return np.asarray(imu, float).reshape(-1, 7), np.asarray(mag, float).reshape(-1, 4), \
        np.asarray(att, float).reshape(-1, 4)


def _complete_bytes(reader) -> tuple[int, bool]:
    """(where the last complete record ends, whether a record was cut off by the end of the file).

    Trailing bytes without a record header (block logs pad their last page) are not a cut record."""
    last, last_type = -1, None
    for mtype, offsets in enumerate(getattr(reader, "offsets", [])):
        if offsets and offsets[-1] > last:
            last, last_type = offsets[-1], mtype
    if last < 0:
        return 0, reader.data_len > 0
    fmt = reader.formats.get(last_type)
    end = last + (fmt.len if fmt is not None else 3)
    return (end, False) if end <= reader.data_len else (last, True)


def _increasing(t_us: np.ndarray, what: str, path: Path) -> np.ndarray:
    """Rows whose time increases strictly (a logger restart or a duplicate record repeats a stamp)."""
    keep = np.ones(t_us.shape, dtype=bool)
    if t_us.size:
        keep[1:] = t_us[1:] > np.maximum.accumulate(t_us)[:-1]
    if not keep.all():
        log.warning("%s: dropped %d %s records with non-increasing TimeUS", path, int((~keep).sum()), what)
    return keep


def load_dataflash(path: Path) -> Recording:
    """Gyro, accelerometer and magnetometer (FRD body) and ArduPilot's attitude from a DataFlash log."""
    path = Path(path)
    imu, mag, att, reader = _read(path)
    size = int(reader.data_len)
    read_to, cut = _complete_bytes(reader)
    if imu.shape[0] < 2:
        raise RecordingError(
            f"{path}: {imu.shape[0]} IMU record(s) of instance 0 in {read_to} of {size} bytes; a DataFlash log "
            "needs the IMU message (LOG_BITMASK's IMU bit set in ArduPilot) to be replayed")
    truncated = None
    if cut:
        truncated = (f"the file ends inside a record: the tail was cut; read {read_to} of {size} bytes, "
                     f"{imu.shape[0]} IMU samples ({(imu[-1, 0] - imu[0, 0]) * 1e-6:.2f} s); the last "
                     f"{size - read_to} bytes are a partial record (the log was not closed)")
        log.warning("%s: %s", path, truncated)
    imu = imu[_increasing(imu[:, 0], "IMU", path)]
    t_abs_s = imu[:, 0] * 1e-6
    n = t_abs_s.shape[0]

    mag_b = np.full((n, 3), np.nan)
    if mag.shape[0]:
        mag = mag[_increasing(mag[:, 0], "MAG", path)]
        mag_b = hold_onto(mag[:, 0] * 1e-6, mag[:, 1:4] * MILLIGAUSS_TO_GAUSS, t_abs_s)
    ref = None
    if att.shape[0] >= 1:
        att = att[_increasing(att[:, 0], "ATT", path)]
        # ATT is ZYX Euler (roll, pitch, yaw) of the FRD body relative to NED: the sensor's reference as is
        q_att = euler_to_quat(np.radians(att[:, 1:4]))
        ref = slerp_onto(att[:, 0] * 1e-6, q_att, t_abs_s)
    else:
        log.warning("%s: no ATT records: the recording has no reference", path)

    rate_hz = float((n - 1) / (t_abs_s[-1] - t_abs_s[0])) if n > 1 else math.nan
    return Recording(
        name=path.stem,
        t_s=t_abs_s - t_abs_s[0],
        gyr_rad_s=imu[:, 1:4],
        acc_m_s2=imu[:, 4:7],
        mag=mag_b,
        mag_unit="gauss" if mag.shape[0] else "",
        q_body_from_sensor=np.array([1.0, 0.0, 0.0, 0.0]),
        ref_quat_wxyz=ref,
        movement=None,
        rate_hz=rate_hz,
        meta={
            "format": "dataflash",
            "t0_s": float(t_abs_s[0]),
            "reference": "ATT (ArduPilot AHRS)" if ref is not None else None,
            "bytes_read": read_to,
            "bytes_total": size,
            "truncated": truncated,
        },
    )
