"""BROAD trials (Laidig et al., "BROAD — A Benchmark for Robust Inertial Orientation Estimation", Data 2021).

Three containers hold the same arrays (the dataset's own layout, kept in ``../shared/data/broad`` as .npz):

| name | shape | unit |
|---|---|---|
| ``imu_gyr`` | (N, 3) | rad/s, sensor frame (z up at rest) |
| ``imu_acc`` | (N, 3) | m/s², sensor frame (+9.81 on the up axis at rest) |
| ``imu_mag`` | (N, 3) | µT, sensor frame |
| ``opt_quat`` | (N, 4) | w, x, y, z: sensor relative to **ENU** (optical reference, NaN where lost) |
| ``opt_pos`` | (N, 3) | m (optional) |
| ``movement`` | (N,) or (N, 1) | bool: the samples the benchmark's errors are computed on |
| ``sampling_rate`` | scalar | Hz (285.714) |
| ``info`` | str | the trial's description (optional) |

- ``.npz``: one array per name (read by ``sitl.loaders.npz``: only the arrays asked for, stored members straight
  from the file).
- ``.hdf5``: one dataset per array at the file's root; ``sampling_rate`` (and ``info``) as root attributes
  (a root dataset of that name is accepted too).
- ``.mat``: MATLAB variables of the same names (``scipy.io.loadmat``); ``movement`` is a column. MATLAB
  v7.3 files (HDF5 inside) are read with h5py, transposing MATLAB's column-major arrays.

The sensor has z up, so the mounting is ``MOUNTING_Z_UP``; ``opt_quat`` is converted to NED here.

``reference=False`` leaves the reference out (``opt_quat``, ``movement``, ``opt_pos``: 33 of the 105 MB of a
million samples, and the ENU → NED conversion): their presence is still checked, and ``meta["reference_not_loaded"]``
says that the file has one. ``acf-bridge replay`` without ``--score`` loads so.
"""
from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from estimators.rotations import MOUNTING_Z_UP, enu_to_ned_quat
from sitl.extras import require
from sitl.loaders import npz, require_keys
from sitl.recording import Recording, RecordingError

REQUIRED = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement", "sampling_rate")
REFERENCE = ("opt_quat", "movement", "opt_pos")  # what reference=False leaves unread
HINT = (
    "a BROAD trial needs imu_gyr, imu_acc, imu_mag, opt_quat, movement and sampling_rate "
    "(see sitl/loaders/broad.py); for other data use the CSV columns of sitl/loaders/csvfile.py"
)


def _read_npz(path: Path, reference: bool) -> dict[str, Any]:
    """The arrays of the trial (without the reference's unless ``reference``); names present but not read map
    to None, so that the required names can still be checked."""
    names = npz.members(path)
    wanted = [n for n in names if reference or n not in REFERENCE]
    data: dict[str, Any] = dict.fromkeys(names)
    data.update(npz.read_arrays(path, wanted))
    return data


def _read_hdf5(path: Path) -> dict[str, Any]:
    h5py = require("h5py")

    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        for key, item in f.items():
            if isinstance(item, h5py.Dataset):
                out[key] = item[()]
        for key, value in f.attrs.items():
            out.setdefault(key, value)
    return out


def _read_mat(path: Path) -> dict[str, Any]:
    import scipy.io

    try:
        data = scipy.io.loadmat(path)
    except NotImplementedError:  # MATLAB v7.3: an HDF5 file, arrays stored transposed (column-major)
        return _read_mat73(path)
    return {k: v for k, v in data.items() if not k.startswith("__")}


def _read_mat73(path: Path) -> dict[str, Any]:
    h5py = require("h5py")

    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        for key, item in f.items():
            if not isinstance(item, h5py.Dataset) or key.startswith("#"):
                continue
            value = item[()]
            if item.attrs.get("MATLAB_class", b"") in (b"char", "char"):
                out[key] = "".join(map(chr, np.asarray(value).ravel(order="F")))
            else:
                out[key] = np.asarray(value).T  # MATLAB's (N, 3) arrives as (3, N)
    return out


def _text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    arr = np.asarray(value)
    if arr.dtype.kind in "US":
        flat = arr.ravel()
        return "".join(v.decode() if isinstance(v, bytes) else str(v) for v in flat)
    if arr.dtype == object and arr.size:
        return _text(arr.ravel()[0])
    return str(value)


def _unreadable(path: Path, suffix: str, exc: BaseException) -> RecordingError:
    detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return RecordingError(
        f"{path}: cannot read as a BROAD {suffix} file ({type(exc).__name__}: {detail}); the file is cut short or "
        f"not a {suffix} file: copy it again in full, or give it the suffix of its real format"
    )


def load_broad(path: Path, reference: bool = True) -> Recording:
    """Load one BROAD trial from .npz, .hdf5/.h5 or .mat (``reference``: with the optical reference and the
    movement mask; the .hdf5 and .mat containers are read whole either way)."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            data = _read_npz(path, reference)
        elif suffix in (".hdf5", ".h5"):
            data = _read_hdf5(path)
        else:
            data = _read_mat(path)
    except (OSError, ValueError, TypeError, KeyError, EOFError, zipfile.BadZipFile, NotImplementedError) as exc:
        # what numpy's zip reader, h5py and scipy.io raise on a cut or foreign file (scipy's MatReadError is a
        # ValueError subclass in recent versions, a plain Exception before: checked by name below)
        raise _unreadable(path, suffix, exc) from exc
    except Exception as exc:
        if type(exc).__name__ != "MatReadError":
            raise
        raise _unreadable(path, suffix, exc) from exc
    require_keys(data.keys(), REQUIRED, str(path), HINT)

    try:
        return _recording(path, suffix, data, reference)
    except RecordingError:
        raise
    except (ValueError, TypeError, IndexError) as exc:  # an array of text, a scalar where rows belong, ...
        raise RecordingError(
            f"{path}: a BROAD array has the wrong type or shape ({exc}); {HINT}"
        ) from exc


def _recording(path: Path, suffix: str, data: dict[str, Any], reference: bool = True) -> Recording:
    rate_hz = float(np.asarray(data["sampling_rate"], dtype=np.float64).reshape(-1)[0])
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise RecordingError(f"{path}: sampling_rate is {rate_hz!r}; it must be a positive rate in Hz")
    gyr = np.asarray(data["imu_gyr"], dtype=np.float64)
    n = gyr.shape[0] if gyr.ndim == 2 else -1
    meta: dict[str, Any] = {"format": "broad", "container": suffix.lstrip("."), "t0_s": 0.0,
                            "reference": "optical motion capture (BROAD)"}
    info = _text(data.get("info"))
    if info:
        meta["info"] = info
    t_s = np.arange(max(n, 0), dtype=np.float64)
    t_s /= rate_hz  # in place: the same quotients without a second (N,) array (8 MB of fresh memory per million)
    if not reference:
        meta["reference_not_loaded"] = True
        return Recording(name=path.stem, t_s=t_s, gyr_rad_s=gyr,
                         acc_m_s2=data["imu_acc"], mag=data["imu_mag"], mag_unit="uT",
                         q_body_from_sensor=MOUNTING_Z_UP, rate_hz=rate_hz, meta=meta)
    opt_quat = np.asarray(data["opt_quat"], dtype=np.float64)
    if opt_quat.ndim != 2 or opt_quat.shape[1] != 4:
        raise RecordingError(f"{path}: 'opt_quat' has shape {opt_quat.shape}; expected (N, 4) w, x, y, z")
    if data.get("opt_pos") is not None:
        meta["opt_pos_m"] = np.asarray(data["opt_pos"], dtype=np.float64)
    return Recording(
        name=path.stem,
        t_s=t_s,
        gyr_rad_s=gyr,
        acc_m_s2=data["imu_acc"],
        mag=data["imu_mag"],
        mag_unit="uT",
        q_body_from_sensor=MOUNTING_Z_UP,
        # BROAD's reference is ENU; the one conversion to NED happens here.
        ref_quat_wxyz=enu_to_ned_quat(opt_quat),
        movement=np.asarray(data["movement"]).reshape(-1).astype(bool),
        rate_hz=rate_hz,
        meta=meta,
    )
