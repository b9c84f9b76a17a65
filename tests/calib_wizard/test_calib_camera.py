"""Target labelling, still-view averaging, view selection, intrinsics and stereo on synthetic views.

Views: the built-in 4-LED target projected with ``fusion.camera.project`` at
random tilted, front-facing poses over the whole image; every frame gets
0.3 px Gaussian noise and is rounded to whole pixels; a view is the mean of
25 still frames (0.5 s at 50 Hz), as :func:`average_still_views` delivers.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from calib_synth import camera_views, check_result, orthonormal, still_frames, target_pose_facing

from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms import camera as cc
from calib_wizard.algorithms import stereo as st
from fusion import camera as fc
from fusion import so3
from rig.io import load_target


@pytest.fixture(scope="module")
def target():
    return load_target(None)


@pytest.fixture(scope="module")
def cam0(thesis_rig):
    return thesis_rig.cameras[0]


def _K0(cam):
    """A first guess off by 3 % / 2 % in focal length and 15 px in the principal point."""
    K0 = cam.K.copy()
    K0[0, 0] *= 1.03
    K0[1, 1] *= 0.98
    K0[0, 2] += 15.0
    return K0


def test_labelling_recovers_the_true_order(cam0, target):
    rng = np.random.default_rng(0)
    views, perms, _ = camera_views(cam0, target, 300, rng, max_tilt_deg=60.0)
    K0 = _K0(cam0)
    n_either = 0
    for v, p in zip(views, perms):
        lv = cc.label_view(v, target, K0, facing="-z")
        assert np.array_equal(lv.points_px, v[np.argsort(p)])
        assert lv.runner_up_rms_px > 3 * lv.rms_px and lv.facing == "-z"
        try:  # not knowing the side: never wrong, rarely ambiguous (the mirror labelling seen from behind)
            le = cc.label_view(v, target, K0, facing="either")
            assert np.array_equal(le.points_px, lv.points_px) and le.facing == "-z"
            n_either += 1
        except CalibrationError as e:
            assert "ambiguous" in e.reason
    assert n_either > 0.9 * len(views)


def test_labelling_rules(cam0, target):
    rng = np.random.default_rng(1)
    obj = target.markers_T_m
    R, t = target_pose_facing(rng, np.array([0.02, -0.03, 0.8]), 30.0, obj.mean(axis=0))
    uv = fc.project_Ci(cam0, obj @ R.T + t)
    # the other side (flip about the target's x axis: z_T towards the camera, as our simulator
    # poses it): refused when the side is known to be -z, labelled as +z otherwise
    Rb = R @ np.diag([1.0, -1.0, -1.0])
    ub = fc.project_Ci(cam0, obj @ Rb.T + t)
    with pytest.raises(CalibrationError, match="physically valid pose"):
        cc.label_view(ub, target, cam0.K, facing="-z")
    for side in ("+z", "either"):
        lb = cc.label_view(ub[::-1], target, cam0.K, facing=side)
        assert np.allclose(lb.points_px, ub, atol=1e-9) and lb.facing == "+z"
    assert cc.label_view(uv, target, cam0.K, facing="-z").facing == "-z"
    # a spurious blob inside the quadrilateral
    bad = uv.copy()
    bad[2] = uv.mean(axis=0)
    with pytest.raises(CalibrationError, match="convex"):
        cc.label_view(bad, target, cam0.K)
    with pytest.raises(CalibrationError, match="facing"):
        cc.label_view(uv, target, cam0.K, facing="front")
    with pytest.raises(CalibrationError, match="3 blobs"):
        cc.label_view(uv[:3], target, cam0.K)
    # the rule really uses the shape: a symmetric target (a rectangle) is ambiguous
    rect = replace(target, markers_T_m=np.array([[0, 0, 0], [0.16, 0, 0], [0.16, 0.1, 0], [0, 0.1, 0.0]]))
    ur = fc.project_Ci(cam0, rect.markers_T_m @ R.T + t)
    with pytest.raises(CalibrationError, match="ambiguous|valid pose"):
        cc.label_view(ur, rect, cam0.K)


def test_average_still_views(cam0, target):
    rng = np.random.default_rng(2)
    obj = target.markers_T_m
    truths, frames, times = [], [], []
    t = 100.0  # device time, not re-based
    for k in range(3):
        R, tv = target_pose_facing(rng, np.array([0.1 * k - 0.1, 0.0, 0.8]), 30.0, obj.mean(axis=0))
        uv = fc.project_Ci(cam0, obj @ R.T + tv)
        truths.append(uv)
        for f in still_frames(uv, 50, rng):
            frames.append(f[rng.permutation(4)])  # blob order changes from frame to frame
            times.append(t)
            t += 0.02
        # moving between the holds, and one frame with a missing blob
        for s in range(10):
            frames.append(uv + 20.0 * (s + 1))
            times.append(t)
            t += 0.02
        frames.append(uv[:3])
        times.append(t)
        t += 0.02
    views = cc.average_still_views(times, frames)
    assert len(views) == 3
    for v, uv in zip(views, truths):
        d = np.linalg.norm(v.points_px[:, None] - uv[None], axis=2).min(axis=1)
        assert d.max() < 0.25  # single frames: ~0.6 px; 50 frames of 0.3 px noise + rounding, averaged
        assert v.n_frames >= 48 and v.jitter_px < 1.0


def test_view_selector_refuses_duplicates_and_reports_coverage(cam0, target):
    rng = np.random.default_rng(3)
    views, _, _ = camera_views(cam0, target, 20, rng, max_tilt_deg=50.0)
    sel = cc.ViewSelector(target, (cam0.width, cam0.height), cam0.K)
    for v in views:
        sel.consider(v)
    n = len(sel.views)
    assert n >= 15
    again = sel.consider(views[0] + 0.5)
    assert not again.accepted and "nearly the same pose" in again.reason
    assert not sel.consider(views[0][:3]).accepted
    cov = sel.coverage()
    assert cov.grid_counts.sum() == 4 * n and cov.tilt_hist.sum() == n
    assert 0 < cov.fraction_cells_covered <= 1
    assert set(cov.to_dict()) >= {"grid_counts", "tilt_hist"}


def _check_intrinsics(res, cam):
    dK = res.K - cam.K
    assert abs(dK[0, 0]) / cam.K[0, 0] < 2e-3 and abs(dK[1, 1]) / cam.K[1, 1] < 2e-3  # 0.2 %
    assert abs(dK[0, 2]) < 2.0 and abs(dK[1, 2]) < 2.0  # 2 px
    # the reported standard deviations are honest
    assert abs(dK[0, 0]) < 4 * res.std_fx_px and abs(dK[0, 2]) < 4 * res.std_cx_px + 0.1
    assert abs(dK[1, 2]) < 4 * res.std_cy_px + 0.1


def test_intrinsics_without_distortion(cam0, target):
    rng = np.random.default_rng(4)
    views, _, _ = camera_views(cam0, target, 100, rng, depth=(0.4, 0.9), max_tilt_deg=60.0, n_frames=25)
    res = cc.calibrate_intrinsics(views, target, (cam0.width, cam0.height), _K0(cam0),
                                  cc.CameraFlags(no_distortion=True), camera_index=0)
    _check_intrinsics(res, cam0)
    assert np.all(res.dist == 0)
    assert 0.03 < res.rms_px < 0.2  # averaged views: ~0.07 px per coordinate
    assert res.n_views == 100 and not res.rejected
    f = check_result(res, "camera")
    assert set(f) == {"cameras[0].K", "cameras[0].dist"} and len(f["cameras[0].dist"]) == 5


def test_intrinsics_with_radial_distortion(cam0, target):
    cam = replace(cam0, dist=np.array([-0.12, 0.08, 0.0, 0.0, 0.0]))
    rng = np.random.default_rng(5)
    views, _, _ = camera_views(cam, target, 160, rng, depth=(0.4, 0.9), max_tilt_deg=60.0, n_frames=25)
    # K0 and no distortion guess: views refused at first are labelled in the second pass
    res = cc.calibrate_intrinsics(views, target, (cam.width, cam.height), _K0(cam),
                                  cc.CameraFlags(fix_tangential=True, fix_k3=True), camera_index=1)
    _check_intrinsics(res, cam)
    assert abs(res.dist[0] - cam.dist[0]) < max(4 * res.std_dist[0], 0.01)
    assert res.dist[2] == 0 and res.dist[3] == 0 and res.dist[4] == 0
    assert res.n_views >= 155
    # the distortion is real: the no-distortion model fits clearly worse
    res0 = cc.calibrate_intrinsics(views, target, (cam.width, cam.height), _K0(cam),
                                   cc.CameraFlags(no_distortion=True))
    assert res0.rms_px > 2 * res.rms_px
    assert list(res.to_fields()) == ["cameras[1].K", "cameras[1].dist"]


def test_intrinsics_refusals(cam0, target):
    rng = np.random.default_rng(6)
    views, _, _ = camera_views(cam0, target, 10, rng, max_tilt_deg=50.0)
    with pytest.raises(CalibrationError, match="too few usable views: 10 of 10"):
        cc.calibrate_intrinsics(views, target, (cam0.width, cam0.height), cam0.K)
    frontal, _, _ = camera_views(cam0, target, 30, rng, max_tilt_deg=5.0)
    with pytest.raises(CalibrationError, match="views too similar"):
        cc.calibrate_intrinsics(frontal, target, (cam0.width, cam0.height), cam0.K)


def _stereo_views(c0, c1, target, n, rng, n_frames=25):
    obj = target.markers_T_m
    mid = 0.5 * c1.center_C_m
    v0, v1 = [], []
    while len(v0) < n:
        centre = np.array([rng.uniform(-0.35, 0.05), rng.uniform(-0.15, 0.15), rng.uniform(0.6, 1.2)])
        R, t = target_pose_facing(rng, centre - mid, 45.0, obj.mean(axis=0))
        X = obj @ R.T + t + mid
        u0, u1 = fc.project(c0, X), fc.project(c1, X)
        if not (fc.in_image(c0, u0, 10).all() and fc.in_image(c1, u1, 10).all()):
            continue
        v0.append(still_frames(u0, n_frames, rng).mean(axis=0)[rng.permutation(4)])
        v1.append(still_frames(u1, n_frames, rng).mean(axis=0)[rng.permutation(4)])
    return v0, v1


@pytest.fixture(scope="module")
def stereo_rig(thesis_rig):
    c0 = thesis_rig.cameras[0]
    c1 = replace(thesis_rig.cameras[1], R_Ci_C=orthonormal(thesis_rig.cameras[1].R_Ci_C))
    return c0, c1


def test_stereo_extrinsics_convention_and_accuracy(stereo_rig, target):
    c0, c1 = stereo_rig
    rng = np.random.default_rng(7)
    v0, v1 = _stereo_views(c0, c1, target, 30, rng)
    res = st.calibrate_stereo(v0, v1, target, c0, c1, camera_index=1)
    ang = np.degrees(np.linalg.norm(so3.log(res.R_Ci_C.T @ c1.R_Ci_C)))
    assert ang < 0.1  # deg
    assert np.linalg.norm(res.t_Ci_C_m - c1.t_Ci_C_m) < 1e-3  # m
    assert res.epipolar_rms_px < 0.3 and res.rms_px < 0.2
    assert set(check_result(res, "stereo")) == {"cameras[1].R_Ci_C", "cameras[1].t_Ci_C_m"}
    # swapping the cameras gives the inverse transform (OpenCV's first -> second convention)
    inv = st.calibrate_stereo(v1, v0, target, c1, c0, camera_index=1)
    assert np.allclose(inv.R_Ci_C, res.R_Ci_C.T, atol=1e-3)
    assert np.allclose(inv.t_Ci_C_m, -res.R_Ci_C.T @ res.t_Ci_C_m, atol=1e-3)
    with pytest.raises(CalibrationError, match="too few view pairs"):
        st.calibrate_stereo(v0[:5], v1[:5], target, c0, c1)


def test_stereo_with_estimated_intrinsics(stereo_rig, target):
    """End to end: intrinsics of both cameras from their own views, then the stereo transform."""
    c0, c1 = stereo_rig
    rng = np.random.default_rng(8)
    est = []
    for cam in (c0, c1):
        views, _, _ = camera_views(cam, target, 100, rng, depth=(0.4, 0.9), max_tilt_deg=60.0, n_frames=25)
        r = cc.calibrate_intrinsics(views, target, (cam.width, cam.height), _K0(cam),
                                    cc.CameraFlags(no_distortion=True))
        est.append(replace(cam, K=r.K, dist=r.dist))
    v0, v1 = _stereo_views(c0, c1, target, 30, rng)
    res = st.calibrate_stereo(v0, v1, target, est[0], est[1])
    ang = np.degrees(np.linalg.norm(so3.log(res.R_Ci_C.T @ c1.R_Ci_C)))
    assert ang < 0.1
    # with fixed, estimated intrinsics the translation inherits their focal-length error (0.1 % of
    # f ~ 1 mm of depth at 1 m): 0.3-1.6 mm over seeds with 100 views per camera, hence 2 mm here
    assert np.linalg.norm(res.t_Ci_C_m - c1.t_Ci_C_m) < 2e-3
