"""Quaternion identities of addon/core/rotations.py (w-first, batched)."""
import numpy as np
import pytest

from addon.core import rotations as rot


def random_quats(n, seed=0):
    rng = np.random.default_rng(seed)
    return rot.normalize(rng.standard_normal((n, 4)))


def test_multiply_inverse_is_identity():
    q = random_quats(100)
    np.testing.assert_allclose(rot.canonical(rot.multiply(q, rot.conjugate(q))), rot.identity((100,)), atol=1e-12)


def test_multiply_is_associative_and_matches_matrices():
    a, b, c = random_quats(50, 1), random_quats(50, 2), random_quats(50, 3)
    np.testing.assert_allclose(rot.multiply(rot.multiply(a, b), c), rot.multiply(a, rot.multiply(b, c)), atol=1e-12)
    np.testing.assert_allclose(rot.to_matrix(rot.multiply(a, b)), rot.to_matrix(a) @ rot.to_matrix(b), atol=1e-12)


def test_rotate_matches_matrix_and_keeps_length():
    q = random_quats(40)
    v = np.random.default_rng(4).standard_normal((40, 3))
    np.testing.assert_allclose(rot.rotate(q, v), np.einsum("nij,nj->ni", rot.to_matrix(q), v), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rot.rotate(q, v), axis=1), np.linalg.norm(v, axis=1))


def test_rotate_about_z_by_90_degrees():
    q = rot.from_axis_angle(np.array([0, 0, 1.0]), np.pi / 2)
    np.testing.assert_allclose(rot.rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)


def test_exp_log_roundtrip_including_small_and_near_pi_angles():
    rng = np.random.default_rng(5)
    axes = rng.standard_normal((60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([np.full(20, 1e-9), rng.uniform(0, np.pi - 1e-3, 30), np.full(10, np.pi - 1e-6)])
    r = axes * angles[:, None]
    np.testing.assert_allclose(rot.log(rot.exp(r)), r, atol=1e-6)


def test_log_takes_the_short_path():
    q = rot.exp(np.array([0.0, 0.0, 0.3]))
    np.testing.assert_allclose(rot.log(-q), [0, 0, 0.3], atol=1e-12)


def test_matrix_roundtrip_and_6d_roundtrip():
    q = rot.canonical(random_quats(200, 7))
    np.testing.assert_allclose(rot.from_matrix(rot.to_matrix(q)), q, atol=1e-10)
    np.testing.assert_allclose(rot.from_6d(rot.to_6d(q)), q, atol=1e-10)


def test_slerp_endpoints_midpoint_and_short_path():
    a = rot.identity((1,))
    b = rot.exp(np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(rot.slerp(a, b, 0.0), a, atol=1e-12)
    np.testing.assert_allclose(rot.canonical(rot.slerp(a, b, 1.0)), b, atol=1e-12)
    np.testing.assert_allclose(rot.log(rot.slerp(a, b, 0.5)), [[0, 0, 0.5]], atol=1e-12)
    np.testing.assert_allclose(rot.log(rot.slerp(a, -b, 0.5)), [[0, 0, 0.5]], atol=1e-12)


def test_make_continuous_removes_sign_flips_along_time():
    t = np.linspace(0, 3, 100)
    q = rot.exp(np.stack([np.zeros_like(t), np.zeros_like(t), t], 1))
    flipped = q * np.where(np.arange(100) % 3 == 0, -1.0, 1.0)[:, None]
    cont = rot.make_continuous(flipped)
    assert (np.sum(cont[1:] * cont[:-1], axis=1) > 0).all()
    np.testing.assert_allclose(np.abs(np.sum(cont * q, axis=1)), 1.0, atol=1e-12)


def test_euler_order_is_intrinsic_left_to_right():
    ang = np.radians([30.0, 20.0, 10.0])
    expected = rot.multiply(rot.multiply(rot.from_axis_angle(np.array([0, 0, 1.0]), ang[0]),
                                         rot.from_axis_angle(np.array([0, 1.0, 0]), ang[1])),
                            rot.from_axis_angle(np.array([1.0, 0, 0]), ang[2]))
    np.testing.assert_allclose(rot.from_euler(ang, "ZYX"), expected, atol=1e-12)


def test_angle_between_is_sign_invariant():
    a = random_quats(10)
    b = rot.multiply(a, rot.exp(np.array([0.2, 0, 0])))
    np.testing.assert_allclose(rot.angle_between(a, -b), 0.2, atol=1e-9)


def test_normalize_turns_zero_into_identity():
    np.testing.assert_allclose(rot.normalize(np.zeros((2, 4))), rot.identity((2,)))


@pytest.mark.parametrize("shape", [(4,), (3, 4), (2, 5, 4)])
def test_batched_shapes(shape):
    q = rot.normalize(np.random.default_rng(0).standard_normal(shape))
    assert rot.to_matrix(q).shape == shape[:-1] + (3, 3)
    assert rot.log(q).shape == shape[:-1] + (3,)
    assert rot.to_6d(q).shape == shape[:-1] + (6,)


def test_from_matrix_near_and_at_half_turns():
    rng = np.random.default_rng(9)
    axes = rng.standard_normal((50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for angle in (np.pi, np.pi - 1e-4, np.pi - 1e-2):
        q = rot.from_axis_angle(axes, np.full(50, angle))
        back = rot.from_matrix(rot.to_matrix(q))
        np.testing.assert_allclose(rot.angle_between(back, q), 0.0, atol=1e-6)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX", "ZXZ", "YX", "Z", "zyx"])
def test_from_euler_is_the_product_of_its_elementary_rotations(order):
    rng = np.random.default_rng(len(order) + ord(order[0]))
    ang = rng.uniform(-7.0, 7.0, size=(50, len(order)))
    axes = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}
    expected = rot.identity((50,))
    for i, a in enumerate(order.upper()):
        expected = rot.multiply(expected, rot.from_axis_angle(axes[a], ang[:, i]))
    np.testing.assert_allclose(rot.from_euler(ang, order), expected, atol=1e-14)
    np.testing.assert_array_equal(rot.from_euler(np.zeros((3, 0)), ""), rot.identity((3,)))
