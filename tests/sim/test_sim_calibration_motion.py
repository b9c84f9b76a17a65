"""The ``calibration_motion`` scenario: brisk rotation about all axes, exact derivatives, markers in view."""
from __future__ import annotations

import numpy as np

from fusion import camera, so3
from sim.trajectories import NOMINAL_P_C_M, NOMINAL_Q_BC, SCENARIOS, make_scenario

from _sim_helpers import omega_from_quats

H = 1e-5


def test_registered_and_drawn_from_the_seed(thesis_rig):
    assert "calibration_motion" in SCENARIOS
    a = make_scenario("calibration_motion", thesis_rig, np.random.default_rng(1))(np.array([7.0]))
    b = make_scenario("calibration_motion", thesis_rig, np.random.default_rng(2))(np.array([7.0]))
    assert not np.allclose(a.q_BC, b.q_BC)


def test_derivatives_against_finite_differences(thesis_rig):
    traj = make_scenario("calibration_motion", thesis_rig, np.random.default_rng(4))
    t = np.arange(0.0, 62.0, 0.011) + 0.0003
    k, kp, km = traj(t), traj(t + H), traj(t - H)
    assert np.abs((kp.p_C - km.p_C) / (2 * H) - k.v_C).max() < 1e-7
    assert np.abs((kp.v_C - km.v_C) / (2 * H) - k.a_C).max() < 1e-5
    assert np.abs(omega_from_quats(km.q_BC, kp.q_BC, 2 * H) - k.omega_B).max() < 1e-6
    assert np.allclose(np.linalg.norm(k.q_BC, axis=1), 1.0)


def test_brisk_about_all_axes_from_rest(thesis_rig):
    for seed in range(3):
        traj = make_scenario("calibration_motion", thesis_rig, np.random.default_rng(seed))
        k = traj(np.arange(0.0, 60.0, 0.004))
        rest = traj(np.arange(0.0, 1.0, 0.01))  # 1 s at rest at the nominal pose first
        assert np.allclose(rest.omega_B, 0.0) and np.allclose(rest.v_C, 0.0)
        assert np.allclose(rest.p_C, NOMINAL_P_C_M) and np.allclose(np.abs(rest.q_BC @ NOMINAL_Q_BC), 1.0)
        ang = np.degrees([so3.angle_between(q, NOMINAL_Q_BC) for q in k.q_BC[::25]])
        assert 28.0 < ang.max() < 45.0
        rate = np.linalg.norm(k.omega_B, axis=1)
        assert 2.8 < rate.max() < 4.5
        ev = np.linalg.eigvalsh(np.cov(k.omega_B[750:].T))  # after the 1 s rest and the 2 s ramp
        assert ev.min() > 0.3  # (rad/s)^2: every rotation axis is excited, not one combination only
        assert np.ptp(k.p_C, axis=0).max() < 0.08  # a few cm of hand motion


def test_every_marker_in_both_images(thesis_rig):
    for seed in range(3):
        k = make_scenario("calibration_motion", thesis_rig, np.random.default_rng(seed))(np.arange(0.0, 90.0, 0.01))
        R = so3.quat_to_rot_batch(k.q_BC)
        m_C = (k.p_C[:, None, :] + np.einsum("nij,mj->nmi", R, thesis_rig.unit.markers_B_m)).reshape(-1, 3)
        for cam in thesis_rig.cameras:
            assert np.all(camera.to_camera(cam, m_C)[:, 2] > 0.5)
            assert np.all(camera.in_image(cam, camera.project(cam, m_C), margin_px=20.0)), cam.name


def test_simulated_unit_is_tracked_optically(thesis_rig):
    """Through the simulator's wire output: every exposure shows all markers in both cameras."""
    from sensor.decoder import decode_bytes
    from sensor.frames import CameraFrame
    from sim.sensor_unit import SensorUnitSim

    data, truth = SensorUnitSim(thesis_rig, "calibration_motion", 1).generate(6.0)
    cams = [f for f in decode_bytes(data)[0] if isinstance(f, CameraFrame)]
    assert len(cams) == 600 and all(len(f.blobs) == 4 for f in cams)
