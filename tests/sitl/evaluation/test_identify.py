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


def _chirp(seconds, f0, f1, amp_rad):
    """A logarithmic sine sweep and its exact first and second derivatives."""
    t = np.arange(0.0, seconds, 1.0 / RATE_HZ)
    k = np.log(f1 / f0) / seconds
    f = f0 * np.exp(k * t)
    theta = 2 * np.pi * f0 * (np.exp(k * t) - 1.0) / k
    d1, d2 = 2 * np.pi * f, 2 * np.pi * f * k
    x = amp_rad * np.sin(theta)
    dx = amp_rad * np.cos(theta) * d1
    ddx = -amp_rad * np.sin(theta) * d1 ** 2 + amp_rad * np.cos(theta) * d2
    return t, x, dx, ddx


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
    p = dphi + C_GYRO * phi + bias_rad_s  # ∫p = (1 + c/s)·φ: G_G = (s + c)/s, plus a gyro bias
    gyr = np.column_stack([p, zero, zero])
    return _recording(t, np.column_stack([phi, zero, zero]), np.column_stack([phi_acc, zero, zero]),
                      np.column_stack([phi, zero, zero]), gyr)


def yaw_sweep():
    t, psi, dpsi, _ = _chirp(400.0, 0.01, 3.0, np.radians(30.0))
    zero = np.zeros_like(t)
    _, psi_mag, _ = signal.lsim(([W_MAG], [1.0, W_MAG]), psi, t)  # G_M = ω/(s + ω)
    gyr = np.column_stack([zero, zero, dpsi + C_GYRO * psi])
    return _recording(t, np.column_stack([zero, zero, psi]), np.column_stack([zero, zero, psi]),
                      np.column_stack([zero, zero, psi_mag]), gyr)


def test_roll_sweep_recovers_the_accelerometer_and_gyro_models():
    res = identify.identify(roll_sweep())
    assert set(res) == {"acc", "gyro"}
    acc = res["acc"].params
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
    """End to end with sitl.scenarios: a yaw sweep of an MTi with the thesis's dynamics (3.1)–(3.3)."""
    from sitl.loaders import load

    rec = load("scenario:sweep?sensor_models=thesis-mti&imu=ideal&axis=z&amp_deg=5"
               "&freqs_hz=0.05,0.1,0.2,0.5,1,2,3&cycles=6")
    res = identify.identify(rec)
    assert res["mag"].params["corner_rad_s"] == pytest.approx(W_MAG, rel=0.02)
    assert res["gyro"].params["c_rad_s"] == pytest.approx(C_GYRO, rel=0.02)
