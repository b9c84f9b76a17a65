"""The camera time offset as a static error state (``FilterParams.estimate_time_offset``).

First principles: the pixel Jacobian w.r.t. the offset ``td`` against finite differences of
re-projecting the state propagated to shifted times (the model: a frame corrected at ``t`` shows
the pose at ``t - td``); no information while there is no motion (the variance stays at the prior
plus the walk, the estimate does not move); convergence on frames with a known latency; the fail-safe bound; the indirect filter's
refusal; one state per camera when the rig's offsets differ; the motion test. The tracker-level
checks (a replay at rest keeps the prior) are in tests/fusion/test_tracker_time_offset.py.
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


def _reprojected(f, cam, dt):
    """Blobs of the filter's state propagated ``dt`` further with its held IMU sample (a copy)."""
    snap = f.snapshot()
    f.propagate_to(f.t_s + dt)
    uv = f.measure(f.state, cam)
    f.restore(snap)
    return uv


@pytest.mark.parametrize("F", FILTERS)
def test_jacobian_of_the_time_offset_by_finite_differences(F, thesis_rig):
    """``d uv / d td`` against re-projecting the propagated state at shifted times: a frame showing
    the pose ``td`` earlier moves its blobs by ``-td d uv/dt``, so the column is minus the time
    derivative of the re-projected state (Richardson extrapolation of two forward differences,
    second order). With a noiseless gyro and a known velocity the column is unscaled (the scaling
    ``k`` is tested below)."""
    f, _, _ = _moving_filter(F, thesis_rig, xi_w=0.0, xi_a=0.0, sigma_v0_m_s=1e-6, sigma_theta0_rad=1e-6,
                             sigma_ba0_m_s2=1e-6)
    idx = np.arange(len(f.markers_B_m))
    worst = 0.0
    for cam in range(len(f.cameras)):
        _, H, _ = f._pixel_model(cam, idx)
        assert H.shape[2] == 7
        eps = 1e-4
        u0 = f.measure(f.state, cam)
        d1 = (_reprojected(f, cam, eps) - u0) / eps
        d2 = (_reprojected(f, cam, 2 * eps) - u0) / (2 * eps)
        dudt = 2 * d1 - d2
        assert np.abs(dudt).max() > 20.0  # px/s: the markers move in the image
        worst = max(worst, np.abs(H[:, :, 6] + dudt).max() / np.abs(dudt).max())
    assert worst < 1e-5, worst
    # the prediction itself is the state's (the tracker moves the frame, not the model)
    f.set_time_offset(0.004)
    uv4, _, _ = f._pixel_model(0, idx)
    np.testing.assert_allclose(uv4, f.measure(f.state, 0), rtol=0, atol=1e-9)
    assert f.exposure_time(2.0, 1) == pytest.approx(2.0 - 0.004)
    # predict_markers puts the column at error index 15
    _, Hfull, _ = f.predict_markers(0)
    _, H, _ = f._pixel_model(0, idx)
    np.testing.assert_allclose(Hfull[:, :, 15], H[:, :, 6], rtol=1e-12)


@pytest.mark.parametrize("F", FILTERS)
def test_no_information_without_motion(F, thesis_rig):
    """While the frames cannot show the offset (``set_time_offset_observable(False)``: the tracker's
    motion test, below) its column is zero: after 10 s of frames its variance is the prior plus the
    walk and the estimate has not moved."""
    rig = thesis_rig
    traj = Trajectory.random(np.random.default_rng(8), scale=0.0, tremor=False)
    rng = np.random.default_rng(9)
    data = simulate(rig, traj, 10.0, rng=rng, imu_noise=True, sigma_px=0.4)
    pr = _params(rig)
    f = F(rig, pr)
    f.initialize(data.t_imu[0], data.truth[0])
    f.set_time_offset_observable(False)
    sd0 = f.time_offset_std_s[0]
    assert sd0 == pytest.approx(pr.time_offset_prior_std_s)
    for ev in data.events:
        if isinstance(ev, ImuSample):
            f.propagate(ev)
        else:
            _, t, c, uv, idx = ev
            f.correct(t, c, uv, idx)
            assert np.all(f._pixel_model(c, idx)[1][:, :, 6] == 0.0)
    T = data.t_imu[-1] - data.t_imu[0]
    expected = np.sqrt(sd0 ** 2 + pr.time_offset_walk_s_rtHz ** 2 * T)
    assert f.n_correct > 900
    assert f.time_offset_std_s[0] == pytest.approx(expected, rel=1e-6)
    assert f.time_offset_s[0] == 0.0


def test_motion_test(thesis_rig):
    """:func:`fusion.time_offset.motion_significant` on samples at rest (white noise of the rig's
    densities), turning, shaking, and translating at a steady speed."""
    from fusion.time_offset import motion_significant

    rng = np.random.default_rng(4)
    pr = FilterParams.from_rig(thesis_rig)
    sw, sa = pr.xi_w * np.sqrt(250.0), pr.xi_a * np.sqrt(250.0)
    g, z3 = np.array([0.0, 9.81, 0.0]), np.zeros(3)
    still = [motion_significant(rng.normal(0, sw, (50, 3)), g + rng.normal(0, sa, (50, 3)), z3, 1e-8, z3 + 1e-4, 1e-6,
                                sw, sa) for _ in range(200)]
    assert sum(still) <= 2  # far out in the noise: almost never motion at rest
    turn = rng.normal(0, sw, (50, 3)) + [0.05, 0.0, 0.0]
    assert motion_significant(turn, g + rng.normal(0, sa, (50, 3)), z3, 1e-8, z3, 1e-6, sw, sa)
    shake = g + rng.normal(0, sa, (50, 3)) + np.outer(np.sin(np.arange(50) * 0.7), [2.0, 0.0, 0.0])
    assert motion_significant(rng.normal(0, sw, (50, 3)), shake, z3, 1e-8, z3, 1e-6, sw, sa)
    assert motion_significant(rng.normal(0, sw, (50, 3)), g + rng.normal(0, sa, (50, 3)), z3, 1e-8,
                              np.array([0.03, 0.0, 0.0]), 1e-6, sw, sa)
    # an uncertain bias is no turn
    assert not motion_significant(turn, g + rng.normal(0, sa, (50, 3)), z3, 0.05 ** 2 * 3, z3, 1e-6, sw, sa)


def run_at_exposures(f, data):
    """Feed ``data``, each frame corrected at :meth:`exposure_time` (its stamp minus the current
    estimate), before the IMU sample that passes that time: what the tracker does (where a frame that
    arrives after that sample goes through the roll-back)."""
    frames = sorted((e for e in data.events if not isinstance(e, ImuSample)), key=lambda e: e[1])
    k = 0
    shift = (None, 0.0)  # the frames of one trigger move by the same estimate (the tracker's rule)
    for imu in (e for e in data.events if isinstance(e, ImuSample)):
        while k < len(frames):
            _, t, c, uv, idx = frames[k]
            if shift[0] != t:
                shift = (t, t - f.exposure_time(t, c))
            if t - shift[1] > imu.t_s:
                break
            f.correct(t - shift[1], c, uv, idx)
            k += 1
        f.propagate(imu)
    assert f.n_late == 0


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
    run_at_exposures(f, data)
    td, sd = f.time_offset_s[0], f.time_offset_std_s[0]
    assert sd < 5e-4
    assert abs(td - td_true) < 4 * sd, (td, sd)
    assert f.n_time_offset_clipped == 0


def test_bounded_and_counted(thesis_rig):
    f, x0, _ = _moving_filter(RIEKF, thesis_rig, sigma_v0_m_s=1e-4, sigma_p0_m=1e-7, sigma_theta0_rad=1e-7)
    f.max_time_offset_s = 0.001
    idx = np.arange(len(f.markers_B_m))
    # blobs of the state 4 ms earlier: the offset wants 4 ms, beyond the bound
    uv0, uv1 = f.measure(x0, 0), f.measure(x0, 1)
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
