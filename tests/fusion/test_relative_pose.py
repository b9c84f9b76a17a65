"""Relative poses and tips: the pose algebra from the transforms themselves (4x4 matrices), the
Jacobians against central finite differences of the exact maps, the covariance against Monte Carlo."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import relative_pose as rp


def _T(p, R):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _random_pose(rng):
    return rng.normal(0, 0.2, 3) + np.array([0, 0, 1.0]), Rotation.random(random_state=rng).as_matrix()


@pytest.mark.parametrize("seed", range(5))
def test_relative_pose_is_inverse_composition_of_matrices(seed):
    rng = np.random.default_rng(seed)
    (pX, RX), (pR, RR) = _random_pose(rng), _random_pose(rng)
    p, R, P = rp.relative_pose(pX, RX, pR, RR)
    assert P is None
    T = np.linalg.inv(_T(pR, RR)) @ _T(pX, RX)  # XToReference = (ReferenceToTracker)^-1 XToTracker
    assert np.allclose(T[:3, :3], R, atol=1e-12) and np.allclose(T[:3, 3], p, atol=1e-12)
    v_X = rng.normal(size=3)  # a point of X seen from R
    assert np.allclose(R @ v_X + p, RR.T @ (RX @ v_X + pX - pR), atol=1e-12)


def _fd_jacobian(f, n=6, h=1e-6):
    cols = []
    for i in range(n):
        e = np.zeros(n)
        e[i] = h
        cols.append((f(e) - f(-e)) / (2 * h))
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("seed", range(5))
def test_relative_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(10 + seed)
    (pX, RX), (pR, RR) = _random_pose(rng), _random_pose(rng)
    p0, R0, _ = rp.relative_pose(pX, RX, pR, RR)

    def err_X(e):
        p, R = rp.perturb(pX, RX, e)
        p1, R1, _ = rp.relative_pose(p, R, pR, RR)
        return rp.pose_error(p1, R1, p0, R0)

    def err_R(e):
        p, R = rp.perturb(pR, RR, e)
        p1, R1, _ = rp.relative_pose(pX, RX, p, R)
        return rp.pose_error(p1, R1, p0, R0)

    J_X, J_R = rp.relative_jacobians(pX, RX, pR, RR)
    assert np.allclose(J_X, _fd_jacobian(err_X), atol=1e-7)
    assert np.allclose(J_R, _fd_jacobian(err_R), atol=1e-7)
    # a wrong sign of the lever arm would be caught: the position/attitude block is not zero here
    assert np.abs(J_R[:3, 3:]).max() > 1e-2


@pytest.mark.parametrize("seed", range(3))
def test_tip_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(20 + seed)
    p, R = _random_pose(rng)
    tip = np.array([0.0, 0.0, -0.15]) + rng.normal(0, 0.02, 3)
    p0, R0, _ = rp.tip_pose(p, R, tip)
    assert np.allclose(_T(p0, R0), _T(p, R) @ _T(tip, np.eye(3)))  # TipToA = XToA * TipToX

    def err(e):
        p1, R1 = rp.perturb(p, R, e)
        pt, Rt, _ = rp.tip_pose(p1, R1, tip)
        return rp.pose_error(pt, Rt, p0, R0)

    assert np.allclose(rp.tip_jacobian(R, tip), _fd_jacobian(err), atol=1e-7)


def test_relative_covariance_matches_monte_carlo():
    rng = np.random.default_rng(7)
    (pX, RX), (pR, RR) = _random_pose(rng), _random_pose(rng)
    pR = pR + np.array([0.3, -0.1, 0.2])  # a lever arm of ~0.4 m makes the coupling visible
    A = rng.normal(size=(6, 6)) * np.array([1e-3, 1e-3, 1e-3, 2e-3, 2e-3, 2e-3])
    B = rng.normal(size=(6, 6)) * np.array([1e-3, 1e-3, 1e-3, 2e-3, 2e-3, 2e-3])
    P_X, P_R = A @ A.T, B @ B.T
    p0, R0, P = rp.relative_pose(pX, RX, pR, RR, P_X, P_R)
    n = 20000
    LX, LR = np.linalg.cholesky(P_X), np.linalg.cholesky(P_R)
    errs = np.empty((n, 6))
    for k in range(n):
        a, b = rp.perturb(pX, RX, LX @ rng.normal(size=6))
        c, d = rp.perturb(pR, RR, LR @ rng.normal(size=6))
        p1, R1, _ = rp.relative_pose(a, b, c, d)
        errs[k] = rp.pose_error(p1, R1, p0, R0)
    C = np.cov(errs.T)
    # sampling error of a covariance entry ~ sqrt((C_ii C_jj + C_ij^2) / n)
    tol = 5 * np.sqrt((np.outer(np.diag(C), np.diag(C)) + C ** 2) / n)
    assert np.all(np.abs(C - P) < tol + 1e-12)
    # ignoring the reference's uncertainty would be visibly wrong
    assert np.trace(P[:3, :3]) > 1.5 * np.trace(P_X[:3, :3])


def test_cross_covariance_of_a_shared_error_cancels():
    """Both bodies moved by the same camera error: the relative pose does not move at all."""
    rng = np.random.default_rng(3)
    (pX, RX), (pR, RR) = _random_pose(rng), _random_pose(rng)
    # a small common rigid motion (u, w) of everything seen in C: v -> Exp(w) v + u, so a body at p
    # has the error e = [u - [p]x w, w] = G(p) [u, w]
    S = np.diag([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])

    def G(p):  # error of a body at p under the common motion (dp = u - [p]x w, dtheta = w)
        M = np.eye(6)
        M[:3, 3:] = -rp.so3.skew(p)
        return M
    P_X, P_R = G(pX) @ S @ G(pX).T, G(pR) @ S @ G(pR).T
    cross = G(pX) @ S @ G(pR).T
    _, _, P = rp.relative_pose(pX, RX, pR, RR, P_X, P_R, cross)
    assert np.abs(P).max() < 1e-12
    _, _, P_ind = rp.relative_pose(pX, RX, pR, RR, P_X, P_R)
    assert np.abs(P_ind).max() > 1e-6


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="position must be"):
        rp.relative_pose(np.zeros(2), np.eye(3), np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="6x6"):
        rp.relative_pose(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), np.eye(3), np.eye(6))
    with pytest.raises(ValueError, match="tip must be"):
        rp.tip_pose(np.zeros(3), np.eye(3), np.zeros(2))
