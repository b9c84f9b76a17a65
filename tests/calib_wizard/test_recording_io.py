"""Recording / stream -> arrays: raw IMU values, un-applying the rig, buffers, pairing, marker poses."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from calib_wizard import recording_io as rio
from fusion import so3
from fusion.optical import marker_to_body
from pipeline.inputs import to_inputs
from rig.imu import counts_to_physical
from rig.io import rig_to_dict
from sensor.decoder import decode_bytes
from sensor.frames import ImuFrame
from sensor.recording import write_recording
from sim.sensor_unit import SensorUnitSim


def _odd_imu(imu):
    rng = np.random.default_rng(0)
    A = np.eye(3) + rng.normal(0, 0.01, (3, 3))
    return replace(imu, accel_A=A, accel_bias_m_s2=rng.normal(0, 0.3, 3), gyro_bias_rad_s=rng.normal(0, 0.01, 3),
                   gyro_g_sensitivity_rad_s_per_m_s2=rng.normal(0, 1e-3, (3, 3)))


def test_uncalibrate_inverts_counts_to_physical(thesis_rig):
    imu = _odd_imu(thesis_rig.imu)
    rng = np.random.default_rng(1)
    gc, ac = rng.integers(-3000, 3000, (50, 3)), rng.integers(-3000, 3000, (50, 3))
    w, a = counts_to_physical(imu, gc, ac)
    w_raw, a_raw = rio.uncalibrate(imu, w, a)
    assert np.allclose(w_raw, gc * imu.gyro_lsb_rad_s, atol=1e-12) and np.allclose(a_raw, ac * imu.accel_lsb_m_s2, atol=1e-12)
    w2, a2 = rio.calibrated_imu(imu, w_raw, a_raw)
    assert np.allclose(w2, w, atol=1e-12) and np.allclose(a2, a, atol=1e-12)


def test_recording_to_arrays_frames_and_inputs_agree(thesis_rig, tmp_path):
    rig = replace(thesis_rig, imu=_odd_imu(thesis_rig.imu))
    sim = SensorUnitSim(thesis_rig, "freehand", 2)
    data, truth = sim.generate(2.0)
    p = tmp_path / "r.bin"
    write_recording(p, data, rig_doc=rig_to_dict(thesis_rig), source="simulator", extra=sim.meta())
    rec = rio.load_recording(p)
    assert rec.rig_source == "the recording's sidecar" and rec.rig.name == thesis_rig.name
    d = rec.data
    assert d.n_imu == len(truth) and np.allclose(d.t_imu_s, truth.t_s)
    # raw = lsb * the counts on the wire (the truth's counts before rounding, within half a count)
    assert np.abs(d.gyro_raw_rad_s / thesis_rig.imu.gyro_lsb_rad_s - truth.gyro_counts).max() <= 0.5 + 1e-9
    assert np.abs(d.accel_raw_m_s2 / thesis_rig.imu.accel_lsb_m_s2 - truth.accel_counts).max() <= 0.5 + 1e-9
    assert len(d.observations) == int(truth.cam_sent.sum()) and abs(d.duration_s - 2.0) < 0.01
    assert d.imu_gaps(250.0) == 0
    # a buffer fed calibrated inputs of ANY rig gives back the same raw values
    frames, _ = decode_bytes(data)
    buf = rio.SensorBuffer(rig)
    for x in to_inputs(frames, rig):
        buf.add(x)
    b = buf.data()
    assert np.allclose(b.gyro_raw_rad_s, d.gyro_raw_rad_s, atol=1e-12) and np.allclose(b.accel_raw_m_s2, d.accel_raw_m_s2)
    assert len(b.observations) == len(d.observations)
    # a gap: drop 10 IMU frames
    imu_idx = [i for i, f in enumerate(frames) if isinstance(f, ImuFrame)]
    drop = set(imu_idx[100:110])
    keep = [f for i, f in enumerate(frames) if i not in drop]
    assert rio.sensor_data(keep, rig).imu_gaps(250.0) == 10


def test_concat_shifts_recordings_apart_and_pairs_views(thesis_rig):
    data, _ = SensorUnitSim(thesis_rig, "calibration_target", 1).generate(12.0)
    d = rio.sensor_data(decode_bytes(data)[0], thesis_rig)
    both = rio.SensorData.concat([d, d])
    r = d.t_range()
    assert both.n_imu == 2 * d.n_imu and both.t_imu_s[d.n_imu] >= r[1] + 100.0 - 1e-9
    assert np.all(np.diff(both.t_imu_s) > 0)
    v0, v1 = rio.still_views(both.observations, 0, 4), rio.still_views(both.observations, 1, 4)
    pairs = rio.stereo_pairs(v0, v1)
    assert len(v0) == 2 * len(rio.still_views(d.observations, 0, 4)) and pairs
    for a, b in pairs:  # same instant, never across recordings
        assert abs(a.t_start_s - b.t_start_s) < 0.2


def test_marker_poses_match_the_truth_and_body_to_marker_inverts(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "freehand", 3).generate(1.0)
    d = rio.sensor_data(decode_bytes(data)[0], thesis_rig)
    t, r, q = rio.marker_poses(thesis_rig, d.observations)
    assert len(t) >= 45
    u = thesis_rig.unit
    p_true, q_true = truth.interp(t)
    R = so3.quat_to_rot_batch(q_true)
    r_true = p_true + R @ u.d_B_m  # marker origin: p + R_BC d_B
    assert np.abs(r - r_true).max() < 3e-3
    ang = [np.degrees(so3.angle_between(qa, so3.quat_mul(qb, u.q_MB_wxyz))) for qa, qb in zip(q, q_true)]
    assert np.max(ang) < 1.5
    # body_to_marker is the inverse of the optical tracker's marker_to_body
    R_MC = so3.quat_to_rot_batch(q)
    pb, Rb = zip(*[marker_to_body(u, Rm, rm) for Rm, rm in zip(R_MC, r)])
    rb, qb = rio.body_to_marker(thesis_rig, np.array(pb), np.array([so3.rot_to_quat(x) for x in Rb]))
    assert np.allclose(rb, r, atol=1e-12)
    assert max(so3.angle_between(a, b) for a, b in zip(qb, q)) < 1e-9
