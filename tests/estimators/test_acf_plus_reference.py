"""The compiled acf-plus kernel against its plain numpy reference (estimators/reference/acf_plus.py), sample by
sample to 1e-12: on BROAD excerpts (tests/fixtures/broad, sitl/data) and on degenerate input (NaN samples,
a zero accelerometer, no magnetometer, bad intervals, a magnetic disturbance that is rejected then accepted).
The reference uses rotation matrices and no caches, so agreement guards the kernel's speed tricks."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _estim_sim import imu_from_quats, wavy_motion
from estimators import rotations as R
from estimators.acf_plus import ACFPlus
from estimators.reference.acf_plus import AcfPlusReference

ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-12


def _broad_excerpt(path: Path):
    with np.load(path) as f:
        m = R.MOUNTING_Z_UP
        gyr = R.sensor_to_body(f["imu_gyr"], m)
        acc = R.sensor_to_body(f["imu_acc"], m)
        mag = R.sensor_to_body(f["imu_mag"], m)
        dt = np.full(len(gyr), 1.0 / float(f["sampling_rate"]))
    return gyr, acc, mag, dt


def _compare(gyr, acc, mag, dt, **params):
    """Run both sample by sample; return the largest differences seen (attitude matrix, bias, rates) and
    which flags the run exercised."""
    est = ACFPlus(**params)
    ref = AcfPlusReference(est.params)
    worst = {"attitude": 0.0, "bias": 0.0, "rates": 0.0, "free_acc": 0.0}
    seen = set()
    for i in range(len(gyr)):
        a = est.update(gyr[i], acc[i], None if mag is None else mag[i], dt[i])
        r_ref = ref.step(gyr[i], acc[i], None if mag is None else mag[i], dt[i])
        d = est.diagnostics()
        worst["attitude"] = max(worst["attitude"], float(np.max(np.abs(R.quat_to_matrix(a.quat_wxyz) - r_ref))))
        worst["bias"] = max(worst["bias"], float(np.max(np.abs(np.array(d["gyro_bias_rad_s"]) - ref.s.bias))))
        worst["rates"] = max(worst["rates"], float(np.max(np.abs(a.rates_rad_s - ref.s.rates))))
        fa = np.array(d["free_acc_earth_m_s2"])
        if np.all(np.isfinite(fa)) or np.all(np.isfinite(ref.s.free_acc)):
            worst["free_acc"] = max(worst["free_acc"], float(np.max(np.abs(fa - ref.s.free_acc))))
        assert d["at_rest"] == ref.s.at_rest, f"sample {i}: rest flags differ"
        assert d["mag_disturbed"] == ref.s.mag_dist, f"sample {i}: field flags differ"
        assert d["observer_disturbed"] == ref.s.obs_dist, f"sample {i}: observer flags differ"
        assert d["reset_counter"] == ref.s.resets, f"sample {i}: reset counters differ"
        seen |= {k for k in ("at_rest", "mag_disturbed", "observer_disturbed", "heading_recovery") if d[k]}
    var = np.array(est.diagnostics()["attitude_var_rad2"])
    assert np.allclose(var[[0, 2]], ref.s.var, rtol=1e-9, atol=1e-15)
    return worst, seen


def test_kernel_matches_reference_on_the_broad_fixture(fixtures_dir):
    gyr, acc, mag, dt = _broad_excerpt(fixtures_dir / "broad" / "07_excerpt.npz")
    worst, seen = _compare(gyr, acc, mag, dt, rest_time_s=0.5)  # the excerpt's 2 s at rest then count
    assert max(worst.values()) < TOL, worst
    assert "at_rest" in seen


def test_kernel_matches_reference_on_the_slow_rotation_excerpt():
    path = ROOT / "sitl" / "data" / "broad_02_undisturbed_slow_rotation_B_excerpt.npz"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    gyr, acc, mag, dt = _broad_excerpt(path)
    worst, seen = _compare(gyr[:4000], acc[:4000], mag[:4000], dt[:4000])
    assert max(worst.values()) < TOL, worst
    assert "at_rest" in seen


def test_kernel_matches_reference_on_degenerate_input(fixtures_dir):
    gyr, acc, mag, dt = _broad_excerpt(fixtures_dir / "broad" / "07_excerpt.npz")
    gyr, acc, mag, dt = gyr.copy(), acc.copy(), mag.copy(), dt.copy()
    gyr[:3] = np.nan          # no gyro while aligning
    acc[0] = 0.0              # zero accelerometer before the first alignment
    acc[100:110] = 0.0        # zero accelerometer later
    acc[200, 1] = np.nan      # one NaN component
    mag[300:400] = np.nan     # a gap in the field
    gyr[500] = 1e9            # an implausible gyro sample
    dt[600] = 0.0             # bad intervals
    dt[601] = np.nan
    dt[602] = -0.01
    worst, _ = _compare(gyr, acc, mag, dt)
    assert max(worst.values()) < TOL, worst


def test_kernel_matches_reference_without_magnetometer(fixtures_dir):
    gyr, acc, _, dt = _broad_excerpt(fixtures_dir / "broad" / "07_excerpt.npz")
    worst, _ = _compare(gyr, acc, None, dt)
    assert max(worst.values()) < TOL, worst


def test_kernel_matches_reference_through_a_magnetic_disturbance_and_a_new_field():
    n, dt = 4000, 0.01
    q = wavy_motion(n, dt, seed=5)
    mag_ned = np.tile([0.2, 0.0, 0.45], (n, 1))
    mag_ned[1000:] += [0.1, 0.15, -0.05]          # a new, steady field from 10 s on
    a_ned = np.zeros((n, 3))
    a_ned[500:800, 0] = 4.0                         # a sustained push: the observer on ā flags it
    gyr, acc, mag = imu_from_quats(q, dt, acc_ned=a_ned, mag_ned=mag_ned)
    worst, seen = _compare(gyr, acc, mag, np.full(n, dt), mag_new_s=5.0, acc_norm_threshold=0.01)
    assert max(worst.values()) < TOL, worst
    assert {"mag_disturbed", "observer_disturbed"} <= seen
