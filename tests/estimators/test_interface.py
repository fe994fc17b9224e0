"""One interface for every estimator (docs/architecture.md): registry, parameters, streaming = batch, reset."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import estimators
from _estim_sim import imu_from_quats, wavy_motion
from estimators import rotations as R
from estimators.base import Attitude, AttitudeSeries, Estimator


@pytest.fixture(scope="module")
def stream():
    """A moving sensor with a few bad samples and a 6D stretch (the interface must hold on those too)."""
    q = wavy_motion(400, 0.01, seed=5)
    gyr, acc, mag = imu_from_quats(q, 0.01)
    rng = np.random.default_rng(6)
    gyr = gyr + 0.01 * rng.standard_normal(gyr.shape)
    acc = acc + 0.1 * rng.standard_normal(acc.shape)
    dt = np.full(len(q), 0.01) * (1 + 0.02 * rng.standard_normal(len(q)))
    acc[50] = np.nan
    gyr[60] = np.nan
    mag[70:120] = np.nan
    dt[80] = 0.0
    return gyr, acc, mag, dt


@pytest.mark.parametrize("name", estimators.NAMES)
def test_registry_builds_each_named_estimator(name):
    est = estimators.make(name)
    assert isinstance(est, Estimator) and est.name == name


def test_registry_rejects_unknown_names_with_the_list():
    with pytest.raises(ValueError, match="pcf"):
        estimators.make("kalman9000")
    assert estimators.NAMES[0] == estimators.DEFAULT == "acf"


@pytest.mark.parametrize("name", estimators.NAMES)
def test_batch_and_streaming_agree(name, stream):
    gyr, acc, mag, dt = stream
    a = estimators.make(name)
    b = estimators.make(name)
    series = a.batch(gyr, acc, mag, dt)
    assert isinstance(series, AttitudeSeries) and len(series) == len(gyr)
    for i in range(len(gyr)):
        att = b.update(gyr[i], acc[i], mag[i], dt[i])
        assert np.max(np.abs(att.quat_wxyz - series.quat_wxyz[i])) <= 1e-12
        assert np.max(np.abs(att.euler_rpy_rad - series.euler_rpy_rad[i])) <= 1e-12
        assert np.max(np.abs(att.rates_rad_s - series.rates_rad_s[i])) <= 1e-12
    assert np.allclose(a.state, b.state, atol=1e-12, rtol=0, equal_nan=True)


@pytest.mark.parametrize("name", ["acf-plus", "pcf"])  # with an attitude_kernel, and without one
def test_batch_in_chunks_into_reused_buffers_is_one_batch(name, stream):
    """``batch_into`` chunk by chunk (replay's pipeline), Euler angles left to ``fill_euler``: the same numbers as
    one ``batch``, to the bit, and the same state after."""
    gyr, acc, mag, dt = stream
    whole_est, chunked = estimators.make(name), estimators.make(name)
    whole = whole_est.batch(gyr, acc, mag, dt)
    buf = np.full((128, chunked.OUTPUT_COLUMNS), -7.0)  # the Euler columns hold stale numbers: fill_euler's job
    for start in range(0, len(gyr), 128):
        stop = min(start + 128, len(gyr))
        out = buf[:stop - start]
        part = chunked.batch_into(gyr[start:stop], acc[start:stop], mag[start:stop], dt[start:stop], out,
                                  euler=False)
        chunked.fill_euler(out)
        for field in ("quat_wxyz", "euler_rpy_rad", "rates_rad_s"):
            assert np.array_equal(getattr(part, field), getattr(whole, field)[start:stop]), (field, start)
    assert np.array_equal(whole_est.state, chunked.state, equal_nan=True)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        chunked.batch_into(gyr[:4], acc[:4], mag[:4], dt[:4], np.empty((4, chunked.OUTPUT_COLUMNS), np.float32))


@pytest.mark.parametrize("name", estimators.NAMES)
def test_outputs_are_consistent_unit_quaternions_and_euler_angles(name, stream):
    gyr, acc, mag, dt = stream
    s = estimators.make(name).batch(gyr, acc, mag, dt)
    assert np.allclose(np.linalg.norm(s.quat_wxyz, axis=1), 1.0, atol=1e-9)
    assert np.max(R.quat_angle(R.euler_to_quat(s.euler_rpy_rad), s.quat_wxyz)) < 1e-6


@pytest.mark.parametrize("name", estimators.NAMES)
def test_reset_starts_over(name, stream):
    gyr, acc, mag, dt = stream
    est = estimators.make(name)
    first = est.batch(gyr, acc, mag, dt).quat_wxyz.copy()
    est.reset()
    assert est.diagnostics()["initialised"] is False
    assert np.array_equal(est.batch(gyr, acc, mag, dt).quat_wxyz, first)


@pytest.mark.parametrize("name", estimators.NAMES)
def test_parameters_are_documented_validated_and_settable(name):
    est = estimators.make(name)
    items = est.param_items()
    assert items, "every estimator has parameters"
    for p in items:
        assert len(p.doc) > 10, f"{name}.{p.name} needs a one-sentence doc"
        est.set_param(p.name, p.value)  # the current value is valid
        if p.kind in ("float", "int") and p.hi is not None:
            with pytest.raises(ValueError, match=p.name):
                est.set_param(p.name, p.hi + 1.0 + abs(p.hi))
    with pytest.raises(ValueError, match="no parameter"):
        est.set_param("no_such_param", 1.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        estimators.make(name, no_such_param=1.0)
    with pytest.raises(ValueError):
        est.set_param(items[0].name, "not a number" if items[0].kind != "str" else "??")


def test_set_param_takes_effect_and_keeps_the_state():
    est = estimators.make("pcf")
    q = R.euler_to_quat([0.2, 0.1, 0.3])
    gyr, acc, mag = imu_from_quats(np.tile(q, (3, 1)), 0.01)
    est.batch(gyr, acc, mag, 0.01)
    before = est.state
    est.set_param("kp_1_s", "2.5")  # text from a command line or a MAVLink float: coerced
    assert est.params.kp_1_s == 2.5
    assert np.array_equal(est.state, before)
    with pytest.raises(ValueError, match=r"kp_1_s.*\[0\.0"):
        est.set_param("kp_1_s", -1.0)


# a number's unit in its name (style.md: units in names), or "dimensionless" in its doc
UNIT_SUFFIXES = ("_s", "_hz", "_rad", "_rad_s", "_rad_s2", "_1_s", "_1_s2", "_m_s2", "_deg", "_g", "_g2", "_ut")


def test_params_dataclass_fields_carry_units_and_docs():
    """Every numeric parameter names its unit (name suffix) or says it is dimensionless; every field has a
    one-sentence doc. (param() always stores a "doc" key, so checking for the key alone could not fail.)"""
    checked, missing = 0, []
    for name in estimators.NAMES:
        cls = estimators.estimator_class(name)
        for f in dataclasses.fields(cls.Params):
            doc = f.metadata.get("doc") or ""
            if len(doc.split()) < 4:
                missing.append(f"{name}.{f.name}: no one-sentence doc (declare it with base.param(default, doc))")
            numeric = isinstance(f.default, (int, float)) and not isinstance(f.default, bool)
            if numeric and not f.name.endswith(UNIT_SUFFIXES) and "dimensionless" not in doc:
                missing.append(f"{name}.{f.name}: no unit in the name and not 'dimensionless' in the doc")
            checked += 1
    assert checked >= 3 * len(estimators.NAMES)
    assert not missing, "\n".join(missing)


@pytest.mark.parametrize("name", estimators.NAMES)
def test_diagnostics_are_plain_numbers(name, stream):
    gyr, acc, mag, dt = stream
    est = estimators.make(name)
    est.batch(gyr, acc, mag, dt)
    d = est.diagnostics()
    assert d["initialised"] is True
    assert len(d["gyro_bias_rad_s"]) == 3
    for k, v in d.items():
        vals = v if isinstance(v, tuple) else (v,)
        assert all(type(x) in (bool, int, float, str) for x in vals), (k, v)


def test_acf_reports_the_diagnostics_the_daemon_needs():
    d = estimators.make("acf").diagnostics()
    for key in ("observer_disturbed", "external_acceleration", "gimbal_branch", "gyro_bias_rad_s", "initialised"):
        assert key in d


def test_update_accepts_lists_and_no_magnetometer_and_returns_a_stable_attitude():
    est = estimators.make("pcf")
    a1 = est.update([0.0, 0.0, 0.1], [0.0, 0.0, -9.81], None, 0.01)
    assert isinstance(a1, Attitude)
    q1 = a1.quat_wxyz.copy()
    est.update((0.0, 0.0, 0.1), (0.0, 0.0, -9.81), (np.nan,) * 3, 0.01)
    assert np.array_equal(a1.quat_wxyz, q1), "a returned Attitude must not change afterwards"
    with pytest.raises(ValueError):
        est.batch(np.zeros((3, 3)), np.zeros((4, 3)), None, 0.01)
