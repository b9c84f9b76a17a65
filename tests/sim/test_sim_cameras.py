"""Simulated blobs against OpenCV and against the options' promises."""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from fusion import so3
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame
from sim.options import Occlusion, SimOptions
from sim.sensor_unit import SensorUnitSim


def _rig_with_distortion(rig):
    cams = []
    for c, d in zip(rig.cameras, ([-0.12, 0.05, 0.001, -0.0007, -0.01], [0.08, -0.03, -0.0005, 0.0009, 0.004])):
        U, _, Vt = np.linalg.svd(c.R_Ci_C)  # exactly orthonormal, so that cv2.Rodrigues is lossless
        cams.append(replace(c, R_Ci_C=U @ Vt, dist=np.array(d)))
    return replace(rig, cameras=tuple(cams))


def _cams(frames):
    return [f for f in frames if isinstance(f, CameraFrame)]


@pytest.mark.parametrize("distortion", [False, True])
@pytest.mark.parametrize("scenario", ["freehand", "tumbling"])
def test_noise_free_blobs_equal_cv2_projectpoints(scenario, distortion, thesis_rig):
    rig = _rig_with_distortion(thesis_rig) if distortion else thesis_rig
    data, truth = SensorUnitSim(rig, scenario, 8, SimOptions.ideal()).generate(6.0)
    frames, stats = decode_bytes(data)
    assert stats.dropped_total == 0
    row = {round(t, 6): i for i, t in enumerate(truth.t_s)}
    mB = rig.unit.markers_B_m
    n = 0
    for f in _cams(frames):
        i = row[round(f.t_s, 6)]  # exposures coincide with IMU samples (same clock)
        m_C = truth.p_C[i] + mB @ so3.quat_to_rot(truth.q_BC[i]).T
        cam = rig.cameras[f.camera]
        rvec, _ = cv2.Rodrigues(cam.R_Ci_C)
        ref, _ = cv2.projectPoints(m_C.reshape(-1, 1, 3), rvec, cam.t_Ci_C_m, cam.K, cam.dist)
        ref = ref.reshape(-1, 2)
        xy = f.xy()
        assert len(xy) == len(mB)  # all markers in the image in the nominal volume
        assert np.all((xy >= 0) & (xy <= [cam.width - 1, cam.height - 1]))
        d = np.linalg.norm(xy[:, None] - ref[None], axis=2)
        r, c = linear_sum_assignment(d)
        assert d[r, c].max() <= np.sqrt(2) / 32 + 1e-9  # 1/16-px wire resolution
        n += 1
    assert n == 2 * 6 * 50


def test_default_blobs_are_whole_pixels_with_noise(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "freehand", 1).generate(5.0)
    cams = _cams(decode_bytes(data)[0])
    xy = np.vstack([f.xy() for f in cams])
    assert np.all(xy == np.round(xy))
    # residual to the noise-free projection: rounding (var 1/12) plus N(0, 0.3^2) per axis
    res = []
    for j, t in enumerate(truth.cam_t_s):
        for f in (cams[2 * j], cams[2 * j + 1]):
            assert f.t_s == t
            d = np.linalg.norm(f.xy()[:, None] - truth.cam_uv_px[j, f.camera][None], axis=2)
            res.append(d.min(axis=1))
    rms = np.sqrt(np.mean(np.concatenate(res) ** 2))
    assert abs(rms - np.sqrt(2 * (1 / 12 + 0.09))) < 0.03, rms
    sizes = [b.size for f in cams for b in f.blobs]
    assert 4 <= min(sizes) and max(sizes) <= 8  # ~6 at 0.93 m, like the Wiimote in the sample


def test_blobs_are_shuffled(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "static", 2, SimOptions(pixel_noise_px=0.0)).generate(2.0)
    orders = set()
    for j, f in enumerate(c for c in _cams(decode_bytes(data)[0]) if c.camera == 0):
        d = np.linalg.norm(f.xy()[:, None] - truth.cam_uv_px[j, 0][None], axis=2)
        orders.add(tuple(np.argmin(d, axis=1)))
    assert len(orders) > 10


def test_occlusion_windows(thesis_rig):
    occ = (Occlusion(1.0, 1.5, (0, 2), (1,)), Occlusion(2.0, 2.2, None, None))
    data, truth = SensorUnitSim(thesis_rig, "static", 3, SimOptions.ideal(occlusions=occ)).generate(3.0)
    for f in _cams(decode_bytes(data)[0]):
        t = f.t_s - 1.0
        if 2.0 <= t < 2.2:
            expect = set()
        elif 1.0 <= t < 1.5 and f.camera == 1:
            expect = {1, 3}
        else:
            expect = {0, 1, 2, 3}
        j = int(np.argmin(np.abs(truth.cam_t_s - f.t_s)))
        uv = truth.cam_uv_px[j, f.camera]
        seen = {int(np.argmin(np.linalg.norm(uv - xy, axis=1))) for xy in f.xy()}
        assert seen == expect and len(f.blobs) == len(expect), (t, f.camera)
        assert set(np.nonzero(truth.cam_visible[j, f.camera])[0]) == expect


def test_spurious_blobs(thesis_rig):
    opt = SimOptions.ideal(spurious_prob=0.3)
    data, truth = SensorUnitSim(thesis_rig, "static", 4, opt).generate(10.0)
    cams = _cams(decode_bytes(data)[0])
    n = np.array([len(f.blobs) for f in cams])
    assert set(n) <= {4, 5}
    assert abs((n == 5).mean() - 0.3) < 0.05  # a few of the uniform ones can fall outside: never here
    # the true blobs are still all there
    for j, f in enumerate(cams):
        uv = truth.cam_uv_px[j // 2, f.camera]
        d = np.linalg.norm(uv[:, None] - f.xy()[None], axis=2).min(axis=1)
        assert d.max() < 0.05


def test_max_blobs_and_cam_rate(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "static", 5, SimOptions(max_blobs=3, cam_rate_hz=12.5)).generate(4.0)
    cams = _cams(decode_bytes(data)[0])
    assert all(len(f.blobs) == 3 for f in cams)
    t = np.array([f.t_s for f in cams if f.camera == 0])
    assert len(t) == 50 and np.allclose(np.diff(t), 0.08)


def _match_px(frame, cam, p_C, q_BC, markers_B):
    """Largest distance (px) between a frame's blobs and the markers of pose ``(p_C, q_BC)``
    projected by OpenCV (optimal assignment)."""
    m_C = p_C + markers_B @ so3.quat_to_rot(q_BC).T
    rvec, _ = cv2.Rodrigues(cam.R_Ci_C)
    ref, _ = cv2.projectPoints(m_C.reshape(-1, 1, 3), rvec, cam.t_Ci_C_m, cam.K, cam.dist)
    d = np.linalg.norm(frame.xy()[:, None] - ref.reshape(-1, 2)[None], axis=2)
    r, c = linear_sum_assignment(d)
    return float(d[r, c].max())


@pytest.mark.parametrize("offsets", [0.008, (0.0, 0.012), (-0.004, 0.02)])
def test_camera_time_offset_first_principles(thesis_rig, offsets):
    """The rig contract (shared/rigs/README.md): a frame stamped t shows the scene at t - offset.
    Offsets that are whole IMU periods (4 ms) put the exposure on an IMU truth row, so the TRUE
    pose there (not the trajectory code) projected by OpenCV must give the frame's blobs to the
    wire's 1/16 px; the pose at t + offset (the opposite sign) and at t must not."""
    td = offsets if isinstance(offsets, tuple) else (offsets, offsets)
    data, truth = SensorUnitSim(thesis_rig, "fast_oscillation", 6,
                                SimOptions.ideal(cam_time_offset_s=offsets)).generate(3.0)
    frames, _ = decode_bytes(data)
    row = {int(round(t * 1e6)): i for i, t in enumerate(truth.t_s)}
    mB = thesis_rig.unit.markers_B_m
    n, wrong = 0, []
    for f in _cams(frames):
        d = td[f.camera]
        i = row.get(int(round((f.t_s - d) * 1e6)))
        if i is None:  # exposure before the first IMU sample
            continue
        cam = thesis_rig.cameras[f.camera]
        assert _match_px(f, cam, truth.p_C[i], truth.q_BC[i], mB) <= np.sqrt(2) / 32 + 1e-9
        if d != 0 and f.t_s - truth.t_s[0] > 1.0:  # the oscillation at full amplitude
            for k in (row.get(int(round((f.t_s + d) * 1e6))), row[int(round(f.t_s * 1e6))]):
                if k is not None:
                    wrong.append(_match_px(f, cam, truth.p_C[k], truth.q_BC[k], mB))
        n += 1
    assert n >= 2 * 145
    assert np.median(wrong) > 1.0  # 1 cm at 7.1 Hz, 4-20 ms apart: pixels off, not 1/16 px


def test_camera_time_offset_between_imu_samples(thesis_rig):
    """An offset that is no multiple of the IMU period: the scenario's own trajectory at t - td."""
    td = 0.013
    data, truth = SensorUnitSim(thesis_rig, "fast_oscillation", 6, SimOptions.ideal(cam_time_offset_s=td)).generate(4.0)
    _, ref = SensorUnitSim(thesis_rig, "fast_oscillation", 6, SimOptions.ideal()).generate(4.0)
    from sim.trajectories import make_scenario
    traj = make_scenario("fast_oscillation", thesis_rig, None)
    k = traj(truth.cam_t_s - truth.t_s[0] - td)
    m_C = k.p_C[:, None] + np.einsum("nij,mj->nmi", so3.quat_to_rot_batch(k.q_BC), thesis_rig.unit.markers_B_m)
    from fusion.camera import project
    for i, cam in enumerate(thesis_rig.cameras):
        uv = project(cam, m_C.reshape(-1, 3)).reshape(truth.cam_uv_px[:, i].shape)
        assert np.allclose(uv, truth.cam_uv_px[:, i], atol=1e-9)
    assert np.abs(truth.cam_uv_px - ref.cam_uv_px).max() > 2.0  # the offset matters here (~4 px)


def test_camera_time_offset_option_errors():
    with pytest.raises(ValueError, match="cam_time_offset_s"):
        SimOptions(cam_time_offset_s=(0.01, float("nan")))
    with pytest.raises(ValueError, match="cam_time_offset_s"):
        SimOptions(cam_time_offset_s=())
    with pytest.raises(ValueError, match="3 offsets for 2 cameras"):
        SimOptions(cam_time_offset_s=(0.0, 0.01, 0.02)).camera_offsets_s(2)