"""Epipolar geometry, stereo matching and triangulation against projection, OpenCV and Monte-Carlo."""
from dataclasses import replace

import cv2
import numpy as np
import pytest

from fusion import camera, so3, stereo

DIST = np.array([-0.21, 0.09, 0.0013, -0.0008, -0.02])


@pytest.fixture(params=["no_dist", "dist"])
def cams(request, thesis_rig):
    c0, c1 = thesis_rig.cameras
    if request.param == "dist":
        c0 = replace(c0, dist=DIST)
        c1 = replace(c1, dist=0.7 * DIST)
    return c0, c1


def _points(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-0.15, 0.15, n), rng.uniform(-0.12, 0.12, n), rng.uniform(0.6, 1.2, n)]


def test_fundamental_matrix_epipolar_constraint(cams):
    c0, c1 = cams
    X = _points()
    x0 = stereo.ideal_pixels(c0, camera.project(c0, X))
    x1 = stereo.ideal_pixels(c1, camera.project(c1, X))
    F = stereo.fundamental_matrix(c1, c0)
    h0 = np.c_[x0, np.ones(len(X))]
    h1 = np.c_[x1, np.ones(len(X))]
    assert np.allclose(np.einsum("ni,ij,nj->n", h1, F, h0), 0.0, atol=1e-9)
    assert np.allclose(np.diag(stereo.epipolar_distances(F, x1, x0)), 0.0, atol=1e-6)
    # the thesis formula equals the essential-matrix form K_1^-T [t]x R K_0^-1 up to scale
    R, t = stereo.relative_pose(c0, c1)
    F2 = np.linalg.inv(c1.K).T @ so3.skew(t) @ R @ np.linalg.inv(c0.K)
    F2 /= np.linalg.norm(F2)
    assert np.allclose(F, F2 * np.sign(np.sum(F * F2)), atol=1e-9)
    # rank 2, and the epipole is the projection of the other centre
    assert abs(np.linalg.det(F)) < 1e-12
    e0 = c0.K @ camera.to_camera(c0, c1.center_C_m[None])[0]
    assert np.allclose(F @ e0 / np.linalg.norm(e0), 0.0, atol=1e-9)


def test_epipolar_distance_is_point_to_line_distance(thesis_rig):
    c0, c1 = thesis_rig.cameras
    F = stereo.fundamental_matrix(c1, c0)
    x0 = np.array([[500.0, 300.0]])
    l1 = F @ np.r_[x0[0], 1.0]
    n = l1[:2] / np.linalg.norm(l1[:2])
    foot = -l1[2] / np.linalg.norm(l1[:2]) * n  # a point on the line
    x1 = (foot + 2.5 * n)[None]  # 2.5 px off the line in image 1
    d1 = 2.5
    l0 = F.T @ np.r_[x1[0], 1.0]
    d0 = abs(l0 @ np.r_[x0[0], 1.0]) / np.linalg.norm(l0[:2])
    assert np.isclose(stereo.epipolar_distances(F, x1, x0)[0, 0], 0.5 * (d0 + d1))


def test_triangulation_recovers_points(cams):
    c0, c1 = cams
    X = _points()
    tri = stereo.triangulate([c0, c1], [camera.project(c0, X), camera.project(c1, X)], refine_steps=0)
    assert np.allclose(tri.X_C, X, atol=1e-8)
    assert np.all(tri.in_front) and np.all(tri.n_views == 2) and np.all(tri.rms_px < 1e-6)


def test_linear_triangulation_is_opencv_and_refinement_lowers_the_reprojection_error(thesis_rig):
    c0, c1 = thesis_rig.cameras
    X = _points(30, 1)
    rng = np.random.default_rng(2)
    u0 = camera.project(c0, X) + rng.normal(scale=0.5, size=(30, 2))
    u1 = camera.project(c1, X) + rng.normal(scale=0.5, size=(30, 2))
    Xh = cv2.triangulatePoints(camera.projection_matrix(c0), camera.projection_matrix(c1), u0.T, u1.T)
    ref = (Xh[:3] / Xh[3]).T
    lin = stereo.triangulate([c0, c1], [u0, u1], refine_steps=0)
    assert np.allclose(lin.X_C, ref, atol=1e-12)
    gn = stereo.triangulate([c0, c1], [u0, u1], refine_steps=2)
    assert np.all(gn.rms_px <= lin.rms_px + 1e-12)
    assert np.mean(gn.rms_px) < np.mean(lin.rms_px)
    # the refined point is a stationary point of the reprojection cost: more steps do not move it
    gn5 = stereo.triangulate([c0, c1], [u0, u1], refine_steps=5)
    assert np.allclose(gn5.X_C, gn.X_C, atol=1e-9)


def test_covariance_matches_monte_carlo(cams):
    c0, c1 = cams
    X = np.array([0.05, -0.03, 0.95])
    N, sigma = 3000, 0.5
    rng = np.random.default_rng(3)
    u0 = camera.project(c0, X[None]) + rng.normal(scale=sigma, size=(N, 2))
    u1 = camera.project(c1, X[None]) + rng.normal(scale=sigma, size=(N, 2))
    tri = stereo.triangulate([c0, c1], [u0, u1], sigma_px=sigma)
    E = tri.X_C - X
    C_mc = np.cov(E.T)
    C_pred = stereo.triangulate([c0, c1], [camera.project(c0, X[None]), camera.project(c1, X[None])],
                                sigma_px=sigma).cov_C[0]
    # variance along every principal direction within 20 %, and the whitened error is chi2(3)
    w, V = np.linalg.eigh(C_pred)
    ratio = np.diag(V.T @ C_mc @ V) / w
    assert np.all((ratio > 0.8) & (ratio < 1.2)), ratio
    nees = np.einsum("ni,ij,nj->n", E, np.linalg.inv(C_pred), E)
    assert 2.8 < nees.mean() < 3.2
    assert np.sqrt(w.max()) > 3 * np.sqrt(w.min())  # depth is the weak direction (a real test of shape)


def test_three_cameras_and_missing_views(thesis_rig):
    c0, c1 = thesis_rig.cameras
    R2 = so3.exp(np.array([0.25, 0.0, 0.0]))  # a camera above, looking down a little
    c2 = replace(c1, name="top", R_Ci_C=R2, t_Ci_C_m=-R2 @ np.array([0.15, -0.25, 0.0]))
    X = _points(6, 4)
    uv = [camera.project(c, X) for c in (c0, c1, c2)]
    uv[0][0] = np.nan  # point 0 only in cameras 1 and 2
    uv[2][1] = np.nan
    tri = stereo.triangulate([c0, c1, c2], uv)
    assert np.allclose(tri.X_C, X, atol=1e-8)
    assert tri.n_views.tolist() == [2, 2, 3, 3, 3, 3]
    with pytest.raises(ValueError, match="fewer than 2"):
        stereo.triangulate([c0, c1, c2], [uv[0], uv[1] * np.nan, uv[2]])
    # tracks over three cameras from shuffled blobs
    rng = np.random.default_rng(5)
    blobs = [u[np.isfinite(u[:, 0])] for u in uv]
    perms = [rng.permutation(len(b)) for b in blobs]
    T = stereo.match_views([c0, c1, c2], [b[p] for b, p in zip(blobs, perms)], gate_px=2.0)
    assert len(T) == 6
    # every track's views are the same 3D point
    for row in T:
        pts = [camera.normalized(c, b[p][row[i]][None]) for i, (c, b, p) in enumerate(zip((c0, c1, c2), blobs, perms))
               if row[i] >= 0]
        assert len(pts) >= 2
    uvv = [np.where((T[:, i] >= 0)[:, None], (b[p])[np.maximum(T[:, i], 0)], np.nan)
           for i, (b, p) in enumerate(zip(blobs, perms))]
    Xt = stereo.triangulate([c0, c1, c2], uvv).X_C
    d = np.linalg.norm(Xt[:, None] - X[None], axis=2).min(axis=1)
    assert np.all(d < 1e-6)


def _scene(c0, c1, X, rng, sigma=0.3):
    u0 = camera.project(c0, X) + rng.normal(scale=sigma, size=(len(X), 2))
    u1 = camera.project(c1, X) + rng.normal(scale=sigma, size=(len(X), 2))
    return u0, u1


def test_match_shuffled_missing_spurious(cams):
    c0, c1 = cams
    rng = np.random.default_rng(6)
    X = np.array([[-0.05, -0.06, 0.9], [0.05, -0.06, 0.92], [0.03, 0.08, 0.88], [-0.12, 0.07, 0.91]])
    u0, u1 = _scene(c0, c1, X, rng)
    p = rng.permutation(4)
    m = stereo.match_pair(c0, c1, u0, u1[p], gate_px=3.0)
    assert sorted(zip(m.idx_a.tolist(), p[m.idx_b].tolist())) == [(i, i) for i in range(4)]
    assert np.all(m.dist_px < 1.5)  # correct pairs: epipolar distance ~ noise
    # one marker missing in camera 1 and a spurious blob in camera 0
    u0s = np.vstack([u0, [[100.0, 700.0]]])
    m = stereo.match_pair(c0, c1, u0s, u1[p][1:], gate_px=3.0)
    pairs = sorted(zip(m.idx_a.tolist(), p[1:][m.idx_b].tolist()))
    assert pairs == [(i, i) for i in range(4) if i != p[0]]
    assert 4 not in m.idx_a.tolist()


def test_pair_behind_a_camera_is_rejected(thesis_rig):
    c0, c1 = thesis_rig.cameras
    Xb = np.array([[0.05, 0.02, -0.8]])  # behind both cameras: its "images" still satisfy the epipolar constraint
    u0 = camera.project(c0, Xb)
    u1 = camera.project(c1, Xb)
    F = stereo.fundamental_matrix(c1, c0)
    assert stereo.epipolar_distances(F, u1, u0)[0, 0] < 1e-6
    assert len(stereo.match_pair(c0, c1, u0, u1)) == 0


def test_hypotheses_for_points_on_one_epipolar_line(thesis_rig):
    """Two markers on one epipolar plane: both pairings are epipolar-perfect; both must be offered."""
    c0, c1 = thesis_rig.cameras
    o1 = c1.center_C_m
    A = np.array([-0.03, 0.0, 0.9])
    B = A + 0.4 * (np.array([0.08, 0.0, 0.95]) - A)
    # put B on the plane through both centres and A
    n = np.cross(A - 0.0, o1)
    B = B - (B @ n) / (n @ n) * n
    C = np.array([0.02, 0.09, 0.92])
    X = np.vstack([A, B, C])
    u0 = camera.project(c0, X)
    u1 = camera.project(c1, X)
    hyps = stereo.pair_hypotheses(c0, c1, u0, u1[::-1], gate_px=2.0)
    sets = [sorted(zip(h.idx_a.tolist(), (2 - h.idx_b).tolist())) for h in hyps]
    assert [(0, 0), (1, 1), (2, 2)] in sets
    assert [(0, 1), (1, 0), (2, 2)] in sets
    assert all(len(h) == 3 for h in hyps)
