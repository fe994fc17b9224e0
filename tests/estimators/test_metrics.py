"""BROAD's error metric on hand-computed quaternion pairs (Laidig et al. 2021; ../shared/data/broad/README.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from estimators import rotations
from estimators.metrics import broad_errors_rad, broad_rmse_deg


def q_axis(axis, deg):
    h = math.radians(deg) / 2
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([math.cos(h), *(math.sin(h) * a)])


R = rotations.quat_normalize(np.array([0.8, 0.1, -0.3, 0.5]))  # some reference orientation
Z, X = (0, 0, 1), (1, 0, 0)


def deg(errors):
    return [math.degrees(float(e)) for e in errors]


def test_equal_and_sign_flipped_quaternions_have_zero_error():
    for q in (R, -R):
        assert deg(broad_errors_rad(q, R)) == pytest.approx([0, 0, 0], abs=1e-6)


def test_error_about_the_vertical_is_all_heading():
    # e = q ⊗ r⁻¹ = Rz(10°): e_w = cos 5°, e_z = sin 5°; heading 2·atan(tan 5°) = 10°, inclination 0
    q = rotations.quat_mul(q_axis(Z, 10), R)
    assert deg(broad_errors_rad(q, R)) == pytest.approx([10, 10, 0], abs=1e-9)


def test_error_about_a_horizontal_axis_is_all_inclination():
    q = rotations.quat_mul(q_axis(X, 7), R)
    assert deg(broad_errors_rad(q, R)) == pytest.approx([7, 0, 7], abs=1e-9)


def test_combined_error_splits_into_heading_and_inclination():
    # e = Rz(30°) ⊗ Rx(40°) = (c15·c20, c15·s20, s15·s20, s15·c20)
    # total 2·acos(c15·c20); heading 2·atan(s15·c20 / c15·c20) = 30°; inclination 2·acos(√(c15²c20² + s15²c20²)) = 40°
    q = rotations.quat_mul(rotations.quat_mul(q_axis(Z, 30), q_axis(X, 40)), R)
    c15, c20 = math.cos(math.radians(15)), math.cos(math.radians(20))
    total = math.degrees(2 * math.acos(c15 * c20))
    assert total == pytest.approx(49.6284, abs=1e-3)
    assert deg(broad_errors_rad(q, R)) == pytest.approx([total, 30, 40], abs=1e-9)


def test_half_turn_in_heading_is_180_degrees():
    q = rotations.quat_mul(q_axis(Z, 180), R)
    assert deg(broad_errors_rad(q, R)) == pytest.approx([180, 180, 0], abs=1e-6)


def test_rmse_over_movement_excludes_nan_reference_samples():
    # samples: heading errors 3° and 4°, one NaN reference (excluded), one 90° error outside the movement mask
    ref = np.tile(R, (4, 1))
    ref[2] = np.nan
    est = np.stack([
        rotations.quat_mul(q_axis(Z, 3), R),
        rotations.quat_mul(q_axis(Z, -4), R),
        rotations.quat_mul(q_axis(X, 50), R),
        rotations.quat_mul(q_axis(X, 90), R),
    ])
    movement = np.array([True, True, True, False])
    out = broad_rmse_deg(est, ref, movement)
    assert out["n_samples"] == 2
    assert out["total_rmse_deg"] == pytest.approx(math.sqrt((9 + 16) / 2), abs=1e-9)
    assert out["heading_rmse_deg"] == pytest.approx(math.sqrt(12.5), abs=1e-9)
    assert out["inclination_rmse_deg"] == pytest.approx(0.0, abs=1e-6)


def test_no_valid_sample_gives_nan_not_zero():
    out = broad_rmse_deg(np.tile(R, (3, 1)), np.full((3, 4), np.nan))
    assert out["n_samples"] == 0 and math.isnan(out["total_rmse_deg"])


def test_enu_and_ned_give_the_same_numbers():
    rng = np.random.default_rng(1)
    q = rotations.quat_normalize(rng.normal(size=(50, 4)))
    r = rotations.quat_normalize(rng.normal(size=(50, 4)))
    enu = broad_errors_rad(q, r)
    ned = broad_errors_rad(rotations.enu_to_ned_quat(q), rotations.enu_to_ned_quat(r))
    for a, b in zip(enu, ned):
        assert np.allclose(a, b, atol=1e-12)
