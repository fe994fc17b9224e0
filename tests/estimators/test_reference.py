"""Every compiled kernel against its plain numpy reference (estimators/reference), sample by sample, to 1e-12.

This, not "batch equals streaming", is what guards a speed trick: the reference is written from the thesis's math
with rotation matrices and no cached coefficients, Taylor series or fastmath. Inputs: the two BROAD excerpts in
the repository (real sensors, real motion) and degenerate input built from them — NaN samples, a zero, a huge and
an overflowing accelerometer, a corrupt gyro, bad intervals, no magnetometer at all — and a synthetic motion
through ±90° pitch.
"""
from __future__ import annotations

import importlib

import numpy as np
import pytest

import estimators
from estimators import rotations as R
from sitl.loaders import load

TOL = 1e-12
REFERENCES = ("pcf", "acf", "tsekf")


def _body(path):
    rec = load(str(path))
    q = rec.q_body_from_sensor
    return (R.sensor_to_body(rec.gyr_rad_s, q), R.sensor_to_body(rec.acc_m_s2, q),
            R.sensor_to_body(rec.mag, q), rec.dt_s())


def _degenerate(g, a, m, dt):
    """The BROAD excerpt with every kind of bad sample the kernels must survive, each at its own place."""
    g, a, m = g.copy(), a.copy(), m.copy()
    dt = np.array(np.broadcast_to(dt, (len(g),)), dtype=float)
    a[100:110] = np.nan          # accelerometer missing
    g[200:205] = np.nan          # gyro missing
    m[300:320] = np.nan          # field missing (a stretch of 6D)
    a[400:405] = 0.0             # accelerometer zero (free fall or a dead sensor)
    a[500] = 1e38                # its norm overflows
    a[600:603] = 1e6             # huge but finite
    g[700] = 1e5                 # corrupt gyro sample
    dt[800], dt[801], dt[900] = 0.0, np.nan, 0.5   # repeated stamp, no stamp, a gap
    return g, a, m, dt


def _through_90_pitch(n=1500, dt=0.01):
    """A synthetic motion whose pitch sweeps to ±90° (held there for a while) while it rolls and turns."""
    t = np.arange(n) * dt
    eul = np.stack([0.2 * np.sin(0.7 * t), np.clip(1.8 * np.sin(0.5 * t), -np.pi / 2, np.pi / 2), 0.3 * t], 1)
    q = R.euler_to_quat(eul)
    dq = R.quat_mul(R.quat_conj(q[:-1]), q[1:])
    gyr = np.vstack([np.zeros((1, 3)), R.quat_log(dq) / dt])
    acc = R.quat_rotate(R.quat_conj(q), np.array([0.0, 0.0, -9.81]))
    mag = R.quat_rotate(R.quat_conj(q), np.broadcast_to([20.0, 0.0, 45.0], (n, 3)))
    return gyr, acc, mag, dt


@pytest.fixture(scope="module")
def cases(fixtures_dir):
    broad07 = _body(fixtures_dir / "broad" / "07_excerpt.npz")
    broad02 = _body(fixtures_dir.parent.parent / "sitl" / "data" / "broad_02_undisturbed_slow_rotation_B_excerpt.npz")
    return {
        "broad07": broad07,
        "broad02": broad02,
        "degenerate": _degenerate(*broad07),
        "no_magnetometer": (broad07[0], broad07[1], None, broad07[3]),
        "pitch_90": _through_90_pitch(),
    }


def _compare(name, case, gyr, acc, mag, dt):
    est = estimators.make(name)
    out = est.batch(gyr, acc, mag, dt)
    ref = importlib.import_module(f"estimators.reference.{name.replace('-', '_')}").run(est.params, gyr, acc, mag, dt)
    assert len(ref.quat_wxyz) == len(out) > 0
    # the same rotation: q and −q are one
    sign = np.where(np.sum(out.quat_wxyz * ref.quat_wxyz, axis=1) < 0.0, -1.0, 1.0)[:, None]
    dq = np.abs(out.quat_wxyz - sign * ref.quat_wxyz).max(axis=1)
    worst = int(np.argmax(dq))
    assert dq[worst] <= TOL, f"{name} on {case}: quaternion off by {dq[worst]:.3g} at sample {worst}"
    dw = np.abs(out.rates_rad_s - ref.rates_rad_s).max(axis=1)
    assert dw.max() <= TOL, f"{name} on {case}: rates off by {dw.max():.3g} at sample {int(np.argmax(dw))}"
    bias = np.array(est.diagnostics()["gyro_bias_rad_s"])
    assert np.abs(bias - ref.bias_rad_s[-1]).max() <= TOL, f"{name} on {case}: final gyro bias differs"
    # Euler angles where they are defined well enough to compare (away from the gimbal lock)
    ok = np.abs(ref.euler_rpy_rad[:, 1]) < np.radians(89.0)
    de = np.abs(np.sin(0.5 * (out.euler_rpy_rad[ok] - ref.euler_rpy_rad[ok]))).max() if ok.any() else 0.0
    assert 2.0 * de <= 10 * TOL, f"{name} on {case}: Euler angles off by {2 * de:.3g}"


@pytest.mark.parametrize("name", REFERENCES)
@pytest.mark.parametrize("case", ["broad07", "broad02", "degenerate", "no_magnetometer", "pitch_90"])
def test_kernel_matches_its_numpy_reference_sample_by_sample(cases, name, case):
    _compare(name, case, *cases[case])


# --- the ahead-of-time batch kernel (estimators/_aot.py): the same source compiled by numba.pycc -------------

def _acf_plus_ahead_of_time(**params):
    from estimators.acf_plus import ACFPlus

    est = ACFPlus(**params)
    if est.load_kernels(ahead_of_time=True) != "ahead-of-time":
        pytest.skip("no ahead-of-time kernel of acf-plus for these sources on this platform: 'acf-bridge warm-up' "
                    "builds it (needs a C compiler); tests/estimators/test_cache_aot.py builds PCF's wherever it can")
    return est


def test_ahead_of_time_kernel_matches_the_numpy_reference_sample_by_sample(cases, case="degenerate"):
    """acf-plus's module built ahead of time: its fastmath flags and error model are the JIT's, so it holds to the
    reference as the JIT kernel does (tests/estimators/test_acf_plus_reference.py). On the BROAD excerpt with
    every kind of bad sample (``_degenerate``): the real motion and the degenerate paths in one run."""
    from estimators.reference.acf_plus import AcfPlusReference

    gyr, acc, mag, dt = cases[case]
    dt = np.broadcast_to(dt, (len(gyr),))
    est = _acf_plus_ahead_of_time(rest_time_s=0.5)  # the excerpt's 2 s at rest then count
    out = est.batch(gyr, acc, mag, dt)
    ref = AcfPlusReference(est.params)
    worst_att, worst_rate = 0.0, 0.0
    for i in range(len(gyr)):
        r_ref = ref.step(gyr[i], acc[i], mag[i], dt[i])
        worst_att = max(worst_att, float(np.abs(R.quat_to_matrix(out.quat_wxyz[i]) - r_ref).max()))
        worst_rate = max(worst_rate, float(np.abs(out.rates_rad_s[i] - ref.s.rates).max()))
    assert worst_att <= TOL and worst_rate <= TOL, f"{case}: attitude off by {worst_att:.3g}, rates {worst_rate:.3g}"
    assert np.abs(np.array(est.diagnostics()["gyro_bias_rad_s"]) - ref.s.bias).max() <= TOL
