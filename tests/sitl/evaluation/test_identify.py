"""`acf-bridge identify`: chapter 3's sensor models recovered from sweeps whose sensor paths are known."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from bridge.cli import main
from estimators import design, rotations
from sitl.evaluation import identify
from sitl.loaders import Recording

G = 9.81
MAG_NED = 50.0 * np.array([np.cos(np.radians(60.0)), 0.0, np.sin(np.radians(60.0))])
RATE_HZ = 100.0
# the thesis's MTi models: (3.1) tau 0.1 s and 0.05 s, (3.2) 50.265 rad/s, (3.3) c = 0.0185 rad/s
TAU1, TAU2, W_MAG, C_GYRO = 0.1, 0.05, 50.265, 0.0185


def _chirp_at(t, seconds, f0, f1, amp_rad):
    """A logarithmic sine sweep at times t and its exact first and second derivatives."""
    k = np.log(f1 / f0) / seconds
    f = f0 * np.exp(k * t)
    theta = 2 * np.pi * f0 * (np.exp(k * t) - 1.0) / k
    d1, d2 = 2 * np.pi * f, 2 * np.pi * f * k
    x = amp_rad * np.sin(theta)
    dx = amp_rad * np.cos(theta) * d1
    ddx = -amp_rad * np.sin(theta) * d1 ** 2 + amp_rad * np.cos(theta) * d2
    return x, dx, ddx


def _chirp(seconds, f0, f1, amp_rad):
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    return (t, *_chirp_at(t, seconds, f0, f1, amp_rad))


def _interval_mean_rate(t, seconds, f0, f1, amp_rad, c):
    """The gyro sample of (1 + c/s)·x: the mean rate over (t_{k−1}, t_k] (docs/architecture.md), i.e. the
    increment of x plus c times x's integral over the interval (trapezoid), divided by the interval."""
    x1 = _chirp_at(t, seconds, f0, f1, amp_rad)[0]
    x0 = _chirp_at(t - 1.0 / RATE_HZ, seconds, f0, f1, amp_rad)[0]
    return (x1 - x0) * RATE_HZ + c * 0.5 * (x0 + x1)


def _recording(t, rpy_true, rpy_acc, rpy_mag, gyr):
    q_true = rotations.euler_to_quat(rpy_true)
    acc = rotations.quat_rotate(rotations.quat_conj(rotations.euler_to_quat(rpy_acc)), np.array([0.0, 0.0, -G]))
    mag = rotations.quat_rotate(rotations.quat_conj(rotations.euler_to_quat(rpy_mag)), MAG_NED)
    return Recording(name="sweep", t_s=t, gyr_rad_s=gyr, acc_m_s2=acc, mag=mag, mag_unit="uT",
                     q_body_from_sensor=rotations.IDENTITY, ref_quat_wxyz=q_true, rate_hz=RATE_HZ)


def roll_sweep(bias_rad_s=0.002):
    t, phi, dphi, ddphi = _chirp(400.0, 0.01, 3.0, np.radians(10.0))
    zero = np.zeros_like(t)
    phi_acc = phi + (TAU1 + TAU2) * dphi + TAU1 * TAU2 * ddphi  # G_A = (τ1 s + 1)(τ2 s + 1)
    p = _interval_mean_rate(t, 400.0, 0.01, 3.0, np.radians(10.0), C_GYRO) + bias_rad_s  # G_G = (s + c)/s, + bias
    gyr = np.column_stack([p, zero, zero])
    return _recording(t, np.column_stack([phi, zero, zero]), np.column_stack([phi_acc, zero, zero]),
                      np.column_stack([phi, zero, zero]), gyr)


def yaw_sweep():
    t, psi, dpsi, _ = _chirp(400.0, 0.01, 3.0, np.radians(30.0))
    zero = np.zeros_like(t)
    _, psi_mag, _ = signal.lsim(([W_MAG], [1.0, W_MAG]), psi, t)  # G_M = ω/(s + ω)
    gyr = np.column_stack([zero, zero, _interval_mean_rate(t, 400.0, 0.01, 3.0, np.radians(30.0), C_GYRO)])
    return _recording(t, np.column_stack([zero, zero, psi]), np.column_stack([zero, zero, psi]),
                      np.column_stack([zero, zero, psi_mag]), gyr)


def test_roll_sweep_recovers_the_accelerometer_and_gyro_models():
    res = identify.identify(roll_sweep())
    assert set(res) == {"acc", "gyro"}
    acc = res["acc"].params
    assert acc["a1_s"] == pytest.approx(TAU1 + TAU2, rel=0.05) and acc["a2_s2"] == pytest.approx(TAU1 * TAU2, rel=0.05)
    assert acc["tau1_s"] == pytest.approx(TAU1, rel=0.05)
    assert acc["tau2_s"] == pytest.approx(TAU2, rel=0.05)
    assert res["gyro"].params["c_rad_s"] == pytest.approx(C_GYRO, rel=0.02)


def test_yaw_sweep_recovers_the_magnetometer_model():
    res = identify.identify(yaw_sweep())
    assert set(res) == {"mag", "gyro"}
    assert res["mag"].params["corner_rad_s"] == pytest.approx(W_MAG, rel=0.02)


def test_identify_writes_a_file_the_design_accepts(tmp_path, monkeypatch, capsys):
    import sitl.loaders

    rec = roll_sweep()
    monkeypatch.setattr(sitl.loaders, "load", lambda _: rec)  # INPUT goes through sitl.loaders.load
    out = tmp_path / "mti.toml"
    assert main(["identify", "sweep.bin", "--out", str(out), "--plot", str(tmp_path)]) == 0
    assert "G_A" in capsys.readouterr().out
    models = design.load_sensor_models(out)
    # G_A(10j) = (1 + 1j)(1 + 0.5j) for the thesis's time constants
    assert models.acc.freqresp(np.array([10.0]))[0] == pytest.approx((1 + 1j) * (1 + 0.5j), rel=0.05)
    assert models.mag.dcgain() == 1.0  # not excited by a roll sweep: left ideal
    assert main(["design", "--sensor-models", str(out), "--rate", "100"]) == 0
    assert (tmp_path / "identify_acc.png").stat().st_size > 10_000


def test_identify_recovers_the_simulated_mti_from_a_scenario_sweep():
    """End to end with sitl.sim.scenarios: a yaw sweep of an MTi with the thesis's dynamics (3.1)–(3.3)."""
    from sitl.loaders import load

    rec = load("scenario:sweep?sensor_models=thesis-mti&imu=ideal&axis=z&amp_deg=5"
               "&freqs_hz=0.05,0.1,0.2,0.5,1,2,3&cycles=6")
    res = identify.identify(rec)
    assert res["mag"].params["corner_rad_s"] == pytest.approx(W_MAG, rel=0.02)
    assert res["gyro"].params["c_rad_s"] == pytest.approx(C_GYRO, rel=0.02)


@pytest.fixture(scope="module")
def mti_sweeps():
    """Stepped-sine sweeps of a simulated thesis-mti MTi (sitl.sim.scenarios), pitch and yaw, every frequency fitted."""
    from sitl.loaders import load

    spec = "scenario:sweep?sensor_models=thesis-mti&imu=ideal&amp_deg=5&freqs_hz=0.1,0.2,0.3,0.5,1,2,3&cycles=6"
    return identify.identify(load(spec + "&axis=y")), identify.identify(load(spec + "&axis=z"))


def test_stepped_sweep_recovers_every_coefficient_within_five_percent(mti_sweeps):
    pitch, yaw = mti_sweeps
    assert pitch["acc"].w_rad_s.size == 7 and yaw["mag"].w_rad_s.size == 7  # every frequency of the sweep seen
    true = design.SensorModels.preset("thesis-mti")
    found = identify.sensor_models({"acc": pitch["acc"], "gyro": pitch["gyro"], "mag": yaw["mag"]})
    for got, want in ((found.acc, true.acc), (found.mag, true.mag), (found.gyro, true.gyro)):
        got, want = got.normalised(0), want.normalised(0)  # leading denominator coefficient 1
        assert got.num.size == want.num.size and got.den.size == want.den.size
        for a, b in zip(np.r_[got.num, got.den], np.r_[want.num, want.den]):
            assert a == pytest.approx(b, rel=0.05, abs=1e-12), (got, want)
    assert yaw["gyro"].params["c_rad_s"] == pytest.approx(C_GYRO, rel=0.05)


def test_design_from_identified_models_is_within_a_fifth_of_a_decibel(mti_sweeps):
    pitch, yaw = mti_sweeps
    found = identify.sensor_models({"acc": pitch["acc"], "gyro": pitch["gyro"], "mag": yaw["mag"]})
    w = np.logspace(-2, 1.7, 200)
    for kp in (None, 0.5):  # cf's design and acf's (PCF-fed paths, k_I 0.007)
        d_true = design.Design(models=design.SensorModels.preset("thesis-mti"), observer_kp_1_s=kp, observer_ki_1_s2=0.007)
        d_found = design.Design(models=found, observer_kp_1_s=kp, observer_ki_1_s2=0.007)
        for c_true, c_found in ((d_true.c_ag_final, d_found.c_ag_final), (d_true.c_mg, d_found.c_mg)):
            diff_db = 20 * np.log10(np.abs(c_found.freqresp(w) / c_true.freqresp(w)))
            assert np.max(np.abs(diff_db)) < 0.2


def stepped_pitch_sweep(freqs_hz=(0.1, 0.2, 0.5, 1.0, 2.0), cycles=4, amp_rad=np.radians(10.0)):
    """A user's stepped-sine pitch recording, made here (not by sitl.sim): per frequency a one-cycle sin² ramp,
    ``cycles`` full cycles, a one-cycle ramp down and 1 s at rest. The paths on a grid ten times finer: G_A by
    the angle's derivatives, G_G by its integral; each gyro sample the mean rate over (t_{k−1}, t_k]."""
    fine = 10
    starts, t0 = [], 2.0
    for f in freqs_hz:
        starts.append((t0, (cycles + 2) / f, f))
        t0 += (cycles + 2) / f + 1.0
    tf = np.arange(int(round((t0 + 1.0) * RATE_HZ * fine)) + 1) / (RATE_HZ * fine)
    th = np.zeros_like(tf)
    for s0, length, f in starts:
        tau = tf - s0
        env = np.clip(np.minimum(tau, length - tau) * f, 0.0, 1.0)
        th += amp_rad * np.sin(0.5 * np.pi * env) ** 2 * np.sin(2 * np.pi * f * tau) * ((tau >= 0) & (tau <= length))
    d1 = np.gradient(th, tf)
    th_acc = th + (TAU1 + TAU2) * d1 + TAU1 * TAU2 * np.gradient(d1, tf)
    th_gyr = th + C_GYRO * np.concatenate([[0.0], np.cumsum(0.5 * (th[1:] + th[:-1]) * np.diff(tf))])
    k = slice(None, None, fine)
    t, zero = tf[k], np.zeros(tf[k].size)
    rate = np.diff(th_gyr[k], prepend=0.0) * RATE_HZ
    gyr = np.column_stack([zero, rate, zero])
    return _recording(t, np.column_stack([zero, th[k], zero]), np.column_stack([zero, th_acc[k], zero]),
                      np.column_stack([zero, th[k], zero]), gyr)


def test_identify_fits_each_frequency_of_a_users_stepped_sine(tmp_path, monkeypatch, capsys):
    """--freqs-hz: a stepped sine from outside sitl.sim is fitted per frequency (not by Welch), every coefficient
    within 5 %, and the responses are written through the one JSON helper."""
    import json

    import sitl.loaders

    freqs = (0.1, 0.2, 0.5, 1.0, 2.0)
    rec = stepped_pitch_sweep(freqs)
    monkeypatch.setattr(sitl.loaders, "load", lambda _: rec)
    out, js = tmp_path / "m.toml", tmp_path / "m.json"
    assert main(["identify", "sweep.csv", "--axis", "pitch", "--freqs-hz", ",".join(map(str, freqs)),
                 "--out", str(out), "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["paths"]["acc"]["w_rad_s"] == pytest.approx([2 * np.pi * f for f in freqs])
    found = design.load_sensor_models(out)
    assert found.acc.num == pytest.approx([TAU1 * TAU2, TAU1 + TAU2, 1.0], rel=0.05)
    assert found.gyro.num == pytest.approx([1.0, C_GYRO], rel=0.05)
