"""Recording loaders: every input the tools accept becomes one `Recording`.

``load(input)`` dispatches on the input's form:

| input | loader | mounting declared | reference |
|---|---|---|---|
| ``*.npz`` / ``*.hdf5`` / ``*.h5`` / ``*.mat`` | BROAD trial (`sitl.loaders.broad`) | ``MOUNTING_Z_UP`` | optical, ENU → NED |
| ``*.ulg`` | PX4 ULog (`sitl.loaders.ulog`) | identity (PX4 is FRD) | ``vehicle_attitude`` (EKF2) |
| ``*.bin`` | raw Xsens MTi byte stream (`sitl.loaders.xsens`) | ``MOUNTING_Z_UP`` | the MTi's own quaternion, if recorded |
| ``*.bin`` / ``*.BIN`` starting with a DataFlash FMT record | ArduPilot DataFlash log (`sitl.loaders.dataflash`) | identity (ArduPilot is FRD) | ``ATT`` (ArduPilot's AHRS) |
| ``*.csv`` | documented columns (`sitl.loaders.csvfile`) | from the file's header, default identity | optional ``q_*`` columns |
| ``scenario:NAME[?k=v&...]`` | simulated chapter-6 experiment (`sitl.sim.scenarios`) | ``MOUNTING_Z_UP`` (an MTi) | the truth |
| ``default`` | the bundled demo recording (`sitl/data/`) | as BROAD | as BROAD |

Contract (docs/architecture.md): the IMU arrays stay in the **sensor frame** as recorded; the loader declares
the mounting ``q_body_from_sensor`` that rotates them into the FRD body frame; the reference quaternion is
the orientation of the **sensor** frame relative to NED (converted from ENU here, at the edge, once).
Time ``t_s`` starts at 0 at the first sample and increases strictly; the source's own clock at that
sample is kept in ``meta["t0_s"]``.
"""
from __future__ import annotations

import logging
from pathlib import Path

from bridge.errors import InputError, check_readable_file, from_os_error
from sitl.recording import Recording, RecordingError, check_time

log = logging.getLogger(__name__)

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
#: The bundled demo recording (a BROAD excerpt, CC BY 4.0; see sitl/data/README.md).
DEFAULT_RECORDING = DATA_DIR / "broad_02_undisturbed_slow_rotation_B_excerpt.npz"

SUFFIXES = {
    ".npz": "BROAD trial (.npz, as in ../shared/data/broad)",
    ".hdf5": "BROAD trial (original HDF5)",
    ".h5": "BROAD trial (original HDF5)",
    ".mat": "BROAD trial (original MATLAB file)",
    ".ulg": "PX4 ULog",
    ".bin": "raw Xsens MTi byte stream, or ArduPilot DataFlash log (.BIN)",
    ".csv": "CSV with the columns documented in sitl/loaders/csvfile.py",
}


def require_keys(available, wanted: tuple[str, ...], source: str, hint: str) -> None:
    missing = [k for k in wanted if k not in available]
    if missing:
        raise RecordingError(
            f"{source}: missing {', '.join(repr(k) for k in missing)} (found: "
            f"{', '.join(sorted(map(str, available))) or 'nothing'}); {hint}"
        )


def _report_cut_frame(path: Path, rec: Recording) -> None:
    """A byte stream cut while being recorded or copied ends inside a frame: say how much was read."""
    spans = rec.meta.get("frame_spans")
    raw = rec.raw_bytes
    if raw is None or spans is None or not len(spans):
        return
    from bridge.xsens.codec import PREAMBLE

    end = int(spans[-1][1])
    tail = raw[end:]
    if tail and tail[0] == PREAMBLE:  # a frame started, its rest is missing
        log.warning("%s: the file ends inside a frame: the tail was cut; read %d of %d bytes, %d samples (%.2f s)",
                    path, end, len(raw), len(rec), rec.duration_s)


def check_input(input: str) -> Path | None:
    """The file ``input`` names, checked without reading it (known suffix, exists, a readable non-empty file),
    or None for a scenario; RecordingError otherwise. Commands call it before costly work (an estimator's
    kernels), so that a typo in a path is said at once."""
    text = str(input)
    if text.startswith("scenario:"):
        return None
    path = DEFAULT_RECORDING if text == "default" else Path(text).expanduser()
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        accepted = "; ".join(f"{s} {what}" for s, what in SUFFIXES.items())
        raise RecordingError(
            f"{text}: unknown input type {suffix or '(no suffix)'!r}. Accepted: {accepted}; "
            "or 'scenario:NAME[?k=v&...]' (acf-bridge replay --list-scenarios), or 'default'. "
            "Convert other formats to the CSV columns of sitl/loaders/csvfile.py."
        )
    try:
        check_readable_file(path, "recording")
    except InputError as exc:
        raise RecordingError(str(exc)) from None
    return path


def load(input: str, reference: bool = True) -> Recording:
    """Load a recording or generate a scenario; see the module docstring for the accepted inputs.

    ``reference=False``: a BROAD trial is loaded without its reference and movement mask (``meta["reference_not_loaded"]``
    says it has them); the other inputs are read as they are (their references are small or derived)."""
    text = str(input)
    if text.startswith("scenario:"):
        from sitl.sim import scenarios

        return scenarios.generate(text[len("scenario:"):])
    path = check_input(text)
    suffix = path.suffix.lower()
    try:
        if suffix in (".npz", ".hdf5", ".h5", ".mat"):
            from sitl.loaders import broad

            rec = broad.load_broad(path, reference=reference)
        elif suffix == ".ulg":
            from sitl.loaders import ulog

            rec = ulog.load_ulog(path)
        elif suffix == ".bin":
            from sitl.loaders import dataflash, xsens

            rec = dataflash.load_dataflash(path) if dataflash.is_dataflash(path) else xsens.load_xsens(path)
        else:
            from sitl.loaders import csvfile

            rec = csvfile.load_csv(path)
    except OSError as exc:  # the file vanished or became unreadable while being read
        raise RecordingError(str(from_os_error(exc))) from exc
    except RecordingError as exc:  # a defect the Recording found names the recording: say which file it is
        if str(path) in str(exc):
            raise
        raise RecordingError(f"{path}: {exc}") from None
    rec.meta.setdefault("source", str(path))
    if suffix == ".bin":
        _report_cut_frame(path, rec)
    log.info("loaded %s: %d samples, %.1f s at %.1f Hz", rec.name, len(rec), rec.duration_s, rec.rate_hz)
    return rec


__all__ = ["Recording", "RecordingError", "load", "check_input", "check_time", "DEFAULT_RECORDING", "SUFFIXES"]
