"""Projection and its Jacobian against OpenCV and finite differences."""
import cv2
import numpy as np
import pytest
from dataclasses import replace

from fusion import camera


@pytest.fixture(params=["no_dist", "dist"])
def cam(request, thesis_rig):
    c = thesis_rig.cameras[1]
    U, _, Vt = np.linalg.svd(c.R_Ci_C)  # exactly orthonormal, so that cv2.Rodrigues is lossless
    c = replace(c, R_Ci_C=U @ Vt)
    if request.param == "dist":
        c = replace(c, dist=np.array([-0.21, 0.09, 0.0013, -0.0008, -0.02]))
    return c


def _points(n=20, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-0.2, 0.2, n), rng.uniform(-0.15, 0.15, n), rng.uniform(0.6, 1.3, n)]


def test_project_matches_opencv(cam):
    X = _points()
    rvec, _ = cv2.Rodrigues(cam.R_Ci_C)
    ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, cam.t_Ci_C_m, cam.K, cam.dist)
    assert np.allclose(camera.project(cam, X), ref.reshape(-1, 2), atol=1e-9)


def test_jacobian_matches_finite_differences(cam):
    X = _points()
    uv, J, z = camera.project_with_jacobian(cam, X)
    assert np.allclose(uv, camera.project(cam, X))
    assert np.all(z > 0)
    h = 1e-7
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        num = (camera.project(cam, X + d) - camera.project(cam, X - d)) / (2 * h)
        assert np.allclose(J[:, :, k], num, rtol=1e-6, atol=1e-3)


def test_rays_pass_through_points(cam):
    X = _points(8, 3)
    uv = camera.project(cam, X)
    o, d = camera.rays_C(cam, uv)
    for x, di in zip(X, d):
        v = x - o
        assert np.linalg.norm(np.cross(v, di)) < 1e-6 * np.linalg.norm(v)


def test_reference_camera_centre_is_origin(thesis_rig):
    assert np.allclose(thesis_rig.cameras[0].center_C_m, 0.0)
    c1 = thesis_rig.cameras[1]
    assert np.allclose(camera.to_camera(c1, c1.center_C_m[None]), 0.0, atol=1e-12)
