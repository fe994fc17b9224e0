"""sitl.sim.scenarios and sitl.sim.imu_model: exact kinematics of the chapter-6 experiments, and the IMU's errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.rotations import (
    MOUNTING_Z_UP,
    quat_angle,
    quat_conj,
    quat_exp,
    quat_mul,
    quat_rotate,
    quat_to_euler,
    sensor_to_body,
)
from sitl.sim import scenarios
from sitl.sim.imu_model import ImuModel, field_ned
from sitl.loaders import RecordingError, load

G = 9.81
ALL = [name for name, _ in scenarios.list_scenarios()]


def integrate_gyro(rec) -> np.ndarray:
    """Attitude from the gyro alone, from the true initial attitude: sample k is the mean rate over
    (t_{k−1}, t_k] (docs/architecture.md), so q_k = q_{k−1} ⊗ Exp(ω_k·Δt) with no integration error."""
    q = np.empty((len(rec), 4))
    q[0] = rec.ref_quat_wxyz[0]
    w = rec.gyr_rad_s
    dt = np.diff(rec.t_s)
    for k in range(len(rec) - 1):
        q[k + 1] = quat_mul(q[k], quat_exp(w[k + 1] * dt[k]))
    return q


def test_registry_has_every_chapter_6_experiment_with_a_description():
    for name in ("sine", "dual-axis", "steps", "shake", "accel-decel", "turntable-r10-v60", "turntable-r20-v30",
                 "turntable-r20-v60", "turntable-sine-0.2", "turntable-sine-0.4"):
        assert name in scenarios.SCENARIOS
    for name, text in scenarios.list_scenarios():
        assert text and "\n" not in text, name


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("tilt", ["001&tilt_deg=0", "101&tilt_deg=30", "011&tilt_deg=60"])
def test_perfect_imu_gyro_integrates_to_the_true_attitude(name, tilt):
    rec = load(f"scenario:{name}?imu=ideal&tilt={tilt}&duration_s=15")
    q = integrate_gyro(rec)
    # interval means: exact up to rounding (the old instantaneous samples were 0.16° off on a 0.5 Hz sine)
    assert np.degrees(quat_angle(q, rec.ref_quat_wxyz)).max() < 1e-6


@pytest.mark.parametrize("name", ALL)
def test_perfect_imu_accelerometer_and_magnetometer_give_the_tilt_and_field_without_linear_acceleration(name):
    rec = load(f"scenario:{name}?imu=ideal&tilt=100&tilt_deg=30&duration_s=15")
    still = np.linalg.norm(rec.meta["truth"]["acc_ned_m_s2"], axis=1) == 0
    assert still.any()
    r_t = quat_conj(rec.ref_quat_wxyz[still])
    np.testing.assert_allclose(rec.acc_m_s2[still], quat_rotate(r_t, np.array([0, 0, -G])), atol=1e-12)
    np.testing.assert_allclose(rec.mag[still], quat_rotate(r_t, field_ned(50.0, 35.0)), atol=1e-12)
    # roll and pitch from gravity, (2.10)/(2.11), in the body frame, equal the true body attitude
    acc_b = sensor_to_body(rec.acc_m_s2[still], rec.q_body_from_sensor)
    g_hat = -acc_b / np.linalg.norm(acc_b, axis=1, keepdims=True)
    pitch = np.arcsin(-g_hat[:, 0])
    roll = np.arctan2(g_hat[:, 1], g_hat[:, 2])
    true = quat_to_euler(rec.meta["truth"]["q_ned_from_body"][still])
    ok = np.abs(true[:, 1]) < math.radians(80)
    np.testing.assert_allclose(pitch[ok], true[ok, 1], atol=1e-9)
    np.testing.assert_allclose(roll[ok], true[ok, 0], atol=1e-9)


def test_sensor_frame_is_the_mti_z_up_frame_by_default():
    rec = load("scenario:static?imu=ideal&duration_s=1")
    np.testing.assert_array_equal(rec.q_body_from_sensor, MOUNTING_Z_UP)
    np.testing.assert_allclose(rec.acc_m_s2[0], [0, 0, +G], atol=1e-12)  # z up reads +g at rest
    frd = load("scenario:static?imu=ideal&duration_s=1&mounting=identity")
    np.testing.assert_allclose(frd.acc_m_s2[0], [0, 0, -G], atol=1e-12)


@pytest.mark.parametrize("name", ["shake", "accel-decel", "turntable-r20-v60", "turntable-sine-0.4"])
def test_linear_acceleration_is_the_second_derivative_of_the_position(name):
    sc, p, _ = scenarios.parse_spec(f"{name}?yaw_deg=40")
    h = 1e-4
    t = np.linspace(p["rest_s"] + 0.05, 14.0, 400)
    pos = lambda tt: scenarios.true_signals(sc, p, tt).pos_ned_m  # noqa: E731
    acc_fd = (pos(t + h) - 2 * pos(t) + pos(t - h)) / h**2
    acc = scenarios.true_signals(sc, p, t).acc_ned_m_s2
    acc_of = lambda tt: scenarios.true_signals(sc, p, tt).acc_ned_m_s2  # noqa: E731
    # where the acceleration jumps (accel-decel's segment ends) the difference quotient straddles the jump
    smooth = np.all((acc_of(t - h) == acc) & (acc_of(t + h) == acc), axis=1) if name == "accel-decel" else slice(None)
    np.testing.assert_allclose(acc_fd[smooth], acc[smooth], atol=2e-3)
    assert np.abs(acc).max() > 0.1


def test_turntable_centripetal_acceleration_and_rate():
    rec = load("scenario:turntable-r20-v60?imu=ideal&duration_s=10")
    w = math.radians(60.0)
    steady = rec.t_s > 2.0 + 1.0 + 0.1  # after rest and spin-up
    np.testing.assert_allclose(np.linalg.norm(rec.meta["truth"]["acc_ned_m_s2"][steady], axis=1), 0.2 * w * w,
                               rtol=1e-12)
    np.testing.assert_allclose(rec.meta["truth"]["gyr_body_rad_s"][steady], np.tile([0, 0, w], (steady.sum(), 1)),
                               atol=1e-12)
    # the specific force's horizontal part points to the centre: radial inward in the body frame (x outward)
    f_b = sensor_to_body(rec.acc_m_s2[steady], rec.q_body_from_sensor)
    np.testing.assert_allclose(f_b[:, 0], -0.2 * w * w, atol=1e-12)


def test_dual_axis_holds_roll_at_the_tilt_while_pitch_swings():
    rec = load("scenario:dual-axis?imu=ideal&duration_s=20")
    rpy = np.degrees(quat_to_euler(rec.meta["truth"]["q_ned_from_body"]))
    assert abs(rpy[-1000:, 1]).max() == pytest.approx(10.0, abs=0.5)
    # rotating about the fixed Y after a 20° tilt about X: pitch's amplitude is ±10°, roll stays near 20°
    assert np.all(np.abs(rpy[:, 0] - 20.0) < 1.0)


def test_same_seed_same_recording_other_seed_other_noise():
    a = load("scenario:shake?seed=3&duration_s=5")
    b = load("scenario:shake?seed=3&duration_s=5")
    c = load("scenario:shake?seed=4&duration_s=5")
    np.testing.assert_array_equal(a.gyr_rad_s, b.gyr_rad_s)
    np.testing.assert_array_equal(a.mag, b.mag)
    assert not np.array_equal(a.gyr_rad_s, c.gyr_rad_s)
    np.testing.assert_array_equal(a.ref_quat_wxyz, c.ref_quat_wxyz)  # the truth does not depend on the seed


def test_noise_density_bias_and_walk_have_the_stated_sizes():
    rate = 200.0
    rec = load(f"scenario:static?duration_s=60&rate_hz={rate:g}&imu=ideal&mounting=identity"
               "&gyr_noise_rad_s_rthz=0.001&acc_noise_m_s2_rthz=0.002&mag_noise_ut=0.3&gyr_bias_rad_s=0.01")
    bias = rec.meta["truth"]["gyr_bias_rad_s"]
    assert np.ptp(bias, axis=0).max() == 0.0  # no walk asked for
    gyro_noise = rec.gyr_rad_s - bias
    np.testing.assert_allclose(gyro_noise.std(axis=0), 0.001 * math.sqrt(rate), rtol=0.05)
    np.testing.assert_allclose((rec.acc_m_s2 - [0, 0, -G]).std(axis=0), 0.002 * math.sqrt(rate), rtol=0.05)
    np.testing.assert_allclose((rec.mag - rec.mag.mean(axis=0)).std(axis=0), 0.3, rtol=0.05)
    walks = np.array([
        load(f"scenario:static?duration_s=10&imu=ideal&gyr_bias_walk_rad_s_rts=0.01&seed={s}")
        .meta["truth"]["gyr_bias_rad_s"][-1] for s in range(40)
    ])
    assert walks.std() == pytest.approx(0.01 * math.sqrt(10.0), rel=0.25)  # random walk: σ_w·√t


def test_saturation_clips_at_the_mti_range_and_flags_it():
    # a ±60° sine at 1 Hz peaks at 377 °/s: beyond the MTi's ±300 °/s
    rec = load("scenario:sine?freq_hz=1&amp_deg=60&duration_s=6&imu=mti&gyr_noise_rad_s_rthz=0&gyr_bias_rad_s=0"
               "&gyr_bias_walk_rad_s_rts=0")
    assert np.abs(rec.gyr_rad_s).max() == pytest.approx(math.radians(300.0))
    assert rec.meta["clipped"].any() and not rec.meta["clipped"][: int(2.0 * rec.rate_hz)].any()
    assert ImuModel.preset("mti").acc_range_m_s2 == pytest.approx(5 * 9.80665)


def _amplitude(x: np.ndarray, t: np.ndarray, f: float) -> float:
    w = 2 * math.pi * f
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    c, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return float(math.hypot(c[0], c[1]))


def test_sensor_dynamics_follow_the_thesis_models():
    from estimators.design import load_sensor_models

    models = load_sensor_models("thesis-mti")
    f = 2.0
    spec = f"scenario:sine?axis=z&freq_hz={f:g}&amp_deg=5&duration_s=14&imu=ideal&mounting=identity&rate_hz=100"
    ideal = load(spec)
    dyn = load(spec + "&sensor_models=thesis-mti")
    late = ideal.t_s > 8.0
    s = 2j * math.pi * f
    # G_M (3.2) on the magnetometer: the north component swings with yaw
    ratio_m = _amplitude(dyn.mag[late, 1], dyn.t_s[late], f) / _amplitude(ideal.mag[late, 1], ideal.t_s[late], f)
    assert ratio_m == pytest.approx(abs(np.polyval(models.mag.num, s) / np.polyval(models.mag.den, s)), rel=0.01)
    # G_A (3.1) on the accelerometer: a small pitch swing
    spec_y = spec.replace("axis=z", "axis=y")
    ideal_y, dyn_y = load(spec_y), load(spec_y + "&sensor_models=thesis-mti")
    ratio_a = (_amplitude(dyn_y.acc_m_s2[late, 0], dyn_y.t_s[late], f)
               / _amplitude(ideal_y.acc_m_s2[late, 0], ideal_y.t_s[late], f))
    assert ratio_a == pytest.approx(abs(np.polyval(models.acc.num, s)), rel=0.01)  # 1.238 at 2 Hz
    # at rest the dynamics change nothing (unit DC gain of G_A and G_M)
    np.testing.assert_allclose(dyn.acc_m_s2[:100], ideal.acc_m_s2[:100], atol=1e-9)


def test_table_6_2_expands_every_tilt_state_and_each_loads():
    inputs = scenarios.table_6_2("turntable-r10-v60", duration_s=3.0)
    assert len(inputs) == 20
    for spec in inputs:
        rec = load(spec)
        assert len(rec) == 300
    tilt90 = load("scenario:shake?imu=ideal&tilt=010&tilt_deg=90&duration_s=3")
    rpy = quat_to_euler(tilt90.meta["truth"]["q_ned_from_body"][0])
    assert math.degrees(rpy[1]) == pytest.approx(90.0, abs=1e-6)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("scenario:nope", r"unknown scenario 'nope'; known: static, sine"),
        ("scenario:sine?freq=1", r"unknown parameter 'freq'; valid: .*freq_hz"),
        ("scenario:sine?freq_hz=fast", r"freq_hz='fast' is not float"),
        ("scenario:sine?axis=w", r"axis='w': give x, y or z"),
        ("scenario:shake?tilt=111", r"tilt='111': table 6.2 has the states 001, 010, 011, 100, 101"),
        ("scenario:sine?imu=cheap", r"IMU model preset 'cheap'"),
    ],
)
def test_bad_specs_say_what_is_valid(spec, message):
    with pytest.raises(RecordingError, match=message):
        load(spec)


def test_brief_example_spec_with_html_escaped_ampersands():
    rec = load("scenario:sine?axis=x&amp;freq_hz=0.5&amp;amp_deg=10&amp;duration_s=20&amp;rate_hz=100&amp;seed=1")
    assert rec.meta["params"]["axis"] == "x" and rec.meta["params"]["seed"] == 1 and len(rec) == 2000
    roll = np.degrees(quat_to_euler(rec.meta["truth"]["q_ned_from_body"])[:, 0])
    assert np.abs(roll).max() == pytest.approx(10.0, abs=0.01)


def test_gyro_dynamics_add_the_integral_term_of_the_thesis_model():
    # (3.3) G_G = (s + c)/s on the rate: ω_measured = ω + c·∫ω, so on a turntable the z rate gains c·ψ
    from estimators.design import load_sensor_models

    gyro = load_sensor_models("thesis-mti").gyro
    c = float(gyro.num[-1] / gyro.num[0])
    spec = "scenario:turntable-r10-v60?imu=ideal&mounting=identity&duration_s=10"
    ideal, dyn = load(spec), load(spec + "&sensor_models=thesis-mti")
    psi = np.concatenate(([0.0], np.cumsum(0.5 * (ideal.gyr_rad_s[1:, 2] + ideal.gyr_rad_s[:-1, 2]) / ideal.rate_hz)))
    np.testing.assert_allclose(dyn.gyr_rad_s[:, 2] - ideal.gyr_rad_s[:, 2], c * psi, atol=2e-4)
    assert c * psi[-1] > 0.05  # the term is large enough for the check to mean something
