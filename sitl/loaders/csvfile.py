"""CSV recordings: one sample a row, comma-separated, with a header row naming the columns.

Columns (order free, names exact, case-insensitive; others are ignored and listed in ``meta``):

| column | required | unit / meaning |
|---|---|---|
| ``t_s`` | yes | time in s, strictly increasing (any origin; shifted to start at 0) |
| ``gyr_x_rad_s``, ``gyr_y_rad_s``, ``gyr_z_rad_s`` | yes | body rates, rad/s, sensor frame |
| ``acc_x_m_s2``, ``acc_y_m_s2``, ``acc_z_m_s2`` | yes | specific force, m/s², sensor frame (level at rest, FRD: z ≈ −9.81) |
| ``mag_x``, ``mag_y``, ``mag_z`` | no | magnetic field, sensor frame, unit from ``# mag_unit:`` (empty or NaN = no sample) |
| ``q_w``, ``q_x``, ``q_y``, ``q_z`` | no | reference orientation of the sensor frame relative to the earth frame of ``# ref_frame:`` |
| ``movement`` | no | 1/0 or true/false: the samples on which errors are computed |

Optional comment lines before the header, ``# key: value``:

- ``# mounting: z-up`` — the sensor-to-body rotation, any text ``estimators.rotations.parse_mounting`` accepts
  (``identity``, ``z-up``, ``"roll,pitch,yaw deg"``, a ``w,x,y,z`` quaternion). Default ``identity``: the
  sensor frame is already FRD.
- ``# ref_frame: NED`` or ``ENU`` — the earth frame of the ``q_*`` columns (default NED).
- ``# mag_unit: uT`` — the unit of the ``mag_*`` columns (default ``a.u.``).
- ``# rate_hz: 100`` — the nominal rate (default: from the time column).
- ``# name: ...`` — the recording's name (default: the file name).

Example::

    # mounting: identity
    # mag_unit: uT
    t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x,mag_y,mag_z
    0.00,0.001,-0.002,0.000,0.01,0.02,-9.81,22.1,0.3,41.9
"""
from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np

from estimators.rotations import enu_to_ned_quat, parse_mounting
from sitl.recording import Recording, RecordingError

log = logging.getLogger(__name__)

TIME = "t_s"
GYR = ("gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s")
ACC = ("acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2")
MAG = ("mag_x", "mag_y", "mag_z")
REF = ("q_w", "q_x", "q_y", "q_z")
MOVEMENT = "movement"
REQUIRED = (TIME, *GYR, *ACC)
HEADER_KEYS = ("mounting", "ref_frame", "mag_unit", "rate_hz", "name")


def _to_float(text: str) -> float:
    t = text.strip().lower()
    if t in ("", "nan", "none", "null"):
        return np.nan
    if t in ("true", "yes"):
        return 1.0
    if t in ("false", "no"):
        return 0.0
    return float(t)


def _parse_rows(path: Path, rows: list[tuple[int, str]], columns: list[str]) -> np.ndarray:
    """The numbers of the data rows (file line number, text): numpy's fast parser, or cell by cell when some
    cells are empty or words, naming the line and column of a cell that is not a number."""
    width = len(columns)
    try:
        table = np.loadtxt(io.StringIO("\n".join(text for _, text in rows)), delimiter=",", dtype=np.float64,
                           ndmin=2)
        if table.shape[1] == width:
            return table
    except ValueError:
        pass
    out = np.empty((len(rows), width))
    for r, (line_no, text) in enumerate(rows):
        for c, cell in enumerate(text.split(",")):
            try:
                out[r, c] = _to_float(cell)
            except ValueError:
                raise RecordingError(
                    f"{path}: line {line_no}, column {columns[c]!r}: {cell.strip()!r} is not a number; "
                    "write a number, or leave the cell empty for a missing value"
                ) from None
    return out


def load_csv(path: Path) -> Recording:
    """Load a CSV recording with the columns in the module docstring."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(
            f"{path}: not a text file (byte {exc.start} is not UTF-8); a CSV recording is text with the columns of "
            "sitl/loaders/csvfile.py: is this file of another format with a .csv suffix?"
        ) from None
    lines = text.splitlines()
    settings: dict[str, str] = {}
    i = 0
    while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
        body = lines[i].lstrip().lstrip("#").strip()
        if ":" in body:
            key, value = body.split(":", 1)
            key = key.strip().lower()
            if key in HEADER_KEYS:
                settings[key] = value.strip()
        i += 1
    if i >= len(lines):
        raise RecordingError(
            f"{path}: no header row; the first non-comment line must name the columns "
            f"({', '.join(REQUIRED)}, see sitl/loaders/csvfile.py)"
        )
    columns = [c.strip().lower() for c in lines[i].split(",")]
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise RecordingError(
            f"{path}: missing column(s) {', '.join(missing)} (found: {', '.join(columns)}); "
            f"the required columns are {', '.join(REQUIRED)} (see sitl/loaders/csvfile.py)"
        )
    rows = [(k + 1, ln) for k, ln in enumerate(lines) if k > i and ln.strip() and not ln.lstrip().startswith("#")]
    if rows and not text.endswith(("\n", "\r")) and len(rows[-1][1].split(",")) < len(columns):
        # a file cut while being written (or copied) ends inside its last row: keep what is whole, say so
        log.warning("%s: the file ends inside line %d (%d of %d values): the tail was cut; read %d whole rows",
                    path, rows[-1][0], len(rows[-1][1].split(",")), len(columns), len(rows) - 1)
        rows = rows[:-1]
    if not rows:
        raise RecordingError(f"{path}: the header is there but no data rows follow; add one row per sample")
    for line_no, row in rows:
        if len(row.split(",")) != len(columns):
            raise RecordingError(
                f"{path}: line {line_no}: the header names {len(columns)} columns but this row has "
                f"{len(row.split(','))} values; make every row as wide as the header"
            )
    table = _parse_rows(path, rows, columns)
    col = {name: table[:, k] for k, name in enumerate(columns)}

    def block(names: tuple[str, ...]) -> np.ndarray | None:
        present = [c in col for c in names]
        if not any(present):
            return None
        if not all(present):
            raise RecordingError(
                f"{path}: only some of the columns {', '.join(names)} are present; give all of them or none"
            )
        return np.column_stack([col[c] for c in names])

    t = col[TIME]
    mag = block(MAG)
    n = t.shape[0]
    ref = block(REF)
    ref_frame = settings.get("ref_frame", "NED").strip().upper()
    if ref is not None:
        if ref_frame == "ENU":
            ref = enu_to_ned_quat(ref)
        elif ref_frame != "NED":
            raise RecordingError(f"{path}: '# ref_frame: {ref_frame}' is not NED or ENU; write one of those")
    try:
        mounting = parse_mounting(settings.get("mounting", "identity"))
    except ValueError as exc:
        raise RecordingError(f"{path}: '# mounting: {settings.get('mounting')}' is not a mounting ({exc})") from exc
    movement = None
    if MOVEMENT in col:
        mv = col[MOVEMENT]
        movement = np.nan_to_num(mv, nan=0.0) != 0
    try:
        rate_hz = float(settings["rate_hz"]) if "rate_hz" in settings else float("nan")
    except ValueError:
        raise RecordingError(f"{path}: '# rate_hz: {settings['rate_hz']}' is not a number; write the rate in Hz, "
                             "e.g. '# rate_hz: 100'") from None
    known = set(REQUIRED) | set(MAG) | set(REF) | {MOVEMENT}
    meta = {
        "format": "csv",
        "t0_s": float(t[0]) if n and np.isfinite(t[0]) else 0.0,
        "ref_frame_in_file": ref_frame if ref is not None else None,
        "extra_columns": [c for c in columns if c not in known],
    }
    return Recording(
        name=settings.get("name", path.stem),
        t_s=t - (t[0] if n and np.isfinite(t[0]) else 0.0),
        gyr_rad_s=np.column_stack([col[c] for c in GYR]),
        acc_m_s2=np.column_stack([col[c] for c in ACC]),
        mag=mag if mag is not None else np.full((n, 3), np.nan),
        mag_unit=settings.get("mag_unit", "a.u." if mag is not None else ""),
        q_body_from_sensor=mounting,
        ref_quat_wxyz=ref,
        movement=movement,
        rate_hz=rate_hz,
        meta=meta,
    )


def write_csv(recording: Recording, path: Path, *, ref_frame: str = "NED", mounting_text: str | None = None) -> None:
    """Write a Recording in the format load_csv reads (used for fixtures and by users converting data)."""
    from estimators.rotations import ned_to_enu_quat  # only needed when writing ENU

    cols = [TIME, *GYR, *ACC]
    parts = [recording.t_s[:, None], recording.gyr_rad_s, recording.acc_m_s2]
    if recording.has_mag:
        cols += MAG
        parts.append(recording.mag)
    if recording.ref_quat_wxyz is not None:
        cols += REF
        ref = recording.ref_quat_wxyz
        parts.append(ned_to_enu_quat(ref) if ref_frame.upper() == "ENU" else ref)
    if recording.movement is not None:
        cols.append(MOVEMENT)
        parts.append(recording.movement.astype(np.float64)[:, None])
    table = np.hstack(parts)
    q = recording.q_body_from_sensor
    buf = io.StringIO()
    buf.write(f"# name: {recording.name}\n")
    buf.write(f"# mounting: {mounting_text or ','.join(repr(float(v)) for v in q)}\n")
    buf.write(f"# ref_frame: {ref_frame.upper()}\n")
    if recording.has_mag:
        buf.write(f"# mag_unit: {recording.mag_unit}\n")
    buf.write(f"# rate_hz: {recording.rate_hz!r}\n")
    buf.write(",".join(cols) + "\n")
    body = io.StringIO()
    np.savetxt(body, table, delimiter=",", fmt="%.17g")
    buf.write(body.getvalue().replace("nan", ""))  # an empty cell is a missing value
    Path(path).write_text(buf.getvalue())
