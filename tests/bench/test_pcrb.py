"""The posterior Cramer-Rao bound (bench/pcrb.py) against closed forms and monotonicity."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.pcrb import (TruthTrack, effective_sigma_px, kinematics_from_poses, pcrb, pose_information,
                        pose_jacobian)
from fusion import camera as cam_model
from fusion import so3
from fusion.params import FilterParams
from fusion.types import IDX_BA, IDX_BW, IDX_V, N_ERR

P_NOM = np.array([0.04, -0.005, 0.93])
Q_NOM = so3.quat_normalize(np.array([0.0, 0.987, -0.047, 0.155]))
POSE = np.array([0, 1, 2, 6, 7, 8])


def _static_track(rig, seconds=0.4, cam_every=5, imu_hz=250.0, g=None):
    """Truth of a unit at rest at the nominal pose: every marker in both cameras, exposures on
    every ``cam_every``-th IMU sample."""
    n = int(round(seconds * imu_hz)) + 1
    t = 1.0 + np.arange(n) / imu_hz
    R = so3.quat_to_rot(Q_NOM)
    g_C = np.asarray(rig.gravity_C_m_s2 if g is None else g, float)
    f_B = np.tile(R.T @ (-g_C), (n, 1))
    z = np.zeros((n, 3))
    tc = t[::cam_every]
    vis = np.ones((len(tc), len(rig.cameras), len(rig.unit.markers_B_m)), bool)
    return TruthTrack(t, np.tile(P_NOM, (n, 1)), np.tile(Q_NOM, (n, 1)), z, z, z, z, f_B, tc, vis)


def test_effective_sigma():
    assert effective_sigma_px(0.3, 1.0) == pytest.approx(np.sqrt(0.09 + 1 / 12))
    assert effective_sigma_px(0.3, 0.0) == pytest.approx(0.3)
    with pytest.raises(ValueError):
        effective_sigma_px(-1.0, 1.0)


def test_pose_jacobian_matches_finite_differences(thesis_rig):
    """d uv / d[dp, dtheta] (left attitude error) against central differences of fusion.camera.project."""
    vis = np.ones((2, 4), bool)
    uv, H = pose_jacobian(thesis_rig, P_NOM, Q_NOM, vis)
    m_B = thesis_rig.unit.markers_B_m
    R = so3.quat_to_rot(Q_NOM)

    def uv_at(dx):
        Rp = so3.exp(dx[3:]) @ R
        m_C = P_NOM + dx[:3] + m_B @ Rp.T
        return np.concatenate([cam_model.project(c, m_C) for c in thesis_rig.cameras]).reshape(-1)

    np.testing.assert_allclose(uv.reshape(-1), uv_at(np.zeros(6)), atol=1e-9)
    Hn = np.zeros((16, 6))
    for k, h in enumerate([1e-6] * 3 + [1e-6] * 3):
        d = np.zeros(6)
        d[k] = h
        Hn[:, k] = (uv_at(d) - uv_at(-d)) / (2 * h)
    np.testing.assert_allclose(H, Hn, rtol=1e-5, atol=1e-3)


def test_static_pose_information_adds_over_frames(thesis_rig):
    """IMU carrying nothing (no gravity, unit at rest, no process noise, velocity and biases known):
    the pose is a constant seen N times, so its information is the prior's plus N times the
    information of one frame, J^T J / sigma^2."""
    rig = dataclasses.replace(thesis_rig, gravity_C_m_s2=np.zeros(3))
    track = _static_track(rig, g=np.zeros(3))
    sig = 0.42
    params = FilterParams.from_rig(rig, xi_a=0.0, xi_w=0.0, xi_ab=0.0, xi_wb=0.0)
    P0 = np.zeros((N_ERR, N_ERR))
    Pp0 = np.diag(np.repeat([0.002 ** 2, np.radians(1.0) ** 2], 3))
    P0[np.ix_(POSE, POSE)] = Pp0
    for sl in (IDX_V, IDX_BA, IDX_BW):
        P0[sl, sl] = 1e-16 * np.eye(3)
    res = pcrb(rig, track, sig, params=params, P0=P0)
    I1 = pose_information(rig, P_NOM, Q_NOM, np.ones((2, 4), bool), sig)
    for n in (1, 5, len(track.cam_t_s)):
        expected = np.linalg.inv(np.linalg.inv(Pp0) + n * I1)
        np.testing.assert_allclose(res.P_pose_post[n - 1], expected, rtol=1e-5, atol=1e-18)
    # and the bound is sampled before each exposure's update: the prior of frame n is frame n-1's posterior
    k = np.searchsorted(track.t_s, track.cam_t_s[3])
    np.testing.assert_allclose(res.P_pose[k], res.P_pose_post[2], rtol=1e-6, atol=1e-18)


def test_huge_imu_noise_gives_the_single_frame_bound(thesis_rig):
    """With an IMU that carries no information from one frame to the next, each posterior is the
    inverse of one frame's information (the CRB of a purely optical pose)."""
    track = _static_track(thesis_rig, seconds=0.2)
    sig = 0.42
    params = FilterParams.from_rig(thesis_rig, xi_a=300.0, xi_w=300.0)
    res = pcrb(thesis_rig, track, sig, params=params)
    crb = np.linalg.inv(pose_information(thesis_rig, P_NOM, Q_NOM, np.ones((2, 4), bool), sig))
    for j in (2, 5, len(track.cam_t_s) - 1):
        np.testing.assert_allclose(res.P_pose_post[j], crb, rtol=2e-3, atol=1e-3 * np.abs(crb).max())


@pytest.fixture(scope="module")
def freehand_track(thesis_rig):
    from sim.options import SimOptions
    from sim.sensor_unit import SensorUnitSim

    _, tr = SensorUnitSim(thesis_rig, "freehand", seed=5, options=SimOptions()).generate(4.0)
    return tr


def test_bound_decreases_with_pixel_noise_and_camera_rate(thesis_rig, freehand_track):
    track = TruthTrack.from_sim(freehand_track)
    t0 = track.t_s[0] + 2.0
    b = {s: pcrb(thesis_rig, track, s).window(t0) for s in (0.2, 0.4)}
    slow = pcrb(thesis_rig, track.every_nth_exposure(2), 0.4).window(t0)  # 25 Hz
    assert b[0.2][0] < 0.8 * b[0.4][0] and b[0.2][1] < 0.8 * b[0.4][1]
    assert b[0.4][0] < 0.9 * slow[0] and b[0.4][1] < 0.95 * slow[1]
    # the fused bound is below the purely optical one (one frame, no IMU)
    crb = np.linalg.inv(pose_information(thesis_rig, track.p_C[-1], track.q_BC[-1], np.ones((2, 4), bool), 0.4))
    assert b[0.4][0] < np.sqrt(np.trace(crb[:3, :3])) and b[0.4][1] < np.sqrt(np.trace(crb[3:, 3:]))


def test_occlusion_grows_the_bound(thesis_rig, freehand_track):
    """Hiding every marker for 0.3 s: the bound grows during the blackout and at least by the
    accelerometer white noise alone (xi_a^2 T^3 / 3 per axis), then returns."""
    track = TruthTrack.from_sim(freehand_track)
    vis = track.visible.copy()
    t_rel = track.cam_t_s - track.t_s[0]
    hidden = (t_rel >= 2.5) & (t_rel < 2.8)
    vis[hidden] = False
    res = pcrb(thesis_rig, dataclasses.replace(track, visible=vis), 0.42)
    k_end = np.searchsorted(res.t_s, track.t_s[0] + 2.8 - 1e-6) - 1
    k_start = np.searchsorted(res.t_s, track.t_s[0] + 2.5) - 1
    tr_end = np.trace(res.P_pose[k_end, :3, :3])
    xi_a = FilterParams.from_rig(thesis_rig).xi_a
    T = res.t_s[k_end] - res.t_s[k_start]
    assert tr_end > np.trace(res.P_pose[k_start, :3, :3]) + 3 * xi_a ** 2 * T ** 3 / 3
    assert np.trace(res.P_pose[-1, :3, :3]) < 0.1 * tr_end


def test_kinematics_from_poses_matches_the_simulator(thesis_rig, freehand_track):
    tr = freehand_track
    w, f = kinematics_from_poses(tr.t_s, tr.p_C, tr.q_BC, tr.v_C, thesis_rig.gravity_C_m_s2)
    inner = slice(2, -2)
    assert np.max(np.abs(w[inner] - tr.omega_B[inner])) < 2e-3  # rad/s (rates up to ~1 rad/s)
    assert np.max(np.abs(f[inner] - tr.f_B[inner])) < 0.05  # m/s^2 (tremor ~1 m/s^2)


def test_bad_input(thesis_rig):
    track = _static_track(thesis_rig, seconds=0.04)
    with pytest.raises(ValueError):
        pcrb(thesis_rig, track, 0.0)
    with pytest.raises(ValueError):
        pcrb(thesis_rig, dataclasses.replace(track, visible=track.visible[:, :, :2]), 0.4)
