"""Initialisation from nothing: pose, velocity, gravity check, P0, monocular fallback, failures."""
import cv2
import numpy as np
import pytest

from fusion import camera, init, so3
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, CameraObservation, ImuSample, NavState
from test_optical import exposure, random_pose


def _static_imu(rig, R_BC, rng, n=50, t0=9.8):
    """Calibrated IMU samples of a tool at rest: a_m = -R^T g + noise, w_m = noise."""
    f_B = -R_BC.T @ rig.gravity_C_m_s2
    return [ImuSample(t0 + k / 250.0, rng.normal(scale=0.002, size=3), f_B + rng.normal(scale=0.03, size=3))
            for k in range(n)]


@pytest.mark.parametrize("seed", range(8))
def test_pose_from_one_exposure(thesis_rig, seed):
    rng = np.random.default_rng(seed)
    p, R = random_pose(rng, thesis_rig)
    res = init.initialise(thesis_rig, exposure(thesis_rig, p, R, rng))
    assert res.ok, res.reason
    assert res.source == "stereo" and res.n_markers == 4 and res.residual_px < 1.5
    assert isinstance(res.state, NavState)
    assert np.linalg.norm(res.state.p_C - p) < 5e-3
    assert np.degrees(so3.angle_between(res.state.q_BC, so3.rot_to_quat(R))) < 1.0
    assert np.allclose(res.state.v_C, 0) and np.allclose(res.state.a_b_B_m_s2, 0)
    assert np.allclose(res.state.w_b_B_rad_s, 0)
    assert res.static is None and np.isnan(res.gravity_angle_deg)  # no IMU given
    P0 = res.P0
    assert P0.shape == (15, 15) and np.allclose(P0, P0.T) and np.all(np.linalg.eigvalsh(P0) > 0)
    assert np.allclose(P0[IDX_P, IDX_P], res.pose.P_pose[:3, :3])
    assert np.allclose(P0[IDX_TH, IDX_TH], res.pose.P_pose[3:, 3:])
    assert np.allclose(P0[IDX_P, IDX_TH], res.pose.P_pose[:3, 3:])
    assert np.allclose(np.diag(P0[IDX_V, IDX_V]), 0.5 ** 2)  # velocity unknown
    assert np.allclose(np.diag(P0[IDX_BA, IDX_BA]), 0.1 ** 2)  # floors dominate the rig's walk densities
    assert np.allclose(np.diag(P0[IDX_BW, IDX_BW]), 0.01 ** 2)
    assert np.allclose(P0[IDX_P, IDX_V], 0) and np.allclose(P0[IDX_BA, IDX_BW], 0)


def test_pose_errors_are_within_the_covariance(thesis_rig):
    """The attitude and position errors over many random initialisations are consistent with P0."""
    rng = np.random.default_rng(21)
    nees = []
    for _ in range(30):
        p, R = random_pose(rng, thesis_rig)
        res = init.initialise(thesis_rig, exposure(thesis_rig, p, R, rng))
        e = np.r_[res.state.p_C - p, so3.log(so3.quat_to_rot(res.state.q_BC) @ R.T)]
        P = res.P0[np.r_[0:3, 6:9]][:, np.r_[0:3, 6:9]]
        nees.append(e @ np.linalg.solve(P, e))
    assert 2.0 < np.mean(nees) < 9.0  # chi2(6) mean 6; sigma_px 0.5 vs 0.42 true gives about 4


def test_static_gravity_check(thesis_rig):
    rng = np.random.default_rng(22)
    p, R = random_pose(rng, thesis_rig)
    obs = exposure(thesis_rig, p, R, rng)
    res = init.initialise(thesis_rig, obs, _static_imu(thesis_rig, R, rng))
    assert res.ok and res.static is True and res.gravity_angle_deg < 1.5
    assert np.allclose(np.diag(res.P0[IDX_V, IDX_V]), 0.02 ** 2)  # static: velocity known to be ~0
    # an IMU that disagrees by 30 deg (e.g. a wrong marker-body rotation in the rig)
    R_wrong = so3.exp(np.array([np.radians(30), 0.0, 0.0])) @ R
    bad = init.initialise(thesis_rig, obs, _static_imu(thesis_rig, R_wrong, rng))
    assert not bad.ok and "gravity" in bad.reason and 27 < bad.gravity_angle_deg < 33
    # moving: the angle is reported but the pose stays valid
    moving = [ImuSample(s.t_s, s.omega_B_rad_s + [0.5, 0.0, 0.0], s.a_B_m_s2) for s in
              _static_imu(thesis_rig, R_wrong, rng)]
    res = init.initialise(thesis_rig, obs, moving)
    assert res.ok and res.static is False and res.gravity_angle_deg > 25


def test_gravity_angle_first_principles():
    g = np.array([0.0, 9.81, 0.0])
    q = so3.quat_exp(np.array([0.3, -0.2, 0.5]))
    f = -so3.quat_to_rot(q).T @ g
    assert init.gravity_angle_deg(q, f, g) < 1e-6
    axis = np.cross(f, [1.0, 0.0, 0.0])
    f2 = so3.exp(np.radians(20) * axis / np.linalg.norm(axis)) @ f  # 20 deg about an axis normal to f
    assert np.isclose(init.gravity_angle_deg(q, f2, g), 20.0, atol=1e-6)


def test_velocity_from_successive_exposures(thesis_rig):
    rng = np.random.default_rng(23)
    p, R = random_pose(rng, thesis_rig, z=(0.8, 0.9))
    v = np.array([0.15, -0.05, 0.1])
    exps = [exposure(thesis_rig, p + v * 0.02 * k, R, rng, t_s=3.0 + 0.02 * k) for k in range(3)]
    res = init.initialise(thesis_rig, exps)
    assert res.ok and "3 optical poses" in res.extra["velocity"]
    assert np.allclose(res.state.p_C, p + v * 0.04, atol=5e-3)
    Pv = res.P0[IDX_V, IDX_V]
    e = res.state.v_C - v
    assert e @ np.linalg.solve(Pv, e) < 16.0  # well inside the stated uncertainty
    assert np.linalg.norm(e) < 0.1
    assert np.all(np.sqrt(np.diag(Pv)) < 0.2)  # far better than "unknown" (0.5 m/s)
    # an exposure too old is not used
    res = init.initialise(thesis_rig, [exposure(thesis_rig, p, R, rng, t_s=1.0), exps[-1]])
    assert res.extra["velocity"] == "zero (unknown)"


def test_failure_reasons(thesis_rig):
    rng = np.random.default_rng(24)
    res = init.initialise(thesis_rig, [])
    assert not res.ok and "no camera frames" in res.reason
    empty = [CameraObservation(2.0, 0, np.zeros((0, 2))), CameraObservation(2.0, 1, np.zeros((0, 2)))]
    res = init.initialise(thesis_rig, empty)
    assert not res.ok and "blobs" in res.reason and res.state is None and res.P0 is None
    p, R = random_pose(rng, thesis_rig)
    two = exposure(thesis_rig, p, R, rng, drop={0: [0, 1], 1: [0, 1]})
    assert [len(o.uv_px) for o in two] == [2, 2]
    res = init.initialise(thesis_rig, two)
    assert not res.ok and "fewer than 3" in res.reason and res.extra["blobs"] == {0: 2, 1: 2}


def test_monocular_fallback(thesis_rig):
    rng = np.random.default_rng(25)
    errs = []
    for k in range(6):
        p, R = random_pose(rng, thesis_rig)
        obs = exposure(thesis_rig, p, R, rng, drop={1: [0, 1, 2, 3]})  # camera 1 sees nothing
        res = init.initialise(thesis_rig, obs)
        assert res.ok, res.reason
        assert res.source == "monocular" and res.n_markers == 4
        errs.append((np.linalg.norm(res.state.p_C - p), so3.angle_between(res.state.q_BC, so3.rot_to_quat(R))))
    errs = np.array(errs)
    assert errs[:, 0].max() < 0.01 and np.degrees(errs[:, 1].max()) < 4.0  # one camera: depth is weak
    # with 3 blobs in one camera and none in the other there is nothing to go on
    obs = exposure(thesis_rig, p, R, rng, drop={0: [0], 1: [0, 1, 2, 3]})
    res = init.initialise(thesis_rig, obs)
    assert not res.ok and "monocular" in res.reason


def test_monocular_pose_matches_opencv_with_the_true_labels(thesis_rig):
    cam = thesis_rig.cameras[1]  # not the reference: exercises the extrinsics
    rng = np.random.default_rng(26)
    p, R = random_pose(rng, thesis_rig)
    mB = thesis_rig.unit.markers_B_m
    uv = camera.project(cam, mB @ R.T + p)
    perm = rng.permutation(4)
    mp = init.monocular_pose(cam, uv[perm], mB, cam_index=1)
    assert mp.ok
    bi, mj = mp.labels[1]
    assert np.array_equal(perm[bi], mj)
    # OpenCV with the right labels gives the camera-frame pose; convert and compare
    ok, rvec, tvec = cv2.solvePnP(mB, uv, cam.K, cam.dist, flags=cv2.SOLVEPNP_ITERATIVE)
    R_B_Ci = cv2.Rodrigues(rvec)[0]
    R_C_Ci = np.linalg.inv(cam.R_Ci_C)
    assert np.allclose(mp.p_C, R_C_Ci @ (tvec.ravel() - cam.t_Ci_C_m), atol=1e-6)
    assert so3.angle_between(mp.q_BC, so3.rot_to_quat(R_C_Ci @ R_B_Ci)) < 1e-6
    assert np.allclose(mp.p_C, p, atol=1e-8)


def test_velocity_from_two_poses_and_the_imu_is_exact_for_a_known_motion():
    """A tool oscillating at 7 Hz and turning: positions 80 ms apart plus the IMU between them give the
    velocity at the second (an exact integral of the model, not a finite difference, which is off by
    the velocity's whole amplitude here)."""
    from fusion.init import velocity_from_imu
    from fusion.types import ImuSample

    g_C = np.array([0.0, 9.81, 0.0])
    w = 2 * np.pi * 7.0
    A = np.array([0.005, 0.002, -0.003])
    omega_B = np.array([0.3, -0.5, 0.8])  # constant body rate
    R0 = so3.exp(np.array([0.2, -0.1, 0.4]))

    def p(t):
        return A * np.sin(w * t)

    def v(t):
        return A * w * np.cos(w * t)

    def acc(t):
        return -A * w * w * np.sin(w * t)

    def R(t):
        return R0 @ so3.exp(omega_B * t)

    t0, t1 = 0.012, 0.092

    def err(dt):
        imu = [ImuSample(t, omega_B, R(t).T @ (acc(t) - g_C)) for t in np.arange(0.0, 0.1 + 1e-9, dt)]
        return np.linalg.norm(velocity_from_imu(p(t0), t0, p(t1), R(t1), t1, imu, g_C) - v(t1)), imu

    fd = (p(t1) - p(t0)) / (t1 - t0)
    assert np.linalg.norm(fd - v(t1)) > 0.05  # the finite difference is useless at this rate
    e4, imu = err(0.004)
    e2, _ = err(0.002)
    # 250 Hz samples: under 1 mm/s (the pose noise alone gives ~10 mm/s); the trapezoidal rule and the
    # linear interpolation of the inputs are second order: half the interval, a quarter of the error
    assert e4 < 1e-3 and 3.0 < e4 / e2 < 5.0, (e4, e2)
    # an IMU that does not cover the span gives no velocity
    assert velocity_from_imu(p(t0), t0, p(t1), R(t1), t1, imu[10:], g_C) is None
