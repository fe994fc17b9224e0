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

__all__ = ["broad_errors_rad", "broad_rmse_deg"]


def broad_errors_rad(q_est, q_ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Total, heading and inclination error in rad per sample (NaN where the reference is NaN)."""
    q = np.asarray(q_est, dtype=np.float64)
    r = np.asarray(q_ref, dtype=np.float64)
    for a, what in ((q, "q_est"), (r, "q_ref")):
        if a.shape[-1:] != (4,):
            raise ValueError(f"{what}: expected quaternions of shape (..., 4), got {a.shape}")
    # e = q ⊗ r* without normalising: every angle below is an atan2 of two parts of e, which does not depend on
    # e's scale and stays accurate where acos of a value near 1 would not.
    qw, qx, qy, qz = (q[..., i] for i in range(4))
    rw, rx, ry, rz = (r[..., i] for i in range(4))
    ew = np.abs(qw * rw + qx * rx + qy * ry + qz * rz)
    ex = -qw * rx + qx * rw - qy * rz + qz * ry
    ey = -qw * ry + qx * rz + qy * rw - qz * rx
    ez = np.abs(-qw * rz - qx * ry + qy * rx + qz * rw)
    tilt = np.sqrt(ex * ex + ey * ey)
    total = 2.0 * np.arctan2(np.sqrt(tilt * tilt + ez * ez), ew)     # 2·acos(|e_w|) of the unit e
    heading = 2.0 * np.arctan2(ez, ew)                                 # 2·atan(|e_z/e_w|), defined at e_w = 0
    inclination = 2.0 * np.arctan2(tilt, np.sqrt(ew * ew + ez * ez))  # 2·acos(√(e_w² + e_z²)) of the unit e
    return total, heading, inclination


def broad_rmse_deg(q_est, q_ref, mask=None, errors_rad=None) -> dict:
    """RMSE in degrees of the three BROAD errors over the samples in ``mask`` (default all) whose reference
    is known; also ``n_samples``, the count used (all values NaN when it is 0). ``errors_rad``: the errors
    ``broad_errors_rad(q_est, q_ref)`` already computed (not computed twice)."""
    total, heading, incl = broad_errors_rad(q_est, q_ref) if errors_rad is None else errors_rad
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
