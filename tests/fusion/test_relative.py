"""fusion.relative: XToReference and tips, values by homogeneous matrices, Jacobians by finite
differences, covariances by Monte Carlo (exact nonlinear composition of sampled errors)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fusion import so3
from fusion.relative import CHI2_3_95, relative_jacobians, relative_pose, tip, tip_in_reference

P_X_C = np.array([0.06, -0.02, 0.93])
Q_XC = so3.rot_to_quat(Rotation.from_rotvec([2.9, 0.3, -0.2]).as_matrix())
P_R_C = np.array([-0.20, 0.17, 1.0])
Q_RC = so3.rot_to_quat(np.diag([1.0, -1.0, -1.0]) @ so3.exp([0.1, 0.05, -0.2]))
TIP_X = np.array([-0.04, -0.16, -0.03])


def _spd(sig_p, sig_th, rng):
    A = rng.normal(size=(6, 6))
    C = A @ A.T / 6 + np.eye(6) * 0.3
    d = np.r_[[sig_p] * 3, [sig_th] * 3]
    return C * np.outer(d, d)


def _T(p, R):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _perturb(p, q, e):
    return p + e[:3], so3.exp(e[3:]) @ so3.quat_to_rot(q)


def _rel_error(rel, p_R, R_XR):
    return np.r_[p_R - rel.p_R, so3.log(R_XR @ rel.R_XR.T)]


def _perturb_batch(p, q, E):
    """Poses ``p + e_p``, ``Exp(e_th) R`` for errors ``E (n, 6)`` (scipy's rotations, batched)."""
    R = Rotation.from_rotvec(E[:, 3:]) * Rotation.from_matrix(so3.quat_to_rot(q))
    return p + E[:, :3], R.as_matrix()


def test_values_match_homogeneous_matrices():
    P = np.eye(6) * 1e-8
    rel = relative_pose(P_X_C, Q_XC, P, P_R_C, Q_RC, P)
    T = np.linalg.inv(_T(P_R_C, so3.quat_to_rot(Q_RC))) @ _T(P_X_C, so3.quat_to_rot(Q_XC))
    assert np.allclose(rel.p_R, T[:3, 3]) and np.allclose(rel.R_XR, T[:3, :3])
    t = tip(P_X_C, Q_XC, P, TIP_X)
    assert np.allclose(t.p_F, (_T(P_X_C, so3.quat_to_rot(Q_XC)) @ np.r_[TIP_X, 1])[:3])
    tr = tip_in_reference(P_X_C, Q_XC, P, P_R_C, Q_RC, P, TIP_X)
    assert np.allclose(tr.p_F, (T @ np.r_[TIP_X, 1])[:3])
    # the reference relative to itself is the identity
    self_rel = relative_pose(P_R_C, Q_RC, P, P_R_C, Q_RC, P)
    assert np.allclose(self_rel.p_R, 0) and np.allclose(self_rel.R_XR, np.eye(3))


def test_jacobians_by_finite_differences():
    R_X, R_R = so3.quat_to_rot(Q_XC), so3.quat_to_rot(Q_RC)
    J_X, J_R = relative_jacobians(P_X_C, R_X, P_R_C, R_R)
    base = relative_pose(P_X_C, Q_XC, np.eye(6), P_R_C, Q_RC, np.eye(6))
    eps = 1e-6
    for J, which in ((J_X, "x"), (J_R, "r")):
        num = np.zeros((6, 6))
        for k in range(6):
            cols = []
            for sgn in (1, -1):
                e = np.zeros(6)
                e[k] = sgn * eps
                if which == "x":
                    p, R = _perturb(P_X_C, Q_XC, e)
                    pr, Rr = P_R_C, R_R
                else:
                    p, R = P_X_C, R_X
                    pr, Rr = _perturb(P_R_C, Q_RC, e)
                cols.append(_rel_error(base, Rr.T @ (p - pr), Rr.T @ R))
            num[:, k] = (cols[0] - cols[1]) / (2 * eps)
        assert np.allclose(num, J, atol=1e-8), which


@pytest.mark.parametrize("correlated", [False, True])
def test_relative_covariance_by_monte_carlo(correlated):
    """Sampled errors of both bodies (0.5 mm, 0.3 deg: a tracker's size), composed exactly: the
    sample covariance is the first-order one and the NEES is chi-square with 6 dof."""
    rng = np.random.default_rng(3 + correlated)
    P_X, P_R = _spd(5e-4, np.radians(0.3), rng), _spd(4e-4, np.radians(0.2), rng)
    Pj = np.zeros((12, 12))
    Pj[:6, :6], Pj[6:, 6:] = P_X, P_R
    cross = None
    if correlated:
        cross = 0.5 * np.linalg.cholesky(P_X) @ np.linalg.cholesky(P_R).T
        Pj[:6, 6:], Pj[6:, :6] = cross, cross.T
    rel = relative_pose(P_X_C, Q_XC, P_X, P_R_C, Q_RC, P_R, cross)
    n = 20000
    E = rng.multivariate_normal(np.zeros(12), Pj, n)
    p, R = _perturb_batch(P_X_C, Q_XC, E[:, :6])
    pr, Rr = _perturb_batch(P_R_C, Q_RC, E[:, 6:])
    p_rel = np.einsum("nji,nj->ni", Rr, p - pr)
    R_rel = np.einsum("nji,njk->nik", Rr, R)
    err = np.c_[p_rel - rel.p_R, Rotation.from_matrix(R_rel @ rel.R_XR.T).as_rotvec()]
    S = np.cov(err.T)
    sd = np.sqrt(np.diag(rel.P_pose))
    assert np.allclose(np.sqrt(np.diag(S)), sd, rtol=0.025)
    assert np.allclose(S / np.outer(sd, sd), rel.P_pose / np.outer(sd, sd), atol=0.03)  # correlations
    nees = np.einsum("ni,ij,nj->n", err, np.linalg.inv(rel.P_pose), err)
    lo, hi = chi2.ppf([0.001, 0.999], 6 * n) / n
    assert lo < nees.mean() < hi
    # leaving out a real cross-covariance would be wrong, and the test would see it
    if correlated:
        wrong = relative_pose(P_X_C, Q_XC, P_X, P_R_C, Q_RC, P_R)
        nees_w = np.einsum("ni,ij,nj->n", err, np.linalg.inv(wrong.P_pose), err)
        assert not lo < nees_w.mean() < hi


def test_tip_95_percent_by_monte_carlo():
    rng = np.random.default_rng(9)
    P_X, P_R = _spd(4e-4, np.radians(0.25), rng), _spd(3e-4, np.radians(0.15), rng)
    Sig_t = np.diag([0.3e-3, 0.2e-3, 0.4e-3]) ** 2
    tc = tip(P_X_C, Q_XC, P_X, TIP_X, Sig_t)
    tr = tip_in_reference(P_X_C, Q_XC, P_X, P_R_C, Q_RC, P_R, TIP_X, Sig_t)
    assert CHI2_3_95 == pytest.approx(chi2.ppf(0.95, 3))
    n = 20000
    ex = rng.multivariate_normal(np.zeros(6), P_X, n)
    er = rng.multivariate_normal(np.zeros(6), P_R, n)
    et = rng.multivariate_normal(np.zeros(3), Sig_t, n)
    p, R = _perturb_batch(P_X_C, Q_XC, ex)
    pr, Rr = _perturb_batch(P_R_C, Q_RC, er)
    t_C = p + np.einsum("nij,nj->ni", R, TIP_X + et)
    dc = t_C - tc.p_F
    dr = np.einsum("nji,nj->ni", Rr, t_C - pr) - tr.p_F
    for d, t in ((dc, tc), (dr, tr)):
        assert np.allclose(np.cov(d.T), t.P, rtol=0.05, atol=0.03 * np.abs(t.P).max())
        m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(t.P), d)
        assert abs(np.mean(m2 <= CHI2_3_95) - 0.95) < 0.006  # the ellipsoid holds 95 % (3.9 sigma: 0.006)
        inside = np.mean(np.linalg.norm(d, axis=1) <= t.r95_m)
        assert 0.95 <= inside < 0.999  # the sphere of the largest semi-axis: at least 95 %
    assert 0.3 < tc.r95_mm < 5.0 and tr.r95_mm > tc.r95_mm  # the reference's error adds


def test_bad_input():
    with pytest.raises(ValueError, match="6x6"):
        relative_pose(P_X_C, Q_XC, np.eye(3), P_R_C, Q_RC, np.eye(6))
    with pytest.raises(ValueError, match="not finite"):
        tip(P_X_C, Q_XC, np.full((6, 6), np.nan), TIP_X)
    with pytest.raises(ValueError, match="zero or non-finite"):
        tip(P_X_C, [0, 0, 0, 0], np.eye(6), TIP_X)
