"""The simulator's variations (what another simulator may do differently under the same contracts),
each against first principles."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import kurtosis

from rig.imu import counts_to_physical
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame, ImuFrame
from sim.camera_model import CameraModel
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


def test_averaging_imu_reports_the_mean_over_the_sample_interval(thesis_rig):
    """``imu_sampling="average"``, no noise, no bias, unrounded counts: the gyro reports the mean
    rate over ``(t_{k-1}, t_k]``, i.e. ``Log(R_{k-1}^T R_k) / dt`` of the true attitudes (equal to
    second order in the rate change), not the rate at ``t_k``; the point IMU reports the latter."""
    opt = SimOptions.ideal(imu_sampling="average")
    _, tr = SensorUnitSim(thesis_rig, "freehand", 5, opt).generate(3.0)
    _, tp = SensorUnitSim(thesis_rig, "freehand", 5, SimOptions.ideal()).generate(3.0)
    w_avg = counts_to_physical(thesis_rig.imu, tr.gyro_counts, tr.accel_counts)[0]
    w_pt = counts_to_physical(thesis_rig.imu, tp.gyro_counts, tp.accel_counts)[0]
    np.testing.assert_allclose(tr.q_BC, tp.q_BC)  # same motion
    R = Rotation.from_quat(tp.q_BC[:, [1, 2, 3, 0]])
    dt = np.diff(tp.t_s)[:, None]
    w_mean = (R[:-1].inv() * R[1:]).as_rotvec() / dt  # mean body rate over each interval
    sel = slice(250, None)  # moving
    e_avg = np.abs(w_avg[1:][sel] - w_mean[sel]).max()
    e_pt = np.abs(w_pt[1:][sel] - w_mean[sel]).max()
    assert e_avg < 2e-4 * np.abs(w_mean[sel]).max()
    assert e_pt > 20 * e_avg  # the point sample is half an interval later
    # the specific force: the average of a linearly varying force is its midpoint value
    f_mid = 0.5 * (tp.f_B[1:] + tp.f_B[:-1])
    f_avg = counts_to_physical(thesis_rig.imu, tr.gyro_counts, tr.accel_counts)[1][1:]
    assert np.abs(f_avg[sel] - f_mid[sel]).max() < 0.02 * np.abs(tp.f_B[1:][sel] - tp.f_B[:-1][sel]).max() + 1e-3


@pytest.mark.parametrize("dist,excess_kurtosis", [("gauss", 0.0), ("laplace", 3.0), ("uniform", -1.2)])
def test_pixel_noise_distributions_have_the_stated_std(thesis_rig, dist, excess_kurtosis):
    cm = CameraModel(thesis_rig, SimOptions(pixel_noise_px=0.3, pixel_noise_dist=dist), np.random.default_rng(2))
    n = cm._pixel_noise((200_000,))
    assert abs(n.std() / 0.3 - 1.0) < 0.01
    assert abs(float(kurtosis(n)) - excess_kurtosis) < 0.15
    t3 = CameraModel(thesis_rig, SimOptions(pixel_noise_px=0.3, pixel_noise_dist="student3"), np.random.default_rng(2))
    assert abs(np.median(np.abs(t3._pixel_noise((200_000,)))) / 0.3 - 0.765 / np.sqrt(3)) < 0.02  # heavy tails


def _frames(rig, **opt):
    data, truth = SensorUnitSim(rig, "static", 1, SimOptions(**opt)).generate(1.0)
    frames, stats = decode_bytes(data)
    return frames, stats, truth


def test_camera_before_imu_phase_and_camera_drops(thesis_rig):
    frames, _, _ = _frames(thesis_rig, cam_before_imu=True)
    kinds = [(round(f.t_s, 6), type(f).__name__) for f in frames if isinstance(f, (ImuFrame, CameraFrame))]
    first_cam = next(i for i, k in enumerate(kinds) if k[1] == "CameraFrame")
    assert kinds[first_cam + 2] == (kinds[first_cam][0], "ImuFrame")  # both cameras, then that instant's IMU
    frames, _, _ = _frames(thesis_rig, cam_phase_s=0.0013)
    t_imu = np.array([f.t_s for f in frames if isinstance(f, ImuFrame)])
    t_cam = np.array([f.t_s for f in frames if isinstance(f, CameraFrame)])
    assert len(t_cam) == 100
    np.testing.assert_allclose((t_cam - t_imu[0]) % 0.02, 0.0013, atol=1e-9)
    frames, stats, _ = _frames(thesis_rig, cam_drop_prob=0.2)
    n_cam = sum(isinstance(f, CameraFrame) for f in frames)
    assert sum(isinstance(f, ImuFrame) for f in frames) == 250
    assert 60 < n_cam < 95 and stats.seq_gaps["camera"] > 0


def test_bias_walk_scale(thesis_rig):
    def walk_std(scale):
        _, tr = SensorUnitSim(thesis_rig, "static", 3, SimOptions(bias_walk_scale=scale)).generate(4.0)
        return np.diff(tr.b_w, axis=0).std()

    dens = thesis_rig.imu.noise.gyro_bias_walk_rad_s2_rtHz * np.sqrt(1.0 / thesis_rig.imu.rate_hz)
    assert abs(walk_std(1.0) / dens - 1.0) < 0.05
    assert abs(walk_std(10.0) / dens - 10.0) < 0.5


@pytest.mark.parametrize("kw", [dict(imu_sampling="mean"), dict(pixel_noise_dist="cauchy"), dict(cam_phase_s=-0.001),
                                dict(cam_drop_prob=1.5), dict(bias_walk_scale=-1.0)])
def test_bad_variation_options_are_refused(kw):
    with pytest.raises(ValueError):
        SimOptions(**kw)
