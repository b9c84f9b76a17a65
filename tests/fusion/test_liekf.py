"""LIEKF: left invariance (thesis 4.29, with the camera frame rotated along), convergence,
and the independent sample."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _fusion_sample import SAMPLE, TRUTH, read_inputs, read_truth, run_on_sample
from _fusion_traj import Trajectory, offset_state, run, simulate

from fusion import so3
from fusion.liekf import LIEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample, NavState


def _rotated_world(rig, R0):
    """The same physical setup described in a camera frame rotated by R0: x_C' = R0 x_C."""
    cams = tuple(dataclasses.replace(c, R_Ci_C=c.R_Ci_C @ R0.T) for c in rig.cameras)
    return dataclasses.replace(rig, cameras=cams, gravity_C_m_s2=R0 @ rig.gravity_C_m_s2)


def test_left_invariance_with_rotated_camera_frame(thesis_rig):
    """phi^L_q0: p -> R0 p, v -> R0 v, q -> q0 q, camera axes and gravity rotated along; biases,
    inputs and markers unchanged. With fixed cameras this is not a symmetry of one rig (the
    cameras would have to turn with it), but it is one of the model family: the LIEKF (errors in
    B) gives identical P and transformed estimates; the RIEKF (errors in C) does not keep P."""
    rng = np.random.default_rng(12)
    data = simulate(thesis_rig, Trajectory.random(rng), 1.0, imu_noise=True, sigma_px=0.5, rng=rng)
    q0 = so3.quat_normalize(np.array([0.8, 0.2, -0.4, 0.4]))
    R0 = so3.quat_to_rot(q0)
    rig_b = _rotated_world(thesis_rig, R0)
    params = FilterParams.from_rig(thesis_rig, sigma_px=0.5)
    xa = offset_state(data.truth[0])
    xb = NavState(R0 @ xa.p_C, R0 @ xa.v_C, so3.quat_mul(q0, xa.q_BC), xa.a_b_B_m_s2, xa.w_b_B_rad_s)
    L = rng.normal(0, 1, (15, 15)) * 0.01
    P0_f = L @ L.T + np.diag(np.repeat(np.square([0.01, 0.1, 0.05, 0.05, 0.01]), 3))
    out = {}
    for F in (LIEKF, RIEKF):
        fa, fb = F(thesis_rig, params), F(rig_b, params)
        for f, x in ((fa, xa), (fb, xb)):
            T = f._T_common(so3.quat_to_rot(x.q_BC))
            f.initialize(data.t_imu[0], x, T @ P0_f @ T.T)
        for ev in data.events:
            if isinstance(ev, ImuSample):
                fa.propagate(ev)
                fb.propagate(ev)
            else:
                fa.correct(*ev[1:])
                fb.correct(*ev[1:])
        out[F] = (fa, fb)
    fa, fb = out[LIEKF]
    a, b = fa.state, fb.state
    np.testing.assert_allclose(b.p_C, R0 @ a.p_C, atol=1e-10)
    np.testing.assert_allclose(b.v_C, R0 @ a.v_C, atol=1e-9)
    np.testing.assert_allclose(so3.quat_to_rot(b.q_BC), R0 @ so3.quat_to_rot(a.q_BC), atol=1e-10)
    np.testing.assert_allclose(b.w_b_B_rad_s, a.w_b_B_rad_s, atol=1e-10)
    d = np.sqrt(np.diag(fa.P))
    np.testing.assert_allclose(fb.P / np.outer(d, d), fa.P / np.outer(d, d), atol=1e-7)
    ra, rb = out[RIEKF]
    d = np.sqrt(np.diag(ra.P))
    assert np.abs((rb.P - ra.P) / np.outer(d, d)).max() > 1e-2  # C-frame errors rotate with C


def test_converges_from_offset_on_noise_free_data(thesis_rig):
    rng = np.random.default_rng(4)
    data = simulate(thesis_rig, Trajectory.random(rng), 8.0)
    f = LIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    f.initialize(data.t_imu[0], offset_state(data.truth[0]))
    run(f, data)
    x, s = data.truth[-1], f.state
    assert np.linalg.norm(s.p_C - x.p_C) < 5e-5
    assert np.degrees(so3.angle_between(s.q_BC, x.q_BC)) < 0.005
    assert np.linalg.norm(s.w_b_B_rad_s - x.w_b_B_rad_s) < 1e-4
    assert np.linalg.norm(s.a_b_B_m_s2 - x.a_b_B_m_s2) < 0.2 * np.linalg.norm(x.a_b_B_m_s2)


@pytest.fixture(scope="module")
def sample(shared_dir, thesis_rig):
    return read_inputs(shared_dir / SAMPLE, thesis_rig), read_truth(shared_dir / TRUTH)


def test_sample_recording(sample, thesis_rig):
    r = run_on_sample(LIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5)), *sample)
    print("LIEKF sigma_px=0.5:", r)
    assert r["pos_rmse_mm"] < 0.6 and r["att_rmse_deg"] < 0.15
    assert 0.55 < r["nis_per_dof"] < 0.9
