"""The ACF (section 5.3) on simulated motions: convergence, the 2.5 Hz rail shake, agreement of its two
realisations, boundedness through flips, degenerate input, batch = streaming."""
from __future__ import annotations

import numpy as np
import pytest

import estimators
from estimators import rotations as R
from estimators.acf import ACF
from estimators.acf_euler import ACFEuler
from estimators.cf import CF

G = 9.81
MAG_NED = np.array([19.0, 0.0, 45.0])  # µT: magnetic north = true north, inclination ~67°


def simulate(q_ned_from_body, dt, acc_ext_ned=None, gyro_noise=0.0, acc_noise=0.0, gyro_bias=(0, 0, 0), seed=0):
    """An IMU on the motion ``q(t)`` (N, 4): body rates from consecutive attitudes (exact over each interval),
    specific force ``Rᵀ(a − g)``, field ``Rᵀ m``; optional white noise and a constant gyro bias."""
    q = np.asarray(q_ned_from_body, dtype=float)
    n = q.shape[0]
    rng = np.random.default_rng(seed)
    dq = R.quat_mul(R.quat_conj(q[:-1]), q[1:])
    gyr = np.vstack([np.zeros((1, 3)), R.quat_log(dq) / dt])  # sample i covers (i−1, i]
    a = np.zeros((n, 3)) if acc_ext_ned is None else np.asarray(acc_ext_ned, dtype=float)
    acc = R.quat_rotate(R.quat_conj(q), a - np.array([0.0, 0.0, G]))
    mag = R.quat_rotate(R.quat_conj(q), np.broadcast_to(MAG_NED, (n, 3)))
    gyr = gyr + np.asarray(gyro_bias) + gyro_noise * rng.normal(size=gyr.shape)
    acc = acc + acc_noise * rng.normal(size=acc.shape)
    return gyr, acc, mag


def smooth_motion(n, dt, pitch_amp=0.5, roll_amp=0.5, yaw_rate=0.3):
    t = np.arange(n) * dt
    rpy = np.stack([roll_amp * np.sin(0.6 * t + 0.3), pitch_amp * np.sin(0.45 * t),
                    1.0 + yaw_rate * t + 0.4 * np.sin(0.3 * t)], axis=1)
    return R.euler_to_quat(rpy)


def tilt_error_deg(q_est, q_true):
    """Angle between the estimated and true gravity direction in the body frame (inclination error)."""
    down = np.array([0.0, 0.0, 1.0])
    ge = R.quat_rotate(R.quat_conj(q_est), down)
    gt = R.quat_rotate(R.quat_conj(q_true), down)
    return np.degrees(np.arccos(np.clip(np.sum(ge * gt, axis=-1), -1.0, 1.0)))


def angle_deg(a, b):
    return np.degrees(R.quat_angle(a, b))


def test_registry_builds_them():
    for name, cls in (("acf", ACF), ("acf-euler", ACFEuler), ("cf", CF)):
        assert type(estimators.make(name)) is cls
    assert estimators.DEFAULT == "acf"


@pytest.mark.parametrize("cls, axis", [(ACF, (1.0, 1.0, 0.0)), (ACF, (0.0, 0.0, 1.0)), (ACF, (1.0, 0.0, 1.0)),
                                       (ACFEuler, (1.0, 1.0, 0.0))])
def test_converges_from_90_degree_initial_error(cls, axis):
    """From a 90° error in tilt, in heading, or both (each with its own defaults: acf's BROAD-tuned corners, whose
    slow heading loop takes minutes; acf-euler's thesis corners)."""
    dt = 0.05
    n = 6000
    q_true = np.tile(R.euler_to_quat([0.3, -0.2, 0.8]), (n, 1))
    gyr, acc, mag = simulate(q_true, dt, gyro_noise=0.002, acc_noise=0.02, seed=3)
    est = cls()
    wrong = R.quat_mul(R.quat_from_axis_angle(axis, np.pi / 2), q_true[0])
    est.set_attitude(wrong)
    assert angle_deg(est.update(gyr[0] * 0, acc[0], mag[0], dt).quat_wxyz, q_true[0]) > 80.0
    out = est.batch(gyr[1:], acc[1:], mag[1:], dt)
    err = angle_deg(out.quat_wxyz, q_true[1:])
    assert np.max(err[-1000:]) < 0.5
    if axis[2] == 0.0 and cls is ACF:
        assert err[int(20 / dt)] < 3.0  # a tilt error is taken at once down to max_tilt_error_rad


def test_shake_at_2_5_hz_tilt_error_three_times_below_accelerometer():
    """The thesis's rail: a static tilt plus a 2.5 Hz sinusoidal linear acceleration (±4 m/s², i.e. ±16 mm)."""
    dt = 0.01
    n = 3000
    t = np.arange(n) * dt
    q_true = np.tile(R.euler_to_quat([np.radians(20.0), np.radians(-10.0), 0.5]), (n, 1))
    a_ext = np.zeros((n, 3))
    a_ext[:, 0] = 4.0 * np.sin(2 * np.pi * 2.5 * t)
    a_ext[:, 1] = 1.5 * np.sin(2 * np.pi * 2.5 * t + 0.7)
    gyr, acc, mag = simulate(q_true, dt, a_ext, gyro_noise=0.003, acc_noise=0.03, gyro_bias=(0.004, -0.003, 0.002))
    out = ACF().batch(gyr, acc, mag, dt)
    g_meas = -acc / np.linalg.norm(acc, axis=1, keepdims=True)
    g_true = R.quat_rotate(R.quat_conj(q_true), np.array([0.0, 0.0, 1.0]))
    acc_only = np.degrees(np.arccos(np.clip(np.sum(g_meas * g_true, axis=1), -1, 1)))
    acf = tilt_error_deg(out.quat_wxyz, q_true)
    tail = slice(n // 3, None)
    rms_acc = np.sqrt(np.mean(acc_only[tail] ** 2))
    rms_acf = np.sqrt(np.mean(acf[tail] ** 2))
    assert rms_acc > 10.0  # the disturbance is real
    assert rms_acf * 3.0 <= rms_acc


def test_acf_and_acf_euler_agree_within_45_degrees_of_pitch():
    dt = 0.01
    n = 4000
    q_true = smooth_motion(n, dt, pitch_amp=np.radians(40.0), roll_amp=np.radians(40.0))
    assert np.max(np.abs(R.quat_to_euler(q_true)[:, 1])) < np.radians(45.0)
    gyr, acc, mag = simulate(q_true, dt, gyro_noise=0.001, acc_noise=0.02, seed=7)
    a = ACF().batch(gyr, acc, mag, dt)
    b = ACFEuler(**vars(ACF().params)).batch(gyr, acc, mag, dt)  # the same parameters
    assert np.max(angle_deg(a.quat_wxyz, b.quat_wxyz)) <= 0.1
    assert np.max(angle_deg(a.quat_wxyz[200:], q_true[200:])) < 1.0


def test_acf_stays_bounded_through_flips():
    """A tumbling body (every axis, pitch through ±90° and upside down) with a gyro bias: the default ACF has
    no singularity and no seam; the error stays small throughout."""
    dt = 0.005
    n = 8000
    t = np.arange(n) * dt
    w_body = np.stack([2.0 * np.sin(0.7 * t), 1.6 + 0.5 * np.sin(1.1 * t), 1.2 * np.cos(0.5 * t)], axis=1)
    q = np.empty((n, 4))
    q[0] = R.euler_to_quat([0.1, 0.2, 0.3])
    for i in range(1, n):
        q[i] = R.quat_normalize(R.quat_mul(q[i - 1], R.quat_exp(w_body[i] * dt)))
    assert np.max(np.abs(R.quat_to_euler(q)[:, 1])) > np.radians(85.0)
    gyr, acc, mag = simulate(q, dt, gyro_noise=0.002, acc_noise=0.02, gyro_bias=(0.01, -0.005, 0.003), seed=5)
    out = ACF().batch(gyr, acc, mag, dt)
    err = angle_deg(out.quat_wxyz, q)
    assert np.all(np.isfinite(err))
    assert np.max(err) < 5.0


def test_thesis_mti_models_and_changed_corners_run_and_track():
    """Other corners track ideal sensors as well; the thesis's MTi models (which compensate dynamics these
    ideal simulated sensors do not have) stay bounded: the tilt within 10°; the heading, whose 0.3 rad/s ramp
    the design (expecting G_G's drift through the PCF's integrator) lags by about 0.0185/k_I ≈ 2.6 s, is held
    within max_heading_error_rad of the observer by the large-error bound."""
    dt = 0.01
    n = 3000
    q_true = smooth_motion(n, dt)
    gyr, acc, mag = simulate(q_true, dt)
    out = ACF(lowpass_corner_rad_s=5.0, highpass_corner_rad_s=0.5, lowpass_corner_mag_rad_s=1.0).batch(gyr, acc, mag, dt)
    assert np.max(angle_deg(out.quat_wxyz[500:], q_true[500:])) < 1.0
    from estimators.design import THESIS_HIGHPASS_CORNER_RAD_S, THESIS_LOWPASS_CORNER_RAD_S
    out = ACF(sensor_models="thesis-mti", highpass_corner_rad_s=THESIS_HIGHPASS_CORNER_RAD_S,
              lowpass_corner_mag_rad_s=THESIS_LOWPASS_CORNER_RAD_S).batch(gyr, acc, mag, dt)
    assert np.all(np.isfinite(out.quat_wxyz))
    assert np.max(tilt_error_deg(out.quat_wxyz[500:], q_true[500:])) < 10.0
    assert np.max(angle_deg(out.quat_wxyz[500:], q_true[500:])) < np.degrees(ACF().params.max_heading_error_rad) + 10.0


def test_set_param_keeps_the_output_continuous(tmp_path):
    dt = 0.01
    q_true = smooth_motion(2000, dt)
    gyr, acc, mag = simulate(q_true, dt)
    est = ACF()
    a = est.batch(gyr[:1000], acc[:1000], mag[:1000], dt)
    est.set_param("highpass_corner_rad_s", 0.1)
    b = est.batch(gyr[1000:], acc[1000:], mag[1000:], dt)
    assert angle_deg(a.quat_wxyz[-1], b.quat_wxyz[0]) < 0.5
    with pytest.raises(ValueError, match="right half plane"):
        est.set_param("highpass_corner_rad_s", 0.5)  # > 4× the heading corner: the compensator would be unstable
    # A user's sensor-models file with another filter order: restarts and re-aligns.
    from estimators.design import TF, SensorModels, save_sensor_models
    path = tmp_path / "models.toml"
    save_sensor_models(SensorModels(acc=TF([0.02, 1.0], [0.021, 1.0]), name="nearly-ideal"), path)
    est.set_param("sensor_models", str(path))
    c = est.batch(gyr[1000:], acc[1000:], mag[1000:], dt)
    assert est.diagnostics()["initialised"]
    assert np.max(angle_deg(c.quat_wxyz[-200:], q_true[-200:])) < 1.0
    with pytest.raises(ValueError, match="acc_norm_threshold"):
        est.set_param("acc_norm_threshold", -1.0)
    with pytest.raises(ValueError, match="sensor models"):
        est.set_param("sensor_models", "/no/such/file.toml")


def test_sample_interval_is_honoured():
    """The same motion sampled at 100 Hz and at a jittery ~200 Hz gives the same attitude."""
    q_fun = lambda t: R.euler_to_quat(np.stack([0.4 * np.sin(0.8 * t), 0.3 * np.sin(0.5 * t), 0.2 * t], 1))
    t1 = np.arange(0, 20, 0.01)
    rng = np.random.default_rng(2)
    dt2 = 0.005 * (1 + 0.3 * rng.uniform(-1, 1, 4000))
    t2 = np.concatenate([[0.0], np.cumsum(dt2)])
    outs = []
    for t in (t1, t2):
        q = q_fun(t)
        dq = R.quat_mul(R.quat_conj(q[:-1]), q[1:])
        dts = np.diff(t)
        gyr = np.vstack([np.zeros((1, 3)), R.quat_log(dq) / dts[:, None]])
        acc = R.quat_rotate(R.quat_conj(q), np.array([0.0, 0.0, -G]))
        mag = R.quat_rotate(R.quat_conj(q), np.broadcast_to(MAG_NED, (t.size, 3)))
        dt_arr = np.concatenate([[dts[0]], dts])
        out = ACF(kp_1_s=0.3).batch(gyr, acc, mag, dt_arr)
        outs.append((t, out.quat_wxyz, q))
    (ta, qa, truth_a), (tb, qb, _) = outs
    j = np.searchsorted(tb, 15.0)
    i = np.searchsorted(ta, tb[j])
    assert angle_deg(qa[i], truth_a[i]) < 0.5
    assert angle_deg(qb[j], q_fun(np.array([tb[j]]))[0]) < 0.5


def _degenerate_inputs(n=1200, dt=0.01, seed=4):
    rng = np.random.default_rng(seed)
    q_true = smooth_motion(n, dt)
    gyr, acc, mag = simulate(q_true, dt, gyro_noise=0.002, acc_noise=0.05)
    dts = np.full(n, dt)
    bad = rng.choice(np.arange(50, n - 300), 120, replace=False)
    kinds = np.arange(bad.size) % 8
    for i, k in zip(bad, kinds):
        if k == 0:
            gyr[i] = np.nan
        elif k == 1:
            acc[i] = 0.0
        elif k == 2:
            mag[i] = 0.0
        elif k == 3:
            dts[i] = 0.0
        elif k == 4:
            dts[i] = -0.01
        elif k == 5:
            acc[i] = [np.inf, 0.0, 1.0]
        elif k == 6:
            mag[i] = np.nan
        else:
            dts[i] = np.nan
    gyr[:3] = np.nan   # bad before alignment, too
    acc[:2] = np.nan
    mag[-300:-250] = np.nan  # a 6D stretch
    return q_true, gyr, acc, mag, dts


@pytest.mark.parametrize("cls", [ACF, ACFEuler, CF])
def test_degenerate_input_never_poisons_state(cls):
    q_true, gyr, acc, mag, dts = _degenerate_inputs()
    est = cls()
    out = est.batch(gyr, acc, mag, dts)
    for arr in (out.quat_wxyz, out.euler_rpy_rad, out.rates_rad_s):
        assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(np.linalg.norm(out.quat_wxyz, axis=1), 1.0, atol=1e-9)
    # Skipped propagations lose a little rotation each (no interval, no gyro); nothing worse than that:
    assert np.max(angle_deg(out.quat_wxyz[-100:], q_true[-100:])) < 15.0
    # and good data afterwards brings the estimate back.
    still = np.tile(q_true[-1], (4000, 1))
    g2, a2, m2 = simulate(still, 0.05)
    after = est.batch(g2, a2, m2, 0.05)
    assert np.max(angle_deg(after.quat_wxyz[-200:], still[-200:])) < 1.0
    d = est.diagnostics()
    for key in ("observer_disturbed", "external_acceleration", "gimbal_branch", "gyro_bias_rad_s", "initialised"):
        assert key in d
    assert d["initialised"] and all(np.isfinite(d["gyro_bias_rad_s"]))
    # All-zero and all-NaN streams: defined output, never NaN.
    e2 = cls()
    z = np.zeros((50, 3))
    for a in (z, np.full((50, 3), np.nan)):
        o = e2.batch(z, a, a, 0.01)
        assert np.all(np.isfinite(o.quat_wxyz))
    assert not e2.diagnostics()["initialised"]


@pytest.mark.parametrize("cls", [ACF, ACFEuler, CF])
def test_batch_and_streaming_agree(cls):
    q_true, gyr, acc, mag, dts = _degenerate_inputs(n=600)
    b = cls().batch(gyr, acc, mag, dts)
    s = cls()
    q = np.array([s.update(gyr[i], acc[i], mag[i], dts[i]).quat_wxyz for i in range(gyr.shape[0])])
    np.testing.assert_allclose(q, b.quat_wxyz, rtol=0, atol=1e-12)


def test_observer_flags_external_acceleration_and_cuts_the_accelerometer():
    dt = 0.01
    n = 1500
    t = np.arange(n) * dt
    q_true = np.tile(R.euler_to_quat([0.1, 0.1, 0.0]), (n, 1))
    a_ext = np.zeros((n, 3))
    a_ext[600:900, 2] = -5.0  # a sustained climb: 0.5 g upwards for 3 s (‖f‖ = 1.5 g)
    gyr, acc, mag = simulate(q_true, dt, a_ext)
    est = ACF()
    est.batch(gyr[:700], acc[:700], mag[:700], dt)
    d = est.diagnostics()
    assert d["observer_disturbed"]
    assert d["external_acceleration"] == pytest.approx(5.0, rel=0.15)
    assert d["accelerometer_weight"] < 0.2
    est.batch(gyr[700:], acc[700:], mag[700:], dt)
    assert not est.diagnostics()["observer_disturbed"]
    assert est.diagnostics()["accelerometer_weight"] > 0.95


def test_six_d_without_magnetometer():
    dt = 0.01
    q_true = smooth_motion(3000, dt, yaw_rate=0.1)
    gyr, acc, mag = simulate(q_true, dt)
    out = ACF().batch(gyr, acc, None, dt)
    assert np.max(tilt_error_deg(out.quat_wxyz, q_true)) < 2.0
    assert np.all(np.isfinite(out.quat_wxyz))
