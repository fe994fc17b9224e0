"""Orientation error metrics: BROAD's (Laidig et al., Data 6(7), 2021).

With unit quaternions ``q`` (estimate) and ``r`` (reference) of the same frame relative to the same earth
frame, the error ``e = q ⊗ r⁻¹`` is a rotation in earth coordinates; its total angle is ``2·acos(|e_w|)``,
its part about the vertical (heading) ``2·atan(|e_z / e_w|)`` and the rest (inclination)
``2·acos(√(e_w² + e_z²))``. BROAD states them in ENU; the same numbers come out in NED: re-expressing both
``q`` and ``r`` in NED conjugates ``e`` by the ENU → NED rotation, which keeps ``e_w`` and maps ``e_z`` to
``−e_z``.
"""
from __future__ import annotations

import numpy as np

from .rotations import quat_conj, quat_mul

__all__ = ["broad_errors_rad", "broad_rmse_deg"]


def _unit(q, what: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"{what}: expected quaternions of shape (..., 4), got {q.shape}")
    with np.errstate(invalid="ignore", divide="ignore"):
        return q / np.linalg.norm(q, axis=-1, keepdims=True)


def broad_errors_rad(q_est, q_ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total, heading and inclination error in rad per sample (NaN where the reference is NaN)."""
    q = _unit(q_est, "q_est")
    r = _unit(q_ref, "q_ref")
    e = quat_mul(q, quat_conj(r))
    ew = np.abs(e[..., 0])
    ez = np.abs(e[..., 3])
    total = 2.0 * np.arccos(np.clip(ew, 0.0, 1.0))
    heading = 2.0 * np.arctan2(ez, ew)  # 2·atan(|e_z/e_w|), defined at e_w = 0 too
    inclination = 2.0 * np.arccos(np.clip(np.sqrt(ew * ew + ez * ez), 0.0, 1.0))
    return total, heading, inclination


def broad_rmse_deg(q_est, q_ref, mask=None) -> dict:
    """RMSE in degrees of the three BROAD errors over the samples in ``mask`` (default all) whose reference
    is known; also ``n_samples``, the count used (all values NaN when it is 0)."""
    total, heading, incl = broad_errors_rad(q_est, q_ref)
    valid = np.all(np.isfinite(np.asarray(q_ref, dtype=np.float64)), axis=-1)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != valid.shape:
            raise ValueError(f"broad_rmse_deg: mask must have shape {valid.shape}, got {mask.shape}")
        valid &= mask
    n = int(valid.sum())

    def rmse(x):
        return float(np.degrees(np.sqrt(np.mean(x[valid] ** 2)))) if n else float("nan")

    return {"total_rmse_deg": rmse(total), "heading_rmse_deg": rmse(heading),
            "inclination_rmse_deg": rmse(incl), "n_samples": n}
