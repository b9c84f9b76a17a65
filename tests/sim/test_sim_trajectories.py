"""Analytic trajectories against finite differences, and the scenarios against their specs."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import camera, so3
from sim import kinematics as kn
from sim.trajectories import RAIL_DIR_C, SCENARIOS, Schedule, make_scenario, orientation_set

from _sim_helpers import omega_from_quats

H = 1e-5  # FD step, s


def _fd_errors(traj, t):
    k, kp, km = traj(t), traj(t + H), traj(t - H)
    e_v = np.abs((kp.p_C - km.p_C) / (2 * H) - k.v_C).max()
    e_a = np.abs((kp.v_C - km.v_C) / (2 * H) - k.a_C).max()
    e_w = np.abs(omega_from_quats(km.q_BC, kp.q_BC, 2 * H) - k.omega_B).max()
    h2 = 2e-4  # a = d2p/dt2 directly (second difference; truncation h^2/12 p^(4) < 1e-4 m/s^2 here)
    e_a2 = np.abs((traj(t + h2).p_C - 2 * k.p_C + traj(t - h2).p_C) / h2 ** 2 - k.a_C).max()
    assert e_a2 < 1e-3, e_a2
    return e_v, e_a, e_w, k


def test_batch_helpers_match_so3():
    rng = np.random.default_rng(1)
    phi = np.vstack([rng.normal(0, 1.2, (20, 3)), rng.normal(0, 1e-7, (3, 3)), np.zeros((1, 3))])
    qb = kn.quat_exp_batch(phi)
    for ph, q in zip(phi, qb):
        assert np.allclose(q, so3.quat_exp(ph), atol=1e-12)
    a, b = rng.normal(size=(5, 4)), rng.normal(size=(5, 4))
    ab = kn.quat_mul_batch(a, b)
    assert np.allclose(ab, [so3.quat_mul(x, y) for x, y in zip(a, b)])
    v = rng.normal(size=(5, 3))
    qn = a / np.linalg.norm(a, axis=1, keepdims=True)
    assert np.allclose(kn.rotate_batch(qn, v), [so3.quat_to_rot(q) @ x for q, x in zip(qn, v)])
    assert np.allclose(kn.rotate_inv_batch(qn, v), [so3.quat_to_rot(q).T @ x for q, x in zip(qn, v)])


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 0.5, 2.0, 3.0])
def test_right_jacobian_against_finite_differences(scale):
    """Exp(phi)^-1 Exp(phi + h v) = Exp(h J_r(phi) v) + O(h^2)."""
    rng = np.random.default_rng(2)
    phi = rng.normal(size=(10, 3))
    phi *= scale / np.linalg.norm(phi, axis=1, keepdims=True)
    v = rng.normal(size=(10, 3))
    h = 1e-6
    num = omega_from_quats(kn.quat_exp_batch(phi - h * v), kn.quat_exp_batch(phi + h * v), 2 * h)
    assert np.allclose(kn.right_jacobian_apply(phi, v), num, atol=1e-7)


def test_profiles_against_finite_differences():
    x = np.linspace(-0.2, 1.2, 301)
    s, ds, dds = kn.smoothstep5(x)
    h = 1e-6
    assert np.allclose(ds, (kn.smoothstep5(x + h)[0] - kn.smoothstep5(x - h)[0]) / (2 * h), atol=1e-6)
    assert np.allclose(dds, (kn.smoothstep5(x + h)[1] - kn.smoothstep5(x - h)[1]) / (2 * h), atol=1e-5)
    assert np.allclose(s, (kn.smoothstep5_integral(x + h) - kn.smoothstep5_integral(x - h)) / (2 * h), atol=1e-6)
    t = np.linspace(0, 2, 401)
    p, v, a = kn.accel_bumps(t, np.array([0.1, 0.7]), np.array([0.2, 0.3]), np.array([3.0, -2.0]))
    pp, vp, _ = kn.accel_bumps(t + h, np.array([0.1, 0.7]), np.array([0.2, 0.3]), np.array([3.0, -2.0]))
    pm, vm, _ = kn.accel_bumps(t - h, np.array([0.1, 0.7]), np.array([0.2, 0.3]), np.array([3.0, -2.0]))
    assert np.allclose(v, (pp - pm) / (2 * h), atol=1e-7)
    assert np.allclose(a, (vp - vm) / (2 * h), atol=1e-5)
    assert np.isclose(v[-1], 3.0 * 0.1 - 2.0 * 0.15)  # each bump adds A T / 2


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_derivatives_are_exact(name, thesis_rig):
    traj = make_scenario(name, thesis_rig, np.random.default_rng(5))
    t = np.arange(0.0, 70.0, 0.013) + 0.0007
    e_v, e_a, e_w, k = _fd_errors(traj, t)
    scale_a = max(1.0, np.abs(k.a_C).max())
    assert e_v < 1e-7 and e_a < 1e-6 * scale_a and e_w < 1e-7, (e_v, e_a, e_w)
    assert np.allclose(np.linalg.norm(k.q_BC, axis=1), 1.0)


UNIT_SCENARIOS = [n for n in SCENARIOS if n != "calibration_target"]  # the target: test_sim_target.py


@pytest.mark.parametrize("name", UNIT_SCENARIOS)
def test_every_marker_in_both_images(name, thesis_rig):
    """Markers are points: visible = in front of and inside the image of every camera."""
    traj = make_scenario(name, thesis_rig, np.random.default_rng(6))
    k = traj(np.arange(0.0, 90.0, 0.02))
    R = so3.quat_to_rot_batch(k.q_BC)
    m_C = (k.p_C[:, None, :] + np.einsum("nij,mj->nmi", R, thesis_rig.unit.markers_B_m)).reshape(-1, 3)
    for cam in thesis_rig.cameras:
        assert np.all(camera.to_camera(cam, m_C)[:, 2] > 0.5)
        assert np.all(camera.in_image(cam, camera.project(cam, m_C), margin_px=20.0)), cam.name


def test_slow_linear_matches_thesis_5_2_2(thesis_rig):
    k = make_scenario("slow_linear", thesis_rig, None)(np.arange(0.0, 6.0, 0.001))
    s = (k.p_C - k.p_C[0]) @ RAIL_DIR_C
    assert np.allclose(k.p_C - k.p_C[0], s[:, None] * RAIL_DIR_C, atol=1e-12)  # along one line
    assert np.isclose(s.min(), 0.0, atol=1e-12) and np.isclose(s.max(), 0.10, atol=1e-6)
    assert np.isclose(np.abs(k.a_C).max() / RAIL_DIR_C.max(), 4.0, rtol=1e-3)
    assert np.isclose(np.linalg.norm(k.v_C, axis=1).max(), 0.30, rtol=1e-3)
    assert np.all(np.abs(np.diff(np.linalg.norm(k.a_C, axis=1))) < 0.2)  # continuous acceleration
    assert np.allclose(k.omega_B, 0.0)


def test_fast_oscillation_matches_thesis_5_2_3(thesis_rig):
    k = make_scenario("fast_oscillation", thesis_rig, None)(np.arange(2.0, 6.0, 0.0005))
    s = (k.p_C - k.p_C[0]) @ RAIL_DIR_C
    assert np.isclose(np.ptp(s), 0.01, rtol=1e-3)
    assert np.isclose(np.linalg.norm(k.a_C, axis=1).max(), 10.0, rtol=1e-3)
    f = np.fft.rfftfreq(len(s), 0.0005)[np.argmax(np.abs(np.fft.rfft(s - s.mean())))]
    assert 6.5 < f < 7.7


def test_freehand_is_a_few_cm_and_degrees(thesis_rig):
    traj = make_scenario("freehand", thesis_rig, np.random.default_rng(0))
    k = traj(np.arange(0.0, 120.0, 0.004))
    assert 0.02 < np.ptp(k.p_C, axis=0).max() < 0.10
    ang = np.rad2deg([so3.angle_between(q, traj._q_ref) for q in k.q_BC[::10]])
    assert 10.0 < ang.max() < 25.0
    # the tremor: power in 8-12 Hz of the acceleration
    a = k.a_C[:, 0] - k.a_C[:, 0].mean()
    spec = np.abs(np.fft.rfft(a)) ** 2
    f = np.fft.rfftfreq(len(a), 0.004)
    assert spec[(f > 8) & (f < 12)].sum() > 0.5 * spec.sum()
    other = make_scenario("freehand", thesis_rig, np.random.default_rng(1))(np.array([3.0]))
    assert not np.allclose(other.p_C, traj(np.array([3.0])).p_C)  # drawn from the seed


def test_static_orientations_hold_and_spread_gravity(thesis_rig):
    traj = make_scenario("static_orientations", thesis_rig, None)
    k = traj(np.arange(0.0, 200.0, 0.01))
    still = np.linalg.norm(k.omega_B, axis=1) == 0.0
    assert still.mean() > 0.3
    g_B = np.einsum("nji,j->ni", so3.quat_to_rot_batch(k.q_BC[still]), thesis_rig.gravity_C_m_s2) / 9.81
    for axis in np.vstack([np.eye(3), -np.eye(3)]):  # gravity visits all six body half-axes
        assert (g_B @ axis).max() > 0.9, axis
    held = {tuple(np.round(q, 6)) for q in k.q_BC[still]}
    assert len(held) >= len(orientation_set()) - 1
    assert np.linalg.norm(k.omega_B, axis=1).max() < 0.85


def test_tumbling_covers_the_sphere(thesis_rig):
    k = make_scenario("tumbling", thesis_rig, None)(np.arange(0.0, 120.0, 0.02))
    g_B = np.einsum("nji,j->ni", so3.quat_to_rot_batch(k.q_BC), thesis_rig.gravity_C_m_s2) / 9.81
    dirs = np.random.default_rng(0).normal(size=(300, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    nearest = np.rad2deg(np.arccos(np.clip((dirs @ g_B.T).max(axis=1), -1, 1)))
    assert nearest.max() < 25.0
    assert np.linalg.norm(k.omega_B, axis=1).max() < 1.0  # slow


def test_schedule_switch_is_smooth(thesis_rig):
    rng = np.random.default_rng(3)
    sch = Schedule(make_scenario("freehand", thesis_rig, rng))
    t_new = sch.switch(4.0, make_scenario("tumbling", thesis_rig, rng))
    t_new2 = sch.switch(15.0, make_scenario("fast_oscillation", thesis_rig, rng))
    assert sch.name == "fast_oscillation" and 4.0 < t_new < 15.0 < t_new2
    t = np.arange(0.0, 30.0, 0.0031)
    e_v, e_a, e_w, k = _fd_errors(sch, t)
    assert e_v < 1e-7 and e_a < 1e-5 and e_w < 1e-7, (e_v, e_a, e_w)
    # continuity of everything (incl. acceleration) across each switch instant
    for ts in (4.0, t_new, 15.0, t_new2):
        a, b = sch(np.array([ts - 1e-7])), sch(np.array([ts + 1e-7]))
        for f in ("p_C", "v_C", "a_C", "q_BC", "omega_B"):
            assert np.allclose(getattr(a, f), getattr(b, f), atol=2e-5), (ts, f)
    # after the transition, the new scenario runs on its own (shifted) clock
    late = sch(np.array([t_new2 + 5.0]))
    ref = make_scenario("fast_oscillation", thesis_rig, None)
    taus = np.arange(0.0, 10.0, 1e-4)
    d = np.linalg.norm(ref(taus).p_C - late.p_C, axis=1).min()
    assert d < 1e-4
