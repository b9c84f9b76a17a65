"""Marker-body rotation (thesis 4.4.2 and filter-free), translation (5.4.4.2) and the batch fit.

Truth: the thesis rig's ``q_MB`` (5.7 deg) and ``d_B``. Static orientations: the
filter's steady state is generated from its two defining conditions (optics fit
the markers with the filter's ``q_MB``; the velocity is stationary), not from
the estimator's formula. Free-hand motion: analytic multi-sine pose, exact
angular rate and specific force, IMU noise at the rig's densities and counts
quantisation, optical marker-frame poses with 0.5 mm / 8 mrad noise at 50 Hz (what
``fusion.optical.OpticalTracker`` achieves on the simulator).
"""
from __future__ import annotations

import numpy as np
import pytest
from calib_synth import G_C, check_result, freehand, imu_counts, optical_marker_poses, random_rotations

from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms import marker_body as mb
from fusion import so3
from rig.imu import counts_to_physical


def _deg(q1, q2):
    return np.degrees(so3.angle_between(np.asarray(q1), np.asarray(q2)))


def _static_orientations(rng, n, R_MB, R_MB_filter, sigma=0.012):
    """Per orientation: calibrated accel mean ``a_m``, and the bias a converged filter using
    ``R_MB_filter`` settles on: ``R^_BC = R_MC R^_MB^T``, ``R^_BC (a_m - b^) + g = 0``."""
    R_BC = random_rotations(n, rng)
    a_m = np.array([-R.T @ G_C for R in R_BC]) + rng.normal(0, sigma, (n, 3))
    R_MC = R_BC @ R_MB
    R_hat = R_MC @ R_MB_filter.T
    b_hat = a_m + np.einsum("nji,j->ni", R_hat, G_C) + rng.normal(0, 0.005, (n, 3))
    q_MC = np.array([so3.rot_to_quat(R) for R in R_MC])
    return a_m, b_hat, q_MC


def test_rotation_from_bias_estimates(thesis_rig):
    su = thesis_rig.unit
    rng = np.random.default_rng(0)
    a_m, b_hat, _ = _static_orientations(rng, 7, su.R_MB, np.eye(3))  # thesis: 7 orientations, R_MB = I
    res = mb.rotation_from_bias_estimates(a_m, b_hat, [1.0, 0, 0, 0])
    assert _deg(res.q_MB_wxyz, su.q_MB_wxyz) < 0.3  # target
    assert abs(res.correction_deg - _deg(su.q_MB_wxyz, [1, 0, 0, 0])) < 0.3
    assert list(check_result(res, "marker_body")) == ["sensor_units[0].q_MB_wxyz"]
    # thesis 4.85 (linearised) agrees to second order in the 5.7 deg error
    lin = mb.rotation_from_bias_estimates(a_m, b_hat, [1.0, 0, 0, 0], linearized=True)
    assert _deg(lin.q_MB_wxyz, res.q_MB_wxyz) < 0.6
    # starting from the result leaves nothing to correct
    a2, b2, _ = _static_orientations(np.random.default_rng(1), 7, su.R_MB, so3.quat_to_rot(res.q_MB_wxyz))
    again = mb.rotation_from_bias_estimates(a2, b2, res.q_MB_wxyz)
    assert again.correction_deg < 0.3
    # with a bias left in the measurements (not calibrated) it is accounted for
    bt = np.array([0.03, 0.6, 0.07])
    res_b = mb.rotation_from_bias_estimates(a_m + bt, b_hat + bt, [1.0, 0, 0, 0], ba_true_B_m_s2=bt)
    assert _deg(res_b.q_MB_wxyz, res.q_MB_wxyz) < 1e-6


def test_rotation_from_bias_estimates_refuses_one_orientation(thesis_rig):
    su = thesis_rig.unit
    rng = np.random.default_rng(2)
    a_m, b_hat, _ = _static_orientations(rng, 1, su.R_MB, np.eye(3))
    a_m = np.vstack([a_m] * 5) + rng.normal(0, 0.01, (5, 3))  # the same orientation five times
    with pytest.raises(CalibrationError, match="orientations too similar"):
        mb.rotation_from_bias_estimates(a_m, np.vstack([b_hat] * 5), [1.0, 0, 0, 0])


def test_rotation_and_gravity_from_static_poses(thesis_rig):
    su = thesis_rig.unit
    rng = np.random.default_rng(3)
    g_true = so3.exp(np.radians([2.0, 0.0, -1.0])) @ G_C
    R_BC = random_rotations(8, rng)
    f = np.array([-R.T @ g_true for R in R_BC]) + rng.normal(0, 0.012, (8, 3))
    q_MC = np.array([so3.rot_to_quat(R @ su.R_MB) for R in R_BC])
    res = mb.rotation_from_static_poses(q_MC, f)
    assert _deg(res.q_MB_wxyz, su.q_MB_wxyz) < 0.3
    ang = np.degrees(np.arccos(res.g_C_m_s2 @ g_true / np.linalg.norm(res.g_C_m_s2) / 9.81))
    assert ang < 0.3 and res.std_deg < 0.3
    assert list(res.gravity_fields()) == ["gravity_C_m_s2"]
    # turning only about the vertical never changes gravity in the body: refused
    R_v = [so3.exp(np.array([0.0, th, 0.0])) @ R_BC[0] for th in np.linspace(0, 2.5, 6)]
    fv = np.array([-R.T @ g_true for R in R_v]) + rng.normal(0, 0.012, (6, 3))
    qv = np.array([so3.rot_to_quat(R @ su.R_MB) for R in R_v])
    with pytest.raises(CalibrationError, match="two different axes|too similar"):
        mb.rotation_from_static_poses(qv, fv)
    with pytest.raises(CalibrationError, match="too few"):
        mb.rotation_from_static_poses(q_MC[:2], f[:2])


@pytest.fixture(scope="module")
def motion(thesis_rig):
    """60 s of brisk free-hand motion (about +-35 deg, 3-4 rad/s peaks)."""
    su, imu = thesis_rig.unit, thesis_rig.imu
    rng = np.random.default_rng(4)
    ti, om, f, tc, p, Rc = freehand(rng, 60.0)
    gc, ac = imu_counts(imu, om, f, rng)
    w_m, a_m = counts_to_physical(imu, gc, ac)
    r, q = optical_marker_poses(p, Rc, su.R_MB, su.d_B_m, rng)
    return tc, r, q, ti, w_m, a_m


def test_translation_from_motion(thesis_rig, motion):
    su = thesis_rig.unit
    res = mb.translation_from_motion(*motion, su.q_MB_wxyz)
    assert np.linalg.norm(res.d_B_m - su.d_B_m) < 1e-3  # target
    assert np.all(np.abs(res.d_B_m - su.d_B_m) < 4 * res.std_d_m)
    assert np.linalg.norm(res.g_C_m_s2 - G_C) < 0.02  # gravity estimated along
    assert list(check_result(res, "marker_body")) == ["sensor_units[0].d_B_m"]
    # known gravity gives the same answer
    res_g = mb.translation_from_motion(*motion, su.q_MB_wxyz, g_C_m_s2=G_C, estimate_gravity=False)
    assert np.linalg.norm(res_g.d_B_m - su.d_B_m) < 1e-3


def test_translation_refuses_motion_without_rotation(thesis_rig):
    su, imu = thesis_rig.unit, thesis_rig.imu
    rng = np.random.default_rng(5)
    ti, om, f, tc, p, Rc = freehand(rng, 20.0, rot_amp=0.0)
    gc, ac = imu_counts(imu, om, f, rng)
    w_m, a_m = counts_to_physical(imu, gc, ac)
    r, q = optical_marker_poses(p, Rc, su.R_MB, su.d_B_m, rng)
    with pytest.raises(CalibrationError, match="does not determine the marker-body translation"):
        mb.translation_from_motion(tc, r, q, ti, w_m, a_m, su.q_MB_wxyz)
    with pytest.raises(CalibrationError, match="one axis only"):
        mb.marker_body_batch(tc, r, q, ti, w_m, a_m)


def test_batch_whole_transform_and_comparison_with_thesis_methods(thesis_rig, motion):
    su = thesis_rig.unit
    bat = mb.marker_body_batch(*motion)  # from scratch: no initial q_MB, d_B or gravity
    assert _deg(bat.q_MB_wxyz, su.q_MB_wxyz) < 0.3
    assert np.linalg.norm(bat.d_B_m - su.d_B_m) < 1e-3
    assert bat.std_rot_deg < 0.3 and bat.std_d_m.max() < 1e-3
    assert set(check_result(bat, "marker_body")) == {"sensor_units[0].q_MB_wxyz", "sensor_units[0].d_B_m"}
    # thesis route: (a) rotation from filter biases over 7 static orientations, then (b) translation
    a_m, b_hat, _ = _static_orientations(np.random.default_rng(6), 7, su.R_MB, np.eye(3))
    rot = mb.rotation_from_bias_estimates(a_m, b_hat, [1.0, 0, 0, 0])
    tr = mb.translation_from_motion(*motion, rot.q_MB_wxyz)
    assert _deg(rot.q_MB_wxyz, su.q_MB_wxyz) < 0.3
    assert np.linalg.norm(tr.d_B_m - su.d_B_m) < 1e-3
    # the two routes agree
    assert _deg(bat.q_MB_wxyz, rot.q_MB_wxyz) < 0.3
    assert np.linalg.norm(tr.d_B_m - bat.d_B_m) < 1e-3
