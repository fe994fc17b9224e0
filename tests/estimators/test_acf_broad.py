"""The default ACF on every BROAD trial in ../shared/data/broad: never worse than 1.5× its own PCF (the same
parameters), and never diverging. Skipped when ../shared is absent."""
from __future__ import annotations

import numpy as np
import pytest

from estimators import metrics
from estimators import rotations as R
from estimators.acf import ACF
from estimators.pcf import PCF

pytestmark = pytest.mark.shared


def _trials(shared_dir):
    paths = sorted((shared_dir / "data" / "broad").glob("*.npz"))
    if not paths:
        pytest.skip(f"no BROAD .npz trials in {shared_dir / 'data' / 'broad'}")
    return paths


def _run(est, d):
    """BROAD's z-up sensor mounted into FRD, the estimate rotated back to the sensor frame for the metric."""
    m = R.MOUNTING_Z_UP
    out = est.batch(R.sensor_to_body(d["imu_gyr"], m), R.sensor_to_body(d["imu_acc"], m),
                    R.sensor_to_body(d["imu_mag"], m), 1.0 / float(d["sampling_rate"]))
    q_sensor = R.body_to_sensor_quat(out.quat_wxyz, m)
    return q_sensor, R.enu_to_ned_quat(d["opt_quat"]), np.asarray(d["movement"], dtype=bool)


def test_acf_within_1_5x_of_its_pcf_and_never_diverges(shared_dir):
    rows = []
    for path in _trials(shared_dir):
        with np.load(path) as f:
            d = {k: f[k] for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement", "sampling_rate")}
        acf = ACF()
        q_acf, ref, mov = _run(acf, d)
        q_pcf, _, _ = _run(PCF(acf.pcf_params()), d)
        assert np.all(np.isfinite(q_acf)), path.name
        e_acf = metrics.broad_rmse_deg(q_acf, ref, mov)["total_rmse_deg"]
        e_pcf = metrics.broad_rmse_deg(q_pcf, ref, mov)["total_rmse_deg"]
        total, _, _ = metrics.broad_errors_rad(q_acf, ref)
        worst = np.degrees(np.nanmax(total[mov]))
        rows.append((path.name, e_acf, e_pcf, worst))
    report = "\n".join(f"{n}: acf {a:.2f}° pcf {p:.2f}° worst {w:.1f}°" for n, a, p, w in rows)
    for name, e_acf, e_pcf, worst in rows:
        assert e_acf <= 1.5 * e_pcf, report
        assert worst < 60.0, report  # bounded: no trial runs away (BROAD's worst moments are ~37°)
    assert np.mean([r[1] for r in rows]) < np.mean([r[2] for r in rows]), report
