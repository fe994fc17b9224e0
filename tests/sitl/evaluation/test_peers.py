"""The peers get FRD body-frame samples and must return NED-from-body attitudes, like our estimators."""
from __future__ import annotations

import numpy as np
import pytest

from estimators import rotations
from sitl.evaluation import peers

G = 9.81
# Earth's field in NED, dip 60° (pointing down in the northern hemisphere), µT
MAG_NED = 50.0 * np.array([np.cos(np.radians(60.0)), 0.0, np.sin(np.radians(60.0))])


def _motion(rpy0_deg, rate_deg_s, seconds=30.0, rate_hz=100.0):
    """A rigid body starting at rpy0 and turning at a constant body rate; consistent ideal IMU samples."""
    n = int(seconds * rate_hz)
    dt = 1.0 / rate_hz
    w = np.radians(np.asarray(rate_deg_s, dtype=float))
    q0 = rotations.euler_to_quat(np.radians(rpy0_deg))
    steps = rotations.quat_exp(np.outer(np.arange(n) * dt, w))  # body-rate rotation, constant axis
    q = rotations.quat_mul(q0, steps)
    q_inv = rotations.quat_conj(q)
    acc = rotations.quat_rotate(q_inv, np.array([0.0, 0.0, -G]))
    mag = rotations.quat_rotate(q_inv, MAG_NED)
    gyr = np.tile(w, (n, 1))
    return q, gyr, acc, mag, dt


CASES = [
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ((-30.0, 20.0, 40.0), (0.0, 0.0, 0.0)),
    ((178.0, 5.0, -120.0), (0.0, 0.0, 0.0)),  # a z-up sensor read as FRD: on the roll seam
    ((10.0, -15.0, 70.0), (0.0, 0.0, 20.0)),  # turning in yaw
    ((5.0, 10.0, 0.0), (15.0, 0.0, 0.0)),  # rolling over continuously
]


@pytest.mark.parametrize("name", peers.PEER_NAMES)
@pytest.mark.parametrize("rpy0, rate", CASES)
def test_peer_tracks_a_known_attitude_in_ned(name, rpy0, rate):
    if not peers.available(name):
        pytest.skip(f"{name} is not installed (pip install 'acf-bridge[bench]')")
    q_true, gyr, acc, mag, dt = _motion(rpy0, rate)
    out = peers.make_peer(name).batch(gyr, acc, mag, dt)
    assert out.quat_wxyz.shape == q_true.shape
    err_deg = np.degrees(rotations.quat_angle(out.quat_wxyz, q_true))
    # after the peers' start-up (Fusion ramps for 3 s, VQF's tau_acc is 3 s), within 1.5°
    assert np.max(err_deg[len(err_deg) // 2:]) < 1.5, f"{name}: max error {np.max(err_deg[len(err_deg) // 2:]):.2f} deg"
    euler = rotations.quat_to_euler(out.quat_wxyz[-1])
    assert np.allclose(rotations.euler_to_quat(euler), rotations.quat_canonical(out.quat_wxyz[-1]), atol=1e-9) or \
        np.allclose(rotations.euler_to_quat(euler), -rotations.quat_canonical(out.quat_wxyz[-1]), atol=1e-9)


@pytest.mark.parametrize("name", peers.PEER_NAMES)
def test_peer_runs_6d_without_magnetometer(name):
    if not peers.available(name):
        pytest.skip(f"{name} is not installed")
    q_true, gyr, acc, _, dt = _motion((20.0, -10.0, 0.0), (0.0, 0.0, 0.0), seconds=20.0)
    out = peers.make_peer(name).batch(gyr, acc, np.full_like(acc, np.nan), dt)
    roll_pitch = np.degrees(out.euler_rpy_rad[-1, :2])
    assert np.allclose(roll_pitch, [20.0, -10.0], atol=1.0)


def test_unknown_peer_and_parameter_say_what_exists():
    with pytest.raises(ValueError, match="vqf-offline"):
        peers.make_peer("vqff")
    with pytest.raises(ValueError, match="tau_acc_s"):
        peers.make_peer("vqf", tau_ac=1.0)


def test_missing_package_names_the_extra(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "vqf" or name.startswith("vqf."):
            raise ImportError("No module named 'vqf'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    monkeypatch.delitem(__import__("sys").modules, "vqf", raising=False)
    _, gyr, acc, mag, dt = _motion((0, 0, 0), (0, 0, 0), seconds=1.0)
    with pytest.raises(RuntimeError, match=r"pip install 'acf-bridge\[bench\]'"):
        peers.make_peer("vqf").batch(gyr, acc, mag, dt)
