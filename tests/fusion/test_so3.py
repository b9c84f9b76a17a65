"""SO(3) helpers against scipy and group axioms."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fusion import so3

vec3 = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)


@settings(max_examples=60, deadline=None)
@given(vec3)
def test_exp_matches_scipy_and_quaternion(phi):
    R = so3.exp(phi)
    assert np.allclose(R, Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)
    q = so3.quat_exp(phi)
    assert np.allclose(so3.quat_to_rot(q), R, atol=1e-12)
    assert np.allclose(so3.from_scipy(Rotation.from_rotvec(phi).as_quat()) * np.sign(q[0] or 1) * np.sign(
        so3.from_scipy(Rotation.from_rotvec(phi).as_quat())[0] or 1), q, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(vec3, vec3)
def test_quat_mul_is_rotation_composition(a, b):
    qa, qb = so3.quat_exp(a), so3.quat_exp(b)
    assert np.allclose(so3.quat_to_rot(so3.quat_mul(qa, qb)), so3.exp(a) @ so3.exp(b), atol=1e-12)
    assert np.allclose(so3.quat_mul(qa, so3.quat_conj(qa)), [1, 0, 0, 0], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(vec3)
def test_log_inverts_exp(phi):
    if np.linalg.norm(phi) >= np.pi - 1e-6:
        phi = phi * (np.pi - 1e-3) / np.linalg.norm(phi)
    assert np.allclose(so3.log(so3.exp(phi)), phi, atol=1e-9)
    assert np.allclose(so3.rot_to_quat(so3.exp(phi)), so3.quat_normalize(so3.quat_exp(phi)), atol=1e-9)


def test_rotate_is_sandwich_product():
    q = so3.quat_exp(np.array([0.3, -0.2, 0.9]))
    v = np.array([0.1, 2.0, -0.5])
    sandwich = so3.quat_mul(so3.quat_mul(q, np.r_[0.0, v]), so3.quat_conj(q))
    assert np.allclose(sandwich[1:], so3.rotate(q, v), atol=1e-12)
    assert abs(sandwich[0]) < 1e-12


def test_skew_is_cross_product():
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.7, -1.1])
    assert np.allclose(so3.skew(a) @ b, np.cross(a, b))


def test_batch_matches_single():
    qs = np.array([so3.quat_exp(np.array(v)) for v in [[0.1, 0.2, 0.3], [-1, 0.5, 2], [0, 0, 0]]])
    Rb = so3.quat_to_rot_batch(qs)
    for q, R in zip(qs, Rb):
        assert np.allclose(so3.quat_to_rot(q), R)


def test_angle_between_resolves_tiny_angles_like_scipy():
    rng = np.random.default_rng(5)
    for ang in (1e-10, 3e-8, 1e-3, 3.0):
        r1 = Rotation.random(random_state=int(rng.integers(1 << 30)))
        ax = rng.normal(size=3)
        r2 = r1 * Rotation.from_rotvec(ax / np.linalg.norm(ax) * ang)
        q1, q2 = np.roll(r1.as_quat(), 1), np.roll(r2.as_quat(), 1)  # wxyz
        assert so3.angle_between(q1, q2) == pytest.approx(ang, rel=1e-6)
        assert so3.angle_between(q1, -q2) == pytest.approx(ang, rel=1e-6)  # q and -q: one rotation


@pytest.mark.parametrize("phi", [np.array([0.3, -1.2, 0.5]), np.array([1e-7, 2e-7, -1e-7]), np.array([2.5, 0.4, -0.9])])
def test_left_jacobian_by_finite_differences(phi):
    """``Exp(phi + d) = Exp(J_l(phi) d) Exp(phi)`` to first order; ``J_r(phi) = J_l(-phi)``."""
    eps = 1e-6
    J = np.empty((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        J[:, i] = (so3.log(so3.exp(phi + d) @ so3.exp(phi).T) - so3.log(so3.exp(phi - d) @ so3.exp(phi).T)) / (2 * eps)
    np.testing.assert_allclose(so3.left_jacobian(phi), J, atol=1e-8)
    Jr = np.empty((3, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        Jr[:, i] = (so3.log(so3.exp(phi).T @ so3.exp(phi + d)) - so3.log(so3.exp(phi).T @ so3.exp(phi - d))) / (2 * eps)
    np.testing.assert_allclose(so3.left_jacobian(-phi), Jr, atol=1e-8)
