"""`Recording`: one IMU stream in the sensor frame, with its mounting and optional reference.

The plain type every input becomes (``sitl.loaders.load``, ``sitl.sim.scenarios.generate``) and every tool reads
(replay, the emulator, the harness, the evaluation). It lives alone so that the loaders and the scenarios,
which both make Recordings, do not import each other.

Contract (docs/architecture.md): the IMU arrays stay in the **sensor frame** as recorded; the loader declares
the mounting ``q_body_from_sensor`` that rotates them into the FRD body frame; the reference quaternion is
the orientation of the **sensor** frame relative to NED. Time ``t_s`` starts at 0 at the first sample and
increases strictly; the source's own clock at that sample is kept in ``meta["t0_s"]``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bridge.errors import InputError


class RecordingError(InputError):
    """A recording that cannot be loaded; the message names the input, what is wrong and how to fix it."""


@dataclass(repr=False)
class Recording:
    """One IMU stream, in the sensor frame as recorded, with its mounting and optional reference.

    Arrays have N rows. ``mag`` is NaN where there is no magnetometer sample; ``ref_quat_wxyz`` is NaN
    where the reference is unknown (or the whole field is None when the source has none).
    """

    name: str
    t_s: np.ndarray  # (N,) s, starts at 0, strictly increasing
    gyr_rad_s: np.ndarray  # (N, 3) rad/s, sensor frame
    acc_m_s2: np.ndarray  # (N, 3) m/s², specific force, sensor frame
    mag: np.ndarray  # (N, 3) in mag_unit, sensor frame, NaN when absent
    mag_unit: str  # "uT", "gauss", "a.u." (normalised to the calibration field), "" when no magnetometer
    q_body_from_sensor: np.ndarray  # (4,) mounting declared by the loader
    ref_quat_wxyz: np.ndarray | None = None  # (N, 4) sensor frame relative to NED, NaN where unknown
    movement: np.ndarray | None = None  # (N,) bool: samples on which errors are computed
    rate_hz: float = math.nan  # nominal sample rate
    raw_bytes: bytes | None = None  # the Xsens stream to replay as recorded (``.bin`` inputs)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t_s = np.ascontiguousarray(self.t_s, dtype=np.float64).reshape(-1)
        n = self.t_s.shape[0]
        for name in ("gyr_rad_s", "acc_m_s2", "mag"):
            setattr(self, name, _as_rows(getattr(self, name), name, 3, n, self.name))
        self.q_body_from_sensor = np.asarray(self.q_body_from_sensor, dtype=np.float64).reshape(4)
        if self.ref_quat_wxyz is not None:
            self.ref_quat_wxyz = _as_rows(self.ref_quat_wxyz, "ref_quat_wxyz", 4, n, self.name)
        if self.movement is not None:
            movement = np.asarray(self.movement).reshape(-1)
            if movement.shape[0] != n:
                raise RecordingError(
                    f"{self.name}: 'movement' has {movement.shape[0]} samples but time has {n}; "
                    "give one flag per sample (or none)"
                )
            self.movement = movement.astype(bool)
        check_time(self.t_s, self.name)
        if not math.isfinite(self.rate_hz) and n > 1:
            self.rate_hz = float((n - 1) / (self.t_s[-1] - self.t_s[0]))

    def __repr__(self) -> str:
        ref = "none" if self.ref_quat_wxyz is None else f"{np.isfinite(self.ref_quat_wxyz[:, 0]).mean():.0%} known"
        return (f"Recording({self.name!r}, {len(self)} samples, {self.duration_s:.2f} s at {self.rate_hz:.1f} Hz, "
                f"mag {self.mag_unit or 'none'}, reference {ref}, mounting {np.round(self.q_body_from_sensor, 6).tolist()})")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self) else 0.0

    @property
    def has_mag(self) -> bool:
        """A sample with a whole (finite) field anywhere."""
        return _any_finite_row(self.mag)

    @property
    def has_gyro(self) -> bool:
        """A sample with a whole (finite) rate anywhere: what an estimator needs at the least."""
        return _any_finite_row(self.gyr_rad_s)

    def dt_s(self) -> np.ndarray:
        """Sample intervals (N,): the first one is the nominal interval 1/rate_hz."""
        dt = np.empty_like(self.t_s)
        np.subtract(self.t_s[1:], self.t_s[:-1], out=dt[1:])  # np.diff's values, without its (N − 1,) temporary
        if len(dt):
            dt[0] = 1.0 / self.rate_hz if math.isfinite(self.rate_hz) and self.rate_hz > 0 else dt[1:2].sum()
        return dt

    def slice(self, start_s: float = 0.0, stop_s: float = math.inf) -> "Recording":
        """The samples with start_s <= t_s < stop_s, time restarting at 0.

        ``raw_bytes`` keep the frames of the window (from the first sample's frame to the last one's, with
        whatever frames lay between) when the loader recorded their byte spans (``meta["frame_spans"]``);
        otherwise they are dropped.
        """
        keep = (self.t_s >= start_s) & (self.t_s < stop_s)
        if keep.sum() < 2:
            raise RecordingError(
                f"{self.name}: the window [{start_s}, {stop_s}) s holds fewer than 2 samples; "
                f"the recording spans 0 to {self.duration_s:.3f} s"
            )
        idx = np.flatnonzero(keep)
        meta = dict(self.meta)
        meta["t0_s"] = float(self.meta.get("t0_s", 0.0)) + float(self.t_s[idx[0]])
        raw = None
        spans = self.meta.get("frame_spans")
        if self.raw_bytes is not None and spans is not None and len(spans):
            first = np.flatnonzero(spans[:, 2] == idx[0])
            last = np.flatnonzero(spans[:, 2] == idx[-1])
            if first.size and last.size:
                window = spans[first[0]:last[0] + 1]
                raw = b"".join(self.raw_bytes[a:b] for a, b, _ in window)
                meta["frame_spans"] = np.column_stack([
                    np.cumsum(window[:, 1] - window[:, 0]) - (window[:, 1] - window[:, 0]),
                    np.cumsum(window[:, 1] - window[:, 0]),
                    np.where(window[:, 2] >= 0, window[:, 2] - idx[0], -1),
                ])
        def per_sample(value):
            return isinstance(value, np.ndarray) and value.shape[:1] == (len(self),)

        for key, value in self.meta.items():  # per-sample arrays in meta (one level deep) follow the slice
            if key == "frame_spans":
                continue
            if per_sample(value):
                meta[key] = value[idx]
            elif isinstance(value, dict):
                meta[key] = {k: v[idx] if per_sample(v) else v for k, v in value.items()}
        return Recording(
            name=self.name,
            t_s=self.t_s[idx] - self.t_s[idx[0]],
            gyr_rad_s=self.gyr_rad_s[idx],
            acc_m_s2=self.acc_m_s2[idx],
            mag=self.mag[idx],
            mag_unit=self.mag_unit,
            q_body_from_sensor=self.q_body_from_sensor,
            ref_quat_wxyz=None if self.ref_quat_wxyz is None else self.ref_quat_wxyz[idx],
            movement=None if self.movement is None else self.movement[idx],
            rate_hz=self.rate_hz,
            raw_bytes=raw,
            meta=meta,
        )


def _any_finite_row(a: np.ndarray, head_rows: int = 4096) -> bool:
    """Whether a row of ``a`` is finite throughout, asked of the first rows first: a recording that has the
    stream answers at once instead of scanning it whole (about 40 ms per million rows here)."""
    return bool(np.isfinite(a[:head_rows]).all(axis=1).any()) or (
        len(a) > head_rows and bool(np.isfinite(a[head_rows:]).all(axis=1).any()))


def _as_rows(value: Any, name: str, width: int, n: int, source: str) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise RecordingError(f"{source}: '{name}' has shape {arr.shape}; expected (N, {width})")
    if arr.shape[0] != n:
        raise RecordingError(
            f"{source}: '{name}' has {arr.shape[0]} samples but time has {n}; "
            "every stream of a recording needs one row per sample (cut them to the same length)"
        )
    return arr


def check_time(t_s: np.ndarray, source: str) -> None:
    """Raise RecordingError unless t_s is finite and strictly increasing."""
    if t_s.shape[0] == 0:
        raise RecordingError(f"{source}: the recording holds no samples")
    bad = np.flatnonzero(~np.isfinite(t_s))
    if bad.size:
        raise RecordingError(
            f"{source}: time is NaN or infinite at {bad.size} sample(s), first at row {bad[0]}; "
            "remove those rows or fill the time column"
        )
    dt = np.diff(t_s)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0])
        raise RecordingError(
            f"{source}: time does not increase strictly: sample {i + 1} (counted from 0) has t = {t_s[i + 1]:.9g} s "
            f"after t = {t_s[i]:.9g} s ({back.size} such step(s)); sort the rows by time and drop duplicates"
        )


__all__ = ["Recording", "RecordingError", "check_time"]
