"""The tip frame's 6x6 pose covariance (``fusion.relative.tip_pose``, for ``XTipToReference``): the
Jacobian against central finite differences of the exact map, the pose as a matrix product, and the
position block equal to ``fusion.relative.tip``'s 3x3."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion import relative as rel
from fusion import so3


def _T(p, R):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _err(p_true, R_true, p_hat, R_hat):  # [dp, dtheta], R_true = Exp(dtheta) R_hat (fusion.types)
    return np.concatenate([p_true - p_hat, so3.log(R_true @ R_hat.T)])


@pytest.mark.parametrize("seed", range(3))
def test_tip_pose_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(20 + seed)
    p = rng.normal(0, 0.2, 3) + [0, 0, 1.0]
    R = Rotation.random(random_state=rng).as_matrix()
    tip = np.array([0.0, 0.0, -0.15]) + rng.normal(0, 0.02, 3)
    p0, _ = rel.tip_pose(p, R, tip)
    assert np.allclose(_T(p0, R), _T(p, R) @ _T(tip, np.eye(3)))  # TipToF = XToF * TipToX
    J = np.zeros((6, 6))
    h = 1e-6
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        cols = []
        for s in (1, -1):
            pe, Re = p + s * e[:3], so3.exp(s * e[3:]) @ R
            pt, _ = rel.tip_pose(pe, Re, tip)
            cols.append(_err(pt, Re, p0, R))
        J[:, i] = (cols[0] - cols[1]) / (2 * h)
    assert np.allclose(rel.tip_jacobian(R, tip), J, atol=1e-7)
    A = rng.normal(size=(6, 6)) * 1e-3
    P = A @ A.T
    _, P_tip = rel.tip_pose(p, R, tip, P)
    t3 = rel.tip(p, so3.rot_to_quat(R), P, tip)
    assert np.allclose(P_tip[:3, :3], t3.P, atol=1e-15)  # the position block is tip()'s
    assert np.allclose(P_tip[3:, 3:], P[3:, 3:])  # the attitude is the body's
