"""First-principles checks shared by every filter (RIEKF, LIEKF, MEKF, indirect RIEKF).

- ``H`` against central finite differences of the full measurement function
  ``y(x_hat (+) xi)`` in all 15 error directions, with lens distortion on;
- ``Phi`` against finite differences of the nominal dynamics integrated with
  fine sub-steps; ``(Phi, Qd)`` against ``scipy.linalg.expm`` of the Van Loan
  block matrix;
- the error definition: ``boxminus`` inverts ``boxplus``, the in-place
  retraction equals ``boxplus``, the map to the common covariance convention
  equals the Jacobian of the common error;
- the kernels equal the filters' numpy specification: pixel rows against ``_H_pixels`` on
  OpenCV's projection and Jacobian, covariance views against ``_T_common``, the reset against
  ``_reset_jacobian`` (itself checked by finite differences of ``boxplus``/``boxminus``);
- time handling: reordered samples, gaps, late frames, propagate_to.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from _fusion_traj import Trajectory, run, simulate
from scipy.linalg import expm

from fusion import camera, so3
from fusion._jit import kernels
from fusion.filter_base import H_COLS
from fusion.indirect import IndirectRIEKF
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample, NavState

FILTERS = (RIEKF, LIEKF, MEKF, IndirectRIEKF)
DIST = np.array([-0.21, 0.09, 0.0012, -0.0009, -0.02])


@pytest.fixture(scope="module")
def rig_dist(thesis_rig):
    cams = tuple(dataclasses.replace(c, dist=DIST * (1 + 0.1 * i)) for i, c in enumerate(thesis_rig.cameras))
    return dataclasses.replace(thesis_rig, cameras=cams)


def _state(rng=None) -> NavState:
    traj = Trajectory.random(np.random.default_rng(3) if rng is None else rng)
    return traj.nav(1.3, [0.02, -0.01, 0.03], [0.004, -0.003, 0.002])


def _common_error(x_true: NavState, x_hat: NavState) -> np.ndarray:
    """The common convention, written independently of the filters."""
    R_t, R_h = so3.quat_to_rot(x_true.q_BC), so3.quat_to_rot(x_hat.q_BC)
    return np.concatenate((x_true.p_C - x_hat.p_C, x_true.v_C - x_hat.v_C, so3.log(R_t @ R_h.T),
                           x_true.a_b_B_m_s2 - x_hat.a_b_B_m_s2, x_true.w_b_B_rad_s - x_hat.w_b_B_rad_s))


@pytest.mark.parametrize("F", FILTERS)
def test_boxplus_boxminus_and_retraction(F, thesis_rig):
    f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    x = _state()
    rng = np.random.default_rng(1)
    for _ in range(5):
        xi = rng.normal(0, 1, 15) * np.repeat([0.01, 0.05, 0.05, 0.02, 0.005], 3)
        y = f.boxplus(x, xi)
        np.testing.assert_allclose(f.boxminus(y, x), xi, rtol=1e-9, atol=1e-12)
        f.initialize(0.0, x)
        f._retract(xi)
        s = f.state
        for a, b in zip((s.p_C, s.v_C, s.a_b_B_m_s2, s.w_b_B_rad_s), (y.p_C, y.v_C, y.a_b_B_m_s2, y.w_b_B_rad_s)):
            np.testing.assert_allclose(a, b, atol=1e-13)
        assert so3.angle_between(s.q_BC, y.q_BC) < 1e-9


@pytest.mark.parametrize("F", FILTERS)
def test_common_covariance_map_is_the_jacobian_of_the_common_error(F, thesis_rig):
    f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    x = _state()
    f.initialize(0.0, x)
    T = f._T_common(f.R_BC())
    eps = 1e-6
    T_fd = np.empty((15, 15))
    for i in range(15):
        e = np.zeros(15)
        e[i] = eps
        T_fd[:, i] = (_common_error(f.boxplus(x, e), x) - _common_error(f.boxplus(x, -e), x)) / (2 * eps)
    np.testing.assert_allclose(T, T_fd, atol=1e-8)
    # P0 is given in the common convention and comes back unchanged
    P0 = np.diag(np.arange(1.0, 16.0)) * 1e-4
    P0[0, 6] = P0[6, 0] = 2e-5
    f.initialize(0.0, x, P0)
    np.testing.assert_allclose(f.covariance_common(), P0, atol=1e-15)
    np.testing.assert_allclose(f.pose_covariance(), P0[np.ix_(H_COLS, H_COLS)], atol=1e-15)


@pytest.mark.parametrize("F", FILTERS)
@pytest.mark.parametrize("camera", [0, 1])
def test_H_against_finite_differences_with_distortion(F, camera, rig_dist):
    f = F(rig_dist, FilterParams.from_rig(rig_dist, sigma_px=0.5))
    x = _state()
    f.initialize(0.0, x)
    uv, H, depth = f.predict_markers(camera)
    assert np.all(depth > 0.5)
    np.testing.assert_allclose(uv, f.measure(x, camera), atol=1e-9)
    eps = 1e-6
    H_fd = np.empty((len(uv), 2, 15))
    for i in range(15):
        e = np.zeros(15)
        e[i] = eps
        H_fd[:, :, i] = (f.measure(f.boxplus(x, e), camera) - f.measure(f.boxplus(x, -e), camera)) / (2 * eps)
    scale = np.abs(H_fd).max()
    assert scale > 100.0  # pixels per metre / radian: a real Jacobian
    np.testing.assert_allclose(H, H_fd, atol=1e-6 * scale)
    # innovation covariance of the same H
    S = f.innovation_cov(camera)
    S_ref = np.einsum("nij,jk,nlk->nil", H, f.P, H) + 0.25 * np.eye(2)
    np.testing.assert_allclose(S, S_ref, rtol=1e-10)


def test_indirect_H_points_against_finite_differences(thesis_rig):
    f = IndirectRIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    x = _state()
    f.initialize(0.0, x)
    m_C, H = f.predict_points()

    def h(xs):
        return xs.p_C + thesis_rig.unit.markers_B_m @ so3.quat_to_rot(xs.q_BC).T

    np.testing.assert_allclose(m_C, h(x), atol=1e-12)
    eps = 1e-6
    for i in range(15):
        e = np.zeros(15)
        e[i] = eps
        col = (h(f.boxplus(x, e)) - h(f.boxplus(x, -e))) / (2 * eps)
        np.testing.assert_allclose(H[:, :, i], col, atol=1e-8)


# strong rates and forces, so that every block of A matters over the step
_IMU0 = (np.array([1.5, -2.0, 1.0]), np.array([3.0, -12.0, 4.0]))
_IMU1 = (np.array([1.7, -1.8, 1.1]), np.array([3.5, -11.0, 3.0]))


def _propagated(F, rig, x, t0, dt, **kw):
    f = F(rig, FilterParams.from_rig(rig, sigma_px=0.5, **kw))
    f.initialize(t0, x)
    f.propagate(ImuSample(t0, *_IMU0))
    f.propagate(ImuSample(t0 + dt, *_IMU1))
    return f


@pytest.mark.parametrize("F", (RIEKF, LIEKF, MEKF))
def test_Phi_against_finite_differences_of_the_dynamics(F, thesis_rig):
    """Propagate x_hat and x_hat (+) (+-eps e_i) with the same input (fine sub-steps, i.e. the
    continuous dynamics) and compare the error after dt with Phi e_i from one filter step."""
    t0, dt = 1.0, 0.004
    x = _state()
    g = _propagated(F, thesis_rig, x, t0, dt)
    Phi, _ = g.discretise(dt)
    x1 = _propagated(F, thesis_rig, x, t0, dt, max_step_s=dt / 64).state
    eps = 1e-5
    for i in range(15):
        e = np.zeros(15)
        e[i] = eps
        xp = _propagated(F, thesis_rig, g.boxplus(x, e), t0, dt, max_step_s=dt / 64).state
        xm = _propagated(F, thesis_rig, g.boxplus(x, -e), t0, dt, max_step_s=dt / 64).state
        col = (g.boxminus(xp, x1) - g.boxminus(xm, x1)) / (2 * eps)
        err = np.linalg.norm(col - Phi[:, i]) / np.linalg.norm(Phi[:, i])
        assert err < 1e-4, (i, err, col, Phi[:, i])


@pytest.mark.parametrize("F", (RIEKF, LIEKF, MEKF))
@pytest.mark.parametrize("dt", [0.004, 0.005])
def test_discretisation_against_van_loan(F, dt, thesis_rig):
    g = _propagated(F, thesis_rig, _state(), 1.0, dt)
    A = g.A_matrix()
    Qc = np.diag(g.params.qc_diag)
    n = 15
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * dt)
    Phi_ref = E[n:, n:].T
    Qd_ref = Phi_ref @ E[:n, n:]
    Phi, Qd = g.discretise(dt)
    np.testing.assert_allclose(Phi, Phi_ref, atol=1e-6)
    np.testing.assert_allclose(Phi, expm(A * dt), atol=1e-6)
    # Qd element-wise, relative to its scale sqrt(Qd_ii Qd_jj) (the p block is ~dt^2 smaller than v)
    d = np.sqrt(np.clip(np.diag(Qd_ref), 1e-300, None))
    rel = np.abs(Qd - Qd_ref) / np.outer(d, d)
    live = np.diag(Qd_ref) > 0
    assert rel[np.ix_(live, live)].max() < 2e-3
    # the three leading terms of every block are right: pp = xi_a^2 dt^3 / 3
    xa2 = g.params.xi_a ** 2
    np.testing.assert_allclose(np.diag(Qd)[:3], np.diag(Qd_ref)[:3], rtol=2e-3)
    np.testing.assert_allclose(np.diag(Qd_ref)[:3], xa2 * dt ** 3 / 3, rtol=0.05)


# --------------------------------------------------------------------------- time handling


def _imu(t, w=(0.3, -0.2, 0.1), a=(0.2, -9.7, 0.5)):
    return ImuSample(t, np.array(w, float), np.array(a, float))


@pytest.fixture()
def filt(thesis_rig):
    f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    f.initialize(10.0, _state())
    f.propagate(_imu(10.0))
    return f


def test_out_of_order_sample_is_ignored(filt):
    filt.propagate(_imu(10.004))
    x, P = filt.state, filt.P
    assert filt.propagate(_imu(10.002)) is False
    assert filt.propagate_to(10.001) is False
    assert filt.n_out_of_order == 2
    np.testing.assert_array_equal(filt.state.p_C, x.p_C)
    np.testing.assert_array_equal(filt.P, P)
    assert filt.t_s == 10.004
    filt.propagate(_imu(10.008))
    assert filt.t_s == pytest.approx(10.008)


def test_gap_is_not_integrated_and_grows_the_covariance(filt):
    x = filt.state
    sp0 = np.sqrt(np.diag(filt.pose_covariance()))
    filt.propagate(_imu(10.8))
    assert filt.n_gaps == 1 and filt.t_s == 10.8
    np.testing.assert_array_equal(filt.state.p_C, x.p_C)
    sp1 = np.sqrt(np.diag(filt.pose_covariance()))
    assert np.all(sp1[:3] > sp0[:3] + 0.2) and np.all(sp1[3:] > sp0[3:] + 0.5)
    filt.propagate(_imu(10.804))  # continues normally
    assert filt.n_gaps == 1 and filt.n_predict == 1


def test_propagate_to_then_propagate_equals_one_step_with_zero_order_hold(thesis_rig):
    x = _state()
    fs = []
    for split in (False, True):
        f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5, input_hold="zoh"))
        f.initialize(1.0, x)
        f.propagate(_imu(1.0))
        if split:
            f.propagate_to(1.0017)
            assert f.t_s == pytest.approx(1.0017)
        f.propagate(_imu(1.004, w=(9, 9, 9), a=(9, 9, 9)))  # new sample not used with a ZOH
        fs.append(f)
    a, b = fs[0].state, fs[1].state
    np.testing.assert_allclose(a.p_C, b.p_C, atol=1e-12)
    np.testing.assert_allclose(a.v_C, b.v_C, atol=1e-10)
    assert so3.angle_between(a.q_BC, b.q_BC) < 1e-10
    # the covariance of two sub-steps equals that of one step to the discretisation order
    d = np.sqrt(np.diag(fs[0].P))
    assert np.abs((fs[0].P - fs[1].P) / np.outer(d, d)).max() < 1e-6


@pytest.mark.parametrize("F", (RIEKF, LIEKF, MEKF))
def test_propagate_to_an_exposure_with_the_next_sample_splits_the_interval_exactly(F, thesis_rig):
    """Stopping at an exposure 3 ms after a sample, then taking the next sample, must give the state of
    not stopping when the next sample is known (the roll-back's case): the input is interpolated, not
    held. Held, the stop leaves an error of ~d^2/2 times the input's rate of change (a bias that an
    online time offset reads as latency)."""
    x = _state()
    s0 = _imu(1.0, w=(0.1, 0.2, 0.3), a=(0.1, 0.0, 9.8))
    s1 = _imu(1.004, w=(1.1, -0.8, 0.5), a=(2.0, 1.0, 9.0))
    out = {}
    for how in ("one step", "interpolated", "held"):
        f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
        f.initialize(1.0, x)
        f.propagate(s0)
        if how != "one step":
            assert f.propagate_to(1.003, s1 if how == "interpolated" else None)
            assert f.t_s == pytest.approx(1.003)
        f.propagate(s1)
        out[how] = f
    ref = out["one step"]
    d = np.sqrt(np.diag(ref.P))

    def diffs(f):
        a, b = ref.state, f.state
        return (so3.angle_between(a.q_BC, b.q_BC), np.abs(a.v_C - b.v_C).max(), np.abs(a.p_C - b.p_C).max(),
                np.abs((ref.P - f.P) / np.outer(d, d)).max())

    dq, dv, dp, dP = diffs(out["interpolated"])
    # to the integrator's order (a large change of input in 4 ms: 1.5e-10 rad, 6e-6 m/s here) ...
    assert dq < 1e-9 and dv < 3e-5 and dp < 1e-7 and dP < 3e-5
    dq_h, dv_h, _, _ = diffs(out["held"])
    assert dq_h > 1e-4 and dv_h > 1e-4  # ... against 1.6e-3 rad and 1.6e-3 m/s held


def test_linear_input_hold_is_second_order(thesis_rig):
    """A rate varying linearly between two samples: the linear hold (with its coning term)
    integrates the attitude to third order, the zero-order hold lags by half a sample."""
    x = _state()
    w0, w1 = np.array([0.5, -1.0, 2.0]), np.array([0.7, -0.6, 1.0])
    ref, n = x.q_BC, 2000
    for k in range(n):  # fine reference: midpoint rate over 2000 sub-steps
        ref = so3.quat_mul(ref, so3.quat_exp((w0 + (w1 - w0) * (k + 0.5) / n) * 0.004 / n))
    errs = {}
    for hold in ("linear", "zoh"):
        f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5, input_hold=hold))
        f.initialize(1.0, x)
        f.propagate(ImuSample(1.0, w0 + x.w_b_B_rad_s, np.zeros(3)))
        f.propagate(ImuSample(1.004, w1 + x.w_b_B_rad_s, np.zeros(3)))
        errs[hold] = so3.angle_between(f.state.q_BC, ref)
    assert errs["linear"] < 1e-9 and errs["zoh"] > 1e-3


def test_late_correction_is_refused_and_future_one_propagates(filt, thesis_rig):
    filt.propagate(_imu(10.004))
    x = filt.state
    uv = filt.measure(x, 0)
    rep = filt.correct(10.002, 0, uv, np.arange(4))
    assert rep.n_used == 0 and filt.n_late == 1 and np.isnan(rep.nis)
    np.testing.assert_array_equal(filt.state.p_C, x.p_C)
    rep = filt.correct(10.006, 0, uv, np.arange(4))
    assert rep.n_used == 4 and rep.dof == 8 and filt.t_s == pytest.approx(10.006)


def test_bad_input_raises(filt):
    uv = np.zeros((2, 2))
    with pytest.raises(ValueError):
        filt.correct(10.0, 2, uv, [0, 1])
    with pytest.raises(ValueError):
        filt.correct(10.0, 0, uv, [0])
    with pytest.raises(ValueError):
        filt.correct(10.0, 0, uv, [1, 1])
    with pytest.raises(ValueError):
        filt.correct(10.0, 0, uv, [0, 7])
    with pytest.raises(ValueError):
        filt.propagate(ImuSample(10.1, np.array([np.nan, 0, 0]), np.zeros(3)))
    with pytest.raises(ValueError):
        FilterParams.from_rig(filt.rig, sigma_px=0.0)
    with pytest.raises(TypeError):
        FilterParams.from_rig(filt.rig, sigma_pix=1.0)
    with pytest.raises(RuntimeError):
        RIEKF(filt.rig).propagate(_imu(0.0))


def test_partial_observation_single_marker_is_used(filt):
    x = filt.state
    P0 = filt.P
    uv = filt.measure(x, 1)[[2]] + [1.0, -0.5]
    rep = filt.correct(10.0, 1, uv, [2])
    assert rep.n_used == 1 and rep.dof == 2 and np.isfinite(rep.nis)
    assert np.trace(filt.P[:9, :9]) < np.trace(P0[:9, :9])


def test_marker_behind_camera_is_rejected(thesis_rig):
    f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    x = _state()
    x.p_C = np.array([0.0, 0.0, -1.0])  # behind the reference camera
    f.initialize(0.0, x)
    rep = f.correct(0.0, 0, np.full((2, 2), 500.0), [0, 1])
    assert rep.n_used == 0 and rep.n_rejected == 2


def test_correct_frame_equals_sequential_corrections(thesis_rig):
    """One stereo frame: the joint update equals the two sequential ones up to the
    relinearisation between them (small when the prior is tight)."""
    x = _state()
    prior = x.copy()
    prior.p_C = prior.p_C + [3e-4, -2e-4, 5e-4]
    P0 = np.diag(np.repeat(np.square([1e-3, 0.01, 3e-3, 0.01, 1e-3]), 3))
    rng = np.random.default_rng(5)
    f0 = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    obs = [(c, f0.measure(x, c) + rng.normal(0, 0.5, (4, 2)), np.arange(4)) for c in (0, 1)]
    fs = [RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5)) for _ in range(2)]
    for f in fs:
        f.initialize(1.0, prior, P0)
    reps = [fs[0].correct(1.0, *o) for o in obs]
    rep = fs[1].correct_frame(1.0, obs)
    assert rep.camera == -1 and rep.n_used == 8 and rep.dof == 16
    assert sum(r.dof for r in reps) == 16
    a, b = fs[0].state, fs[1].state
    step = np.linalg.norm(b.p_C - prior.p_C)
    assert step > 1e-4
    assert np.linalg.norm(a.p_C - b.p_C) < 1e-3 * step
    d = np.sqrt(np.diag(fs[1].P))
    # (relinearisation and the reset Jacobian of a correction of ~1e-3 rad)
    assert np.abs((fs[0].P - fs[1].P) / np.outer(d, d)).max() < 5e-3


def test_run_helper_and_counters(thesis_rig):
    data = simulate(thesis_rig, Trajectory.random(np.random.default_rng(2)), 0.1)
    f = LIEKF(thesis_rig)
    f.initialize(data.t_imu[0], data.truth[0])
    run(f, data)
    assert f.n_predict == len(data.t_imu) - 1 and f.n_correct == 2 * 6
    assert f.n_gaps == f.n_late == f.n_out_of_order == f.n_bad_update == 0


def _cv2_pixels_and_jacobian(cam, m_C):
    """``(uv (k, 2), d uv / d m_C (k, 2, 3))`` from OpenCV (independent of fusion.camera): its
    Jacobian w.r.t. the translation is ``d uv / d X_Ci``, times ``R_Ci_C``."""
    U, _, Vt = np.linalg.svd(cam.R_Ci_C)
    R = U @ Vt  # exactly orthonormal: cv2.Rodrigues is lossless (the rig rounds to a few digits)
    rvec, _ = cv2.Rodrigues(R)
    uv, jac = cv2.projectPoints(m_C.reshape(-1, 1, 3), rvec, cam.t_Ci_C_m, cam.K, cam.dist)
    d_t = jac[:, 3:6].reshape(-1, 2, 3)
    return uv.reshape(-1, 2), d_t @ R, R


@pytest.mark.parametrize("F", (RIEKF, LIEKF, MEKF))
def test_kernel_pixel_rows_equal_the_spec_with_opencv_projection(F, rig_dist):
    """The kernel's pixel rows (``uv``, ``H``, depth) equal the filter's numpy specification
    ``_H_pixels`` applied to OpenCV's projection and Jacobian, with distortion, off the image
    centre too."""
    rng = np.random.default_rng(0)
    idx = [3, 0, 2]
    for cam in (0, 1):
        c = rig_dist.cameras[cam]
        U, _, Vt = np.linalg.svd(c.R_Ci_C)
        c = dataclasses.replace(c, R_Ci_C=U @ Vt)
        rig = dataclasses.replace(rig_dist, cameras=tuple(c if i == cam else o for i, o in enumerate(rig_dist.cameras)))
        f = F(rig, FilterParams.from_rig(rig, sigma_px=0.5))
        for _ in range(4):
            x = _state()
            x.p_C = x.p_C + rng.uniform(-0.2, 0.2, 3)
            f.initialize(0.0, x)
            uv, Hs, depth = f._pixel_model(cam, idx)
            R = so3.quat_to_rot(f.state.q_BC)
            m_B = f.markers_B_m[idx]
            r_C = m_B @ R.T
            uv_cv, J_cv, _ = _cv2_pixels_and_jacobian(c, r_C + f.state.p_C)
            np.testing.assert_allclose(uv, uv_cv, atol=1e-9)
            np.testing.assert_allclose(depth, camera.to_camera(c, r_C + f.state.p_C)[:, 2], rtol=1e-12)
            Hs_ref = f._H_pixels(J_cv, r_C, m_B, R)
            np.testing.assert_allclose(Hs, Hs_ref, rtol=1e-7, atol=1e-7 * np.abs(Hs_ref).max())


def test_allocating_pixel_model_with_the_riekf_spec_equals_the_riekf(rig_dist):
    """``_kernels.pixel_model(_kernels.RIEKF, ...)`` (the compiled body filter's entry point) gives
    the RIEKF's own pixel rows: ``RIEKF`` has the RIEKF's error frames."""
    from fusion._jit import kernels
    from fusion._layout import S_P_BODY, S_TH_RIGHT

    k = kernels()
    assert k.RIEKF[S_P_BODY] == RIEKF._spec[S_P_BODY] and k.RIEKF[S_TH_RIGHT] == RIEKF._spec[S_TH_RIGHT]
    f = RIEKF(rig_dist, FilterParams.from_rig(rig_dist, sigma_px=0.5))
    f.initialize(0.0, _state())
    idx = np.array([2, 0, 3], dtype=np.int64)
    for cam in (0, 1):
        uv, Hs, depth = k.pixel_model(k.RIEKF, f._buf, f._cams, cam, f.markers_B_m, idx)
        uv_f, Hs_f, depth_f = f._pixel_model(cam, idx)
        np.testing.assert_array_equal(uv, uv_f)
        np.testing.assert_array_equal(Hs, Hs_f)
        np.testing.assert_array_equal(depth, depth_f)


@pytest.mark.parametrize("F", FILTERS)
def test_kernel_covariance_views_equal_the_spec(F, thesis_rig):
    """``covariance_common`` / ``pose_covariance`` (kernels) equal ``T P T^T`` with the numpy
    ``_T_common``; ``initialize`` applies its inverse."""
    f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    rng = np.random.default_rng(8)
    L = rng.normal(0, 1, (15, 15))
    Pc = L @ L.T * 1e-4
    f.initialize(0.0, _state(), Pc)
    T = f._T_common(f.R_BC())
    np.testing.assert_allclose(T @ f.P @ T.T, Pc, atol=1e-15)
    np.testing.assert_allclose(f.covariance_common(), Pc, atol=1e-15)
    np.testing.assert_allclose(f.pose_covariance(), Pc[np.ix_(H_COLS, H_COLS)], atol=1e-15)


@pytest.mark.parametrize("F", (RIEKF, LIEKF, MEKF))
def test_reset_jacobian_against_finite_differences_and_the_kernel(F, thesis_rig):
    """The spec ``_reset_jacobian``: ``xi_after = boxminus(x, x_hat (+) dx) = J (xi - dx)`` to first
    order in ``xi - dx`` (finite differences); the kernel's reset of ``P`` equals ``J P J^T``."""
    f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    x_hat = _state()
    dx = np.r_[0.003, -0.002, 0.001, 0.02, 0.01, -0.03, 0.05, -0.08, 0.06, 0.01, 0.02, -0.01, 0.003, -0.002, 0.001]
    x_new = f.boxplus(x_hat, dx)
    J = f._reset_jacobian(dx)
    eps = 1e-6
    J_fd = np.empty((15, 15))
    for i in range(15):
        e = np.zeros(15)
        e[i] = eps
        J_fd[:, i] = (f.boxminus(f.boxplus(x_hat, dx + e), x_new) - f.boxminus(f.boxplus(x_hat, dx - e), x_new)) / (2 * eps)
    np.testing.assert_allclose(J, J_fd, atol=1e-7)
    # the kernel: P <- J P J^T (it needs the prior attitude for the rotated blocks)
    rng = np.random.default_rng(2)
    L = rng.normal(0, 1, (15, 15))
    P = L @ L.T
    Pk = P.copy()
    k = kernels()
    R9 = tuple(so3.quat_to_rot(x_hat.q_BC).ravel())
    k._reset(f._spec, Pk, dx, R9, np.zeros((3, 15)))
    np.testing.assert_allclose(Pk, J @ P @ J.T, rtol=1e-12, atol=1e-12)


def test_snapshot_restore_and_params_swap(filt):
    snap = filt.snapshot()
    x, P, t = filt.state, filt.P, filt.t_s
    filt.propagate(_imu(10.004))
    filt.correct(10.004, 0, filt.measure(x, 0) + 2.0, np.arange(4))
    assert filt.t_s != t
    filt.restore(snap)
    assert filt.t_s == t
    np.testing.assert_array_equal(filt.state.p_C, x.p_C)
    np.testing.assert_array_equal(filt.P, P)
    # replacing the parameters takes effect at the next step (process noise included)
    filt.params = filt.params.with_(xi_a=10 * filt.params.xi_a)
    filt.propagate(_imu(10.004))
    big = filt.P[3, 3]
    filt.restore(snap)
    filt.params = filt.params.with_(xi_a=filt.params.xi_a / 10)
    filt.propagate(_imu(10.004))
    assert big > filt.P[3, 3] + 50 * (filt.params.xi_a ** 2 * 0.004)
    with pytest.raises(TypeError):
        filt.params = {"sigma_px": 1.0}


def test_initial_covariance_validation(thesis_rig):
    f = RIEKF(thesis_rig)
    x = _state()
    P0 = np.diag(np.r_[np.full(9, 1e-4), np.zeros(6)])  # biases known exactly: semi-definite is fine
    f.initialize(0.0, x, P0)
    np.testing.assert_allclose(f.covariance_common(), P0, atol=1e-18)
    P0[0, 0] = -1e-4
    with pytest.raises(ValueError):
        f.initialize(0.0, x, P0)
    with pytest.raises(ValueError):
        f.initialize(0.0, x, np.eye(6))
