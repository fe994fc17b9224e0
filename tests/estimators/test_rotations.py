"""Rotations, frames and the BROAD metric: vectorised functions against each other and the numba twins."""
from __future__ import annotations

import numpy as np
import pytest

from estimators import _kernels as K
from estimators import rotations as R
from estimators.metrics import broad_errors_rad, broad_rmse_deg


def random_quats(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def same_rotation(a, b, tol):
    return np.all(R.quat_angle(a, b) < tol)


def test_matrix_and_quaternion_round_trip():
    q = random_quats(500)
    q2 = R.matrix_to_quat(R.quat_to_matrix(q))
    assert np.allclose(R.quat_canonical(q), q2, atol=1e-12)


def test_euler_round_trip_and_matrix_agree():
    rng = np.random.default_rng(1)
    rpy = np.column_stack([rng.uniform(-np.pi, np.pi, 500), rng.uniform(-1.5, 1.5, 500),
                           rng.uniform(-np.pi, np.pi, 500)])
    assert np.allclose(R.quat_to_euler(R.euler_to_quat(rpy)), rpy, atol=1e-12)
    assert np.allclose(R.quat_to_matrix(R.euler_to_quat(rpy)), R.euler_to_matrix(rpy), atol=1e-12)
    assert np.allclose(R.matrix_to_euler(R.euler_to_matrix(rpy)), rpy, atol=1e-12)


def test_euler_at_exactly_90_deg_pitch_gives_the_same_rotation():
    for pitch in (np.pi / 2, -np.pi / 2):
        q = R.euler_to_quat([0.3, pitch, -1.1])
        assert same_rotation(R.euler_to_quat(R.quat_to_euler(q)), q, 1e-9)


def test_rotate_matches_matrix_and_product():
    q = random_quats(200, 2)
    v = np.random.default_rng(3).normal(size=(200, 3))
    assert np.allclose(R.quat_rotate(q, v), np.einsum("nij,nj->ni", R.quat_to_matrix(q), v), atol=1e-12)
    # R(a ⊗ b) = R(a) R(b)
    a, b = q[:100], q[100:]
    assert np.allclose(R.quat_to_matrix(R.quat_mul(a, b)), R.quat_to_matrix(a) @ R.quat_to_matrix(b), atol=1e-12)


def test_exp_log_inverse_including_small_angles():
    rng = np.random.default_rng(4)
    v = rng.normal(size=(300, 3)) * np.concatenate([np.full(100, 1e-9), np.full(100, 1e-5), np.full(100, 1.0)])[:, None]
    v[250:] *= 2.9 / np.linalg.norm(v[250:], axis=1, keepdims=True)
    assert np.allclose(R.quat_log(R.quat_exp(v)), v, rtol=1e-10, atol=1e-15)
    assert np.allclose(R.quat_exp(np.zeros(3)), R.IDENTITY)
    assert np.allclose(R.quat_from_axis_angle([0, 0, 2.0], np.pi / 2), R.quat_exp([0, 0, np.pi / 2]))


def test_enu_to_ned_maps_vectors_consistently():
    q_enu = random_quats(50, 5)
    v_body = np.random.default_rng(6).normal(size=(50, 3))
    v_enu = R.quat_rotate(q_enu, v_body)
    q_ned = R.enu_to_ned_quat(q_enu)
    assert np.allclose(R.quat_rotate(q_ned, v_body), R.enu_to_ned(v_enu), atol=1e-12)
    assert same_rotation(R.ned_to_enu_quat(q_ned), q_enu, 1e-12)


def test_z_up_mounting_makes_a_level_sensor_read_frd_gravity():
    f_sensor = np.array([0.0, 0.0, 9.81])  # z-up sensor at rest reads +g on z
    assert np.allclose(R.sensor_to_body(f_sensor, R.MOUNTING_Z_UP), [0, 0, -9.81])
    assert np.allclose(R.sensor_to_body([1.0, 0, 0], R.MOUNTING_Z_UP), [1, 0, 0])


@pytest.mark.parametrize("text, expect", [
    ("z-up", R.MOUNTING_Z_UP), ("identity", R.IDENTITY), ("180,0,0 deg", R.MOUNTING_Z_UP),
    ("3.14159265358979,0,0 rad", R.MOUNTING_Z_UP), ("0, 2, 0, 0", R.MOUNTING_Z_UP)])
def test_parse_mounting(text, expect):
    assert same_rotation(R.parse_mounting(text), expect, 1e-9)


@pytest.mark.parametrize("text", ["upside", "1,2,3", "0,0,0,0", ""])
def test_parse_mounting_rejects_with_an_example(text):
    with pytest.raises(ValueError, match="mounting"):
        R.parse_mounting(text)


def test_kernel_twins_match_the_vectorised_functions():
    q = random_quats(50, 7)
    p = random_quats(50, 8)
    v = np.random.default_rng(9).normal(size=(50, 3))
    for i in range(50):
        a, b, x = tuple(q[i]), tuple(p[i]), tuple(v[i])
        assert np.allclose(K.quat_mul(a, b), R.quat_mul(q[i], p[i]), atol=1e-14)
        assert np.allclose(K.quat_rotate(a, x), R.quat_rotate(q[i], v[i]), atol=1e-13)
        assert np.allclose(K.quat_rotate_inv(a, x), R.quat_rotate(R.quat_conj(q[i]), v[i]), atol=1e-13)
        assert np.allclose(K.quat_exp(x), R.quat_exp(v[i]), atol=1e-14)
        assert np.allclose(K.quat_log(a), R.quat_log(q[i]), atol=1e-12)
        assert np.allclose(K.quat_to_euler(a), R.quat_to_euler(q[i]), atol=1e-12)
        e = R.quat_to_euler(q[i])
        assert np.allclose(K.euler_to_quat(*e), R.euler_to_quat(e), atol=1e-14)
        m = R.quat_to_matrix(q[i])
        assert np.allclose(K.matrix_rows_to_quat(*m.reshape(-1)), R.matrix_to_quat(m), atol=1e-12)
    for pitch in (np.pi / 2, -np.pi / 2):  # the kernel's Euler angles give the right rotation at gimbal lock
        q90 = R.euler_to_quat([0.3, pitch, -1.1])
        assert R.quat_angle(R.euler_to_quat(K.quat_to_euler(tuple(q90))), q90) < 1e-9
    assert K.quat_normalize((0.0, 0.0, 0.0, 0.0)) == (1.0, 0.0, 0.0, 0.0)
    assert K.quat_normalize((np.nan, 0.0, 0.0, 1.0)) == (1.0, 0.0, 0.0, 0.0)


def test_broad_metric_on_known_errors():
    r = random_quats(3, 10)
    yaw = R.quat_from_axis_angle([0, 0, 1], 0.2)
    tilt = R.quat_from_axis_angle([1, 0, 0], 0.3)
    total, heading, incl = broad_errors_rad(R.quat_mul(yaw, r), r)
    assert np.allclose(total, 0.2) and np.allclose(heading, 0.2) and np.allclose(incl, 0.0, atol=1e-7)
    total, heading, incl = broad_errors_rad(R.quat_mul(tilt, r), r)
    assert np.allclose(total, 0.3) and np.allclose(heading, 0.0) and np.allclose(incl, 0.3)
    # q and -q are the same orientation
    assert np.allclose(broad_errors_rad(-r, r)[0], 0.0, atol=1e-7)


def test_broad_metric_is_the_same_in_ned_and_enu():
    q = random_quats(200, 11)
    r = random_quats(200, 12)
    a = broad_errors_rad(q, r)
    b = broad_errors_rad(R.enu_to_ned_quat(q), R.enu_to_ned_quat(r))
    for x, y in zip(a, b):
        assert np.allclose(x, y, atol=1e-7)


def test_broad_rmse_skips_unknown_reference_and_applies_mask():
    r = random_quats(4, 13)
    q = R.quat_mul(R.quat_from_axis_angle([0, 0, 1], np.radians([1.0, 2.0, 3.0, 4.0])), r)
    r[1] = np.nan
    out = broad_rmse_deg(q, r, mask=np.array([True, True, True, False]))
    assert out["n_samples"] == 2
    assert out["total_rmse_deg"] == pytest.approx(np.sqrt((1 + 9) / 2), rel=1e-6)
    assert out["heading_rmse_deg"] == pytest.approx(out["total_rmse_deg"], rel=1e-6)


def test_functions_are_vectorised_over_leading_axes():
    q = random_quats(12, 14).reshape(3, 4, 4)
    v = np.random.default_rng(15).normal(size=(3, 4, 3))
    assert R.quat_mul(q, q).shape == (3, 4, 4)
    assert R.quat_rotate(q, v).shape == (3, 4, 3)
    assert R.quat_to_matrix(q).shape == (3, 4, 3, 3)
    assert np.allclose(R.matrix_to_quat(R.quat_to_matrix(q)), R.quat_canonical(q), atol=1e-12)
    assert np.allclose(R.euler_to_quat(R.quat_to_euler(q)) * np.sign(R.euler_to_quat(R.quat_to_euler(q))[..., :1]),
                       R.quat_canonical(q), atol=1e-12)
    assert R.quat_log(q).shape == (3, 4, 3) and R.enu_to_ned_quat(q).shape == (3, 4, 4)
    assert np.allclose(R.quat_rotate(q[1, 2], v[1, 2]), R.quat_rotate(q, v)[1, 2])


def test_one_quaternion_times_many_is_the_rowwise_product():
    # quat_mul's one-by-many path (a whole recording's frame change) against the product of each row alone
    rng = np.random.default_rng(3)
    many = rng.normal(size=(200, 4))
    one = rng.normal(size=4)
    rows_left = np.array([R.quat_mul(one, q) for q in many])
    rows_right = np.array([R.quat_mul(q, one) for q in many])
    np.testing.assert_array_equal(R.quat_mul(one, many), rows_left)
    np.testing.assert_array_equal(R.quat_mul(many, one), rows_right)


def test_wrap_array_is_wrap_pi_over_an_array_and_in_degrees():
    from estimators.angles import wrap_array, wrap_pi

    a = np.array([-7.0, -np.pi, -1.0, 0.0, np.pi - 1e-9, np.pi, 4.0, 100.0])
    np.testing.assert_allclose(wrap_array(a), [wrap_pi(x) for x in a], rtol=0, atol=1e-12)
    deg = np.array([-540.0, -181.0, -180.0, 179.5, 180.0, 725.0])
    np.testing.assert_array_equal(wrap_array(deg, 180.0), [-180.0, 179.0, -180.0, 179.5, -180.0, 5.0])
