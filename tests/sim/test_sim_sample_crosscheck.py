"""Contract cross-check against the INDEPENDENT sample (``shared/samples/freehand-20s``).

The same checks run on the sample and on our simulator: if they pass on ours
but fail on the sample, we read a contract (frames, time, units, calibration
direction, bias sign, quaternion convention, camera model) differently from
the other simulator's author.

- Blobs: at each camera frame, project the rig's markers at the truth pose
  (interpolated at the frame time) with ``fusion.camera.project``; every blob
  must have a projected marker within ~1.5 px, and the residual RMS must be
  that of whole-pixel rounding plus 0.3 px noise: ``sqrt(2 (1/12 + 0.3^2))``.
- IMU: ``counts_to_physical`` of the counts against the specific force and
  rate computed from the truth alone (central differences of the truth
  velocity and quaternions, gravity subtracted, rotated to B, plus the truth
  biases): residual std = white-noise std (density * sqrt(rate)) and mean ~ 0.
"""
from __future__ import annotations

import numpy as np
import pytest

from fusion import camera, so3
from rig.imu import counts_to_physical
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame, ImuFrame
from sim.kinematics import quat_mul_batch, rotate_inv_batch
from sim.sensor_unit import SensorUnitSim
from sim.truth import Truth, read_truth_csv


def _blob_residuals(rig, frames, truth: Truth) -> np.ndarray:
    mB = rig.unit.markers_B_m
    res = []
    for f in frames:
        if not isinstance(f, CameraFrame) or not f.blobs:
            continue
        p, q = truth.interp(f.t_s)
        uv = camera.project(rig.cameras[f.camera], p[0] + mB @ so3.quat_to_rot(q[0]).T)
        res.append(np.linalg.norm(f.xy()[:, None] - uv[None], axis=2).min(axis=1))
    return np.concatenate(res)


def _imu_residuals(rig, frames, truth: Truth):
    imu = [f for f in frames if isinstance(f, ImuFrame)]
    t = np.array([f.t_s for f in imu])
    assert np.allclose(t, truth.t_s)  # one row of truth per IMU sample, same clock
    omega, a = counts_to_physical(rig.imu, np.array([f.gyro for f in imu]), np.array([f.accel for f in imu]))
    dt2 = (truth.t_s[2:] - truth.t_s[:-2])[:, None]
    acc_C = (truth.v_C[2:] - truth.v_C[:-2]) / dt2
    f_B = rotate_inv_batch(truth.q_BC[1:-1], acc_C - rig.gravity_C_m_s2) + truth.b_a[1:-1]
    dq = quat_mul_batch(truth.q_BC[:-2] * [1, -1, -1, -1], truth.q_BC[2:])
    w_B = np.array([so3.quat_log(x) for x in dq]) / dt2 + truth.b_w[1:-1]
    return a[1:-1] - f_B, omega[1:-1] - w_B


def _check(rig, data, truth, report=None):
    frames, st = decode_bytes(data)
    assert st.dropped_total == 0 and sum(st.seq_gaps.values()) == 0
    r = _blob_residuals(rig, frames, truth)
    rms_expected = np.sqrt(2 * (1 / 12 + 0.3 ** 2))  # 0.589 px
    ra, rw = _imu_residuals(rig, frames, truth)
    n = rig.imu.noise
    sa = n.accel_white_m_s2_rtHz * np.sqrt(rig.imu.rate_hz)
    sw = n.gyro_white_rad_s_rtHz * np.sqrt(rig.imu.rate_hz)
    if report is not None:
        report.update(blob_rms_px=float(np.sqrt(np.mean(r ** 2))), blob_max_px=float(r.max()), n_blobs=len(r),
                      accel_std=ra.std(axis=0), accel_mean=ra.mean(axis=0), gyro_std=rw.std(axis=0),
                      gyro_mean=rw.mean(axis=0), accel_std_expected=sa, gyro_std_expected=sw)
    assert r.max() < 1.75, r.max()  # 0.5 px rounding + 0.3 px noise tails; the sample: 1.52 px
    assert abs(np.sqrt(np.mean(r ** 2)) - rms_expected) < 0.05
    assert np.all(np.abs(ra.std(axis=0) / sa - 1) < 0.05), ra.std(axis=0)
    assert np.all(np.abs(rw.std(axis=0) / sw - 1) < 0.05), rw.std(axis=0)
    # mean ~ 0 within 4 standard errors (a flipped bias sign gives 2 |b|: 5-10 standard errors)
    assert np.all(np.abs(ra.mean(axis=0)) < 4 * sa / np.sqrt(len(ra))), ra.mean(axis=0)
    assert np.all(np.abs(rw.mean(axis=0)) < 4 * sw / np.sqrt(len(rw))), rw.mean(axis=0)


@pytest.fixture(scope="module")
def sample(shared_dir):
    d = shared_dir / "samples"
    return (d / "freehand-20s.bin").read_bytes(), read_truth_csv(d / "freehand-20s.truth.csv")


def test_independent_sample_agrees_with_our_contract_reading(thesis_rig, sample):
    data, truth = sample
    rep: dict = {}
    _check(thesis_rig, data, truth, rep)
    print("sample cross-check:", rep)


def test_our_simulator_passes_the_same_checks(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "freehand", 20).generate(20.0)
    _check(thesis_rig, data, truth)


def test_the_checks_can_fail(thesis_rig, sample):
    """The checks see a flipped bias sign and a wrong quaternion convention."""
    data, truth = sample
    flipped = Truth(t_s=truth.t_s, p_C=truth.p_C, q_BC=truth.q_BC, v_C=truth.v_C, b_a=-truth.b_a, b_w=-truth.b_w)
    with pytest.raises(AssertionError):
        _check(thesis_rig, data, flipped)
    inverse = Truth(t_s=truth.t_s, p_C=truth.p_C, q_BC=truth.q_BC * [1, -1, -1, -1], v_C=truth.v_C,
                    b_a=truth.b_a, b_w=truth.b_w)
    frames, _ = decode_bytes(data)
    assert _blob_residuals(thesis_rig, frames, inverse).max() > 20.0
