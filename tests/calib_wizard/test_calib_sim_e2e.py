"""End to end: the calibration algorithms on the simulator's wire output (``sim/`` scenarios).

The simulator (another engineer's, :mod:`sim.sensor_unit`) produces protocol-v1
bytes; we decode them (:func:`sensor.decoder.decode_bytes`) and calibrate from
the frames alone, then compare with the simulator's rig and truth (in-run
biases, held poses). The bounds are what these scenarios can give (their
lengths and poses are the simulator's); the product targets are checked on the
longer synthetic sessions of the other test files.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

sim_su = pytest.importorskip("sim.sensor_unit")
from calib_wizard.algorithms import CalibrationError  # noqa: E402
from calib_wizard.algorithms import accel, gravity, gyro  # noqa: E402
from calib_wizard.algorithms import camera as cc  # noqa: E402
from calib_wizard.algorithms import marker_body as mb  # noqa: E402
from calib_wizard.algorithms import static_detect as sd  # noqa: E402
from calib_wizard.algorithms import stereo as st  # noqa: E402
from fusion import so3  # noqa: E402
from rig.io import load_target, rig_with  # noqa: E402
from sensor.decoder import decode_bytes  # noqa: E402
from sensor.frames import CameraFrame, ImuFrame  # noqa: E402


def _run(rig, scenario, seconds, seed=3):
    data, truth = sim_su.SensorUnitSim(rig, scenario, seed=seed).generate(seconds)
    frames, _ = decode_bytes(data)
    imf = [f for f in frames if isinstance(f, ImuFrame)]
    t = np.array([f.t_s for f in imf])
    g = np.array([f.gyro for f in imf]) * rig.imu.gyro_lsb_rad_s  # raw rad/s
    a = np.array([f.accel for f in imf]) * rig.imu.accel_lsb_m_s2  # raw m/s^2
    return t, g, a, [f for f in frames if isinstance(f, CameraFrame)], truth


def _marker_poses(rig, cam_frames, windows=None, every=1):
    """Marker-frame poses ``(t, r_C, q_MC)`` from the optical tracker run with an identity
    marker-body transform (so that its 'body' pose is the marker frame)."""
    optical = pytest.importorskip("fusion.optical")
    from fusion.types import CameraObservation

    unit = rig.unit
    rig_M = rig_with(rig, sensor_units=(replace(unit, q_MB_wxyz=np.array([1.0, 0, 0, 0]), d_B_m=np.zeros(3)),))
    tracker = optical.OpticalTracker(rig_M, use_prior=False)
    groups = optical.group_exposures([CameraObservation(f.t_s, f.camera, f.xy()) for f in cam_frames])
    if windows is not None:
        groups = [gr for gr in groups if any(s <= gr[0].t_s <= e for s, e in windows)]
    poses = [tracker.process(gr) for gr in groups[::every]]
    poses = [p for p in poses if p.ok]
    return (np.array([p.t_s for p in poses]), np.array([p.p_C for p in poses]),
            np.array([p.q_BC for p in poses]))


def test_static_orientations_gyro_marker_body_rotation_gravity(thesis_rig):
    rig, imu = thesis_rig, thesis_rig.imu
    t, g, a, cf, truth = _run(rig, "static_orientations", 150.0)
    iv = sd.detect_static_intervals(g, a, imu.rate_hz, imu.noise, t_s=t, gyro_lsb_rad_s=imu.gyro_lsb_rad_s,
                                    accel_lsb_m_s2=imu.accel_lsb_m_s2)
    rate = np.linalg.norm(truth.omega_B, axis=1)
    assert len(iv) >= 15
    for s in iv:  # every interval lies in a truth hold (but for the slowest 0.5 deg/s of a move's tail)
        assert rate[s.start:s.end].max() < 0.01
        assert (rate[s.start:s.end] < 1e-9).mean() > 0.85
    # gyro: bias = rig bias + the simulator's in-run bias; the rig's G is zero
    b_a = np.array([truth.b_a[s.start:s.end].mean(axis=0) for s in iv])
    f = np.array([imu.accel_A @ s.accel_mean_m_s2 for s in iv]) + imu.accel_bias_m_s2 - b_a
    cal = gyro.calibrate_gyro(np.array([s.gyro_mean_rad_s for s in iv]), f,
                              gyro_sem_rad_s=np.array([s.gyro_sem_rad_s for s in iv]))
    b_true = imu.gyro_bias_rad_s + truth.b_w[iv[0].start:iv[-1].end].mean(axis=0)
    assert np.all(np.abs(cal.bias_rad_s - b_true) < 4 * cal.std_bias_rad_s + 5e-5)
    assert cal.std_bias_rad_s.max() < 3e-4  # 16 x 3 s of rest: ~2e-4 (the 2e-4 target needs minutes)
    assert np.abs(cal.G_rad_s_per_m_s2).max() < 5 * cal.std_G.max()
    # marker-body rotation and gravity from the optical tracker's marker poses (no filter)
    tp, rp, qp = _marker_poses(rig, cf, [(s.t_start_s, s.t_end_s) for s in iv], every=10)
    q_MC = []
    for s in iv:
        Q = qp[(tp >= s.t_start_s) & (tp <= s.t_end_s)]
        Q = Q * np.sign(Q @ Q[0])[:, None]
        q_MC.append(np.linalg.eigh(Q.T @ Q)[1][:, -1])  # mean rotation (chordal)
    rot = mb.rotation_from_static_poses(np.array(q_MC), f)
    assert np.degrees(so3.angle_between(rot.q_MB_wxyz, rig.unit.q_MB_wxyz)) < 0.3
    q_BC = np.array([so3.quat_mul(q, so3.quat_conj(rot.q_MB_wxyz)) for q in q_MC])
    grav = gravity.estimate_gravity(q_BC, f, g_C_initial=rig.gravity_C_m_s2)
    assert grav.angle_from_initial_deg < 0.1 and grav.n_rejected == 0
    assert np.degrees(np.arccos(rot.g_C_m_s2 @ rig.gravity_C_m_s2 / np.linalg.norm(rot.g_C_m_s2) / 9.81)) < 0.1


def test_tumbling_accelerometer(thesis_rig):
    rig, imu = thesis_rig, thesis_rig.imu
    t, g, a, cf, truth = _run(rig, "tumbling", 180.0)
    prior = a @ imu.accel_A.T + imu.accel_bias_m_s2  # the rig's current calibration sharpens the norm test
    mask = sd.quasi_static_mask(prior, imu.rate_hz, imu.noise)
    assert mask.mean() > 0.9  # slow turning about the IMU is quasi-static
    cal = accel.calibrate_accelerometer(sd.block_means(a, mask, 25))
    dA, db = accel.compare_calibrations(cal.A, cal.bias_m_s2, imu.accel_A, imu.accel_bias_m_s2 - truth.b_a.mean(axis=0))
    assert dA < 2e-3
    # the in-run bias walks by ~5 mm/s^2 over 3 min (rig density), on top of the noise (std ~4 mm/s^2)
    assert db < 0.02


def test_calibration_target_intrinsics_and_stereo(thesis_rig):
    rig = thesis_rig
    t, g, a, cf, truth = _run(rig, "calibration_target", 90.0)
    target = load_target(None)
    still = []
    for c in range(2):
        fr = [f for f in cf if f.camera == c]
        still.append(cc.average_still_views([f.t_s for f in fr], [f.xy() for f in fr]))
        assert len(still[c]) >= 30
    for c, cam in enumerate(rig.cameras):
        res = cc.calibrate_intrinsics(still[c], target, (cam.width, cam.height), cam.K,
                                      cc.CameraFlags(no_distortion=True), camera_index=c, min_views=10)
        assert not res.rejected  # the simulator's target faces +z: found by the vote
        dK = res.K - cam.K
        assert abs(dK[0, 0]) < 4 * res.std_fx_px and abs(dK[0, 0]) / cam.K[0, 0] < 0.01
        assert abs(dK[0, 2]) < 4 * res.std_cx_px and abs(dK[1, 2]) < 4 * res.std_cy_px
    pairs = [(v0, v1) for v0 in still[0] for v1 in still[1]
             if min(v0.t_end_s, v1.t_end_s) - max(v0.t_start_s, v1.t_start_s) > 0.3]
    s = st.calibrate_stereo([p[0] for p in pairs], [p[1] for p in pairs], target, rig.cameras[0], rig.cameras[1])
    c1 = rig.cameras[1]
    assert np.degrees(np.linalg.norm(so3.log(np.linalg.solve(c1.R_Ci_C, s.R_Ci_C)))) < 0.1
    assert np.linalg.norm(s.t_Ci_C_m - c1.t_Ci_C_m) < 1e-3


def test_freehand_scenario_is_too_gentle_for_the_lever_arm(thesis_rig):
    """The simulator's free-hand motion (+-15-20 deg) does not excite the marker-body translation
    to a millimetre: refused with what to do, not a wrong number."""
    rig, imu = thesis_rig, thesis_rig.imu
    t, g, a, cf, truth = _run(rig, "freehand", 10.0)
    tp, rp, qp = _marker_poses(rig, cf, every=1)
    w = g - imu.gyro_bias_rad_s - truth.b_w
    f = a @ imu.accel_A.T + imu.accel_bias_m_s2 - truth.b_a
    with pytest.raises(CalibrationError, match="does not determine the marker-body .*rotate the unit"):
        mb.marker_body_batch(tp, rp, qp, t, w, f)
