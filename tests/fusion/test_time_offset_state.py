"""The camera time offset as a static error state (``FilterParams.estimate_time_offset``).

First principles: the pixel Jacobian w.r.t. the offset ``td`` against central differences of the
kernel's own prediction, and the prediction against re-projecting the state propagated by the
IMU from ``t - td`` to ``t`` (the model: a frame at ``t`` shows the pose at ``t - td``); the
unobservable case (no motion: the variance stays at the prior plus the walk, the estimate does not
move); convergence on frames with a known latency; the fail-safe bound; the indirect filter's
refusal; one state per camera when the rig's offsets differ.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _fusion_traj import Trajectory, simulate

from fusion.indirect import IndirectRIEKF
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample

FILTERS = (RIEKF, LIEKF, MEKF)


def _params(rig, **kw):
    return FilterParams.from_rig(rig, sigma_px=0.5, estimate_time_offset=True, **kw)


def _moving_filter(F, rig, t=1.3, dt_imu=0.004, **kw):
    """A filter at the true state of a random trajectory at ``t - dt_imu``, propagated with exact
    IMU samples to ``t``; returns it, the state it started from and the trajectory."""
    traj = Trajectory.random(np.random.default_rng(5))
    bw, ba = np.array([0.004, -0.003, 0.002]), np.array([0.02, -0.01, 0.03])
    f = F(rig, _params(rig, **kw))
    t0 = t - dt_imu
    x0 = traj.nav(t0, ba, bw)
    f.initialize(t0, x0)
    g = rig.gravity_C_m_s2
    for s in (t0, t):
        f.propagate(ImuSample(s, traj.omega_B(s) + bw, traj.specific_force_B(s, g) + ba))
    return f, x0, traj


@pytest.mark.parametrize("F", FILTERS)
def test_jacobian_of_the_time_offset_by_finite_differences(F, thesis_rig):
    # no noise in the image velocity (a noiseless gyro, a known velocity): the column is unscaled
    # (the scaling k is tested below)
    f, _, _ = _moving_filter(F, thesis_rig, xi_w=0.0, xi_a=0.0, sigma_v0_m_s=1e-6, sigma_theta0_rad=1e-6, sigma_ba0_m_s2=1e-6)
    idx = np.arange(len(f.markers_B_m))
    worst = 0.0
    for td in (0.0, 0.003, -0.006):
        f.set_time_offset(td)
        for cam in range(len(f.cameras)):
            _, H, _ = f._pixel_model(cam, idx)
            assert H.shape[2] == 7
            eps = 1e-6
            f.set_time_offset(td + eps)
            up, _, _ = f._pixel_model(cam, idx)
            f.set_time_offset(td - eps)
            um, _, _ = f._pixel_model(cam, idx)
            f.set_time_offset(td)
            fd = (up - um) / (2 * eps)
            assert np.abs(fd).max() > 20.0  # px/s: the markers move in the image
            err = np.abs(H[:, :, 6] - fd).max() / np.abs(fd).max()
            worst = max(worst, err)
    assert worst < 1e-6, worst
    # predict_markers puts the column at error index 15
    uv, Hfull, _ = f.predict_markers(0)
    _, H, _ = f._pixel_model(0, idx)
    np.testing.assert_allclose(Hfull[:, :, 15], H[:, :, 6], rtol=1e-12)


@pytest.mark.parametrize("F", FILTERS)
def test_prediction_is_the_state_propagated_from_the_shifted_time(F, thesis_rig):
    """At ``t`` with ``td`` = one IMU interval the predicted blobs are those of the state ``td``
    earlier, propagated by the IMU from there: the model's error is second order (the acceleration
    over ``td``): a few percent of the image motion at 4 ms, a quarter of that at 2 ms."""
    errs = []
    for dt in (0.004, 0.002):
        f, x0, _ = _moving_filter(F, thesis_rig, dt_imu=dt)
        idx = np.arange(len(f.markers_B_m))
        worst = 0.0
        for cam in range(len(f.cameras)):
            uv_then = f.measure(x0, cam)
            f.set_time_offset(0.0)
            uv_now, _, _ = f._pixel_model(cam, idx)
            f.set_time_offset(dt)
            uv_model, _, _ = f._pixel_model(cam, idx)
            shift = np.abs(uv_now - uv_then).max()
            err = np.abs(uv_model - uv_then).max()
            assert shift > 0.15, shift  # px: the motion over td is visible
            assert err < 0.05 * shift, (err, shift)
            worst = max(worst, err)
        errs.append(worst)
    assert errs[1] < 0.35 * errs[0], errs  # second order in td


@pytest.mark.parametrize("F", FILTERS)
def test_not_observable_at_rest(F, thesis_rig):
    """No motion: the offset's variance stays at the prior plus the walk, and it does not drift."""
    rig = thesis_rig
    traj = Trajectory.random(np.random.default_rng(8), scale=0.0, tremor=False)
    rng = np.random.default_rng(9)
    data = simulate(rig, traj, 10.0, rng=rng, imu_noise=True, sigma_px=0.4)
    pr = _params(rig)
    f = F(rig, pr)
    f.initialize(data.t_imu[0], data.truth[0])
    sd0 = f.time_offset_std_s[0]
    assert sd0 == pytest.approx(pr.time_offset_prior_std_s)
    for ev in data.events:
        if isinstance(ev, ImuSample):
            f.propagate(ev)
        else:
            _, t, c, uv, idx = ev
            f.correct(t, c, uv, idx)
    T = data.t_imu[-1] - data.t_imu[0]
    expected = np.sqrt(sd0 ** 2 + pr.time_offset_walk_s_rtHz ** 2 * T)
    assert f.n_correct > 900
    assert f.time_offset_std_s[0] == pytest.approx(expected, rel=0.02)
    assert abs(f.time_offset_s[0]) < 0.05 * sd0


def test_image_velocity_noise_scales_the_column(thesis_rig):
    """The column is scaled by ``k = sqrt(1 - noise / |mdot|^2)`` (the unbiased information):
    with the gyro's noise and the default velocity uncertainty (0.1 m/s) the noise exceeds the
    motion and the column is zero; with a known velocity it is within 1 % of the noiseless one."""
    idx = np.arange(4)
    f0, _, _ = _moving_filter(RIEKF, thesis_rig, xi_w=0.0, xi_a=0.0, sigma_v0_m_s=1e-6, sigma_theta0_rad=1e-6, sigma_ba0_m_s2=1e-6)
    f1, _, _ = _moving_filter(RIEKF, thesis_rig, xi_a=0.0, sigma_v0_m_s=1e-6, sigma_theta0_rad=1e-6, sigma_ba0_m_s2=1e-6)
    f2, _, _ = _moving_filter(RIEKF, thesis_rig)
    H0, H1, H2 = (f._pixel_model(0, idx)[1][:, :, 6] for f in (f0, f1, f2))
    assert np.all(H2 == 0.0)
    k = np.abs(H1).max() / np.abs(H0).max()
    assert 0.99 < k < 1.0


def _latent(data, td):
    """The simulated frames stamped ``td`` after the instant they show (a camera latency)."""
    ev = [e if isinstance(e, ImuSample) else (e[0], e[1] + td, *e[2:]) for e in data.events]
    return dataclasses.replace(data, events=ev)


@pytest.mark.parametrize("F", FILTERS)
def test_converges_to_a_known_latency(F, thesis_rig):
    rig = thesis_rig
    rng = np.random.default_rng(12)
    td_true = 0.003
    data = _latent(simulate(rig, Trajectory.random(rng), 6.0, rng=rng, imu_noise=True, sigma_px=0.4), td_true)
    f = F(rig, _params(rig))
    f.initialize(data.t_imu[0], data.truth[0])
    for ev in data.events:
        if isinstance(ev, ImuSample):
            f.propagate(ev)
        else:
            _, t, c, uv, idx = ev
            f.correct(t, c, uv, idx)
    td, sd = f.time_offset_s[0], f.time_offset_std_s[0]
    assert sd < 5e-4
    assert abs(td - td_true) < 4 * sd, (td, sd)
    assert f.n_time_offset_clipped == 0


def test_bounded_and_counted(thesis_rig):
    f, _, _ = _moving_filter(RIEKF, thesis_rig, sigma_v0_m_s=1e-4, sigma_p0_m=1e-7, sigma_theta0_rad=1e-7)
    f.max_time_offset_s = 0.001
    idx = np.arange(len(f.markers_B_m))
    # blobs of a state 4 ms earlier: the offset wants 4 ms, beyond the bound
    f.set_time_offset(0.004)
    uv0, _, _ = f._pixel_model(0, idx)
    uv1, _, _ = f._pixel_model(1, idx)
    f.set_time_offset(0.0, 0.01)
    f.correct_frame(f.t_s, [(0, uv0, idx), (1, uv1, idx)])
    assert f.time_offset_s[0] == pytest.approx(0.001)
    assert f.n_time_offset_clipped == 1


def test_per_camera_when_the_rig_offsets_differ_and_indirect_refused(thesis_rig):
    cams = tuple(dataclasses.replace(c, time_offset_s=0.004 * i) for i, c in enumerate(thesis_rig.cameras))
    rig = dataclasses.replace(thesis_rig, cameras=cams)
    f = MEKF(rig, _params(rig))
    assert f.n_time_offsets == len(cams) and f.P.shape == (15 + len(cams),) * 2
    assert RIEKF(thesis_rig, _params(thesis_rig)).n_time_offsets == 1
    assert RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig)).n_time_offsets == 0
    with pytest.raises(ValueError, match="not available for the riekf-indirect"):
        IndirectRIEKF(thesis_rig, _params(thesis_rig))
    f2, _, _ = _moving_filter(LIEKF, rig, sigma_v0_m_s=1e-3)
    idx = np.arange(len(f2.markers_B_m))
    f2.set_time_offset([0.0, 0.002])
    _, H0, _ = f2._pixel_model(0, idx)
    _, H1, _ = f2._pixel_model(1, idx)
    assert np.all(H0[:, :, 7] == 0) and np.abs(H0[:, :, 6]).max() > 0  # camera 0: its own column
    assert np.all(H1[:, :, 6] == 0) and np.abs(H1[:, :, 7]).max() > 0
