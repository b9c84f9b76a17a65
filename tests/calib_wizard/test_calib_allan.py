"""Allan-deviation noise identification against synthetic white noise + bias random walk."""
from __future__ import annotations

import numpy as np
import pytest
from calib_synth import check_result

from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms.allan import allan_noise
from rig.model import ImuNoise


def _recording(noise: ImuNoise, fs: float, seconds: float, seed: int):
    """Static rate data: white noise of density N (sigma_d = N sqrt(fs)) plus a bias random walk
    of density K (increments K sqrt(dt)), thesis 2.2.5 eq. 2.14/2.15."""
    rng = np.random.default_rng(seed)
    n = int(fs * seconds)
    dt = 1.0 / fs

    def sensor(N, K, offset):
        white = rng.normal(0.0, N * np.sqrt(fs), (n, 3))
        walk = np.cumsum(rng.normal(0.0, K * np.sqrt(dt), (n, 3)), axis=0)
        return offset + white + walk

    g = sensor(noise.gyro_white_rad_s_rtHz, noise.gyro_bias_walk_rad_s2_rtHz, np.array([0.01, 0, -0.02]))
    a = sensor(noise.accel_white_m_s2_rtHz, noise.accel_bias_walk_m_s3_rtHz, np.array([0.0, -9.81, 0.1]))
    return g, a


def test_white_noise_from_a_short_recording_and_bias_walk_refused(thesis_rig):
    noise, fs = thesis_rig.imu.noise, thesis_rig.imu.rate_hz
    g, a = _recording(noise, fs, 120.0, 0)
    cal = allan_noise(g, a, fs, prior=noise)
    assert cal.gyro.white == pytest.approx(noise.gyro_white_rad_s_rtHz, rel=0.03)
    assert cal.accel.white == pytest.approx(noise.accel_white_m_s2_rtHz, rel=0.03)
    # 2 minutes cannot show a bias walk whose crossover is ~2 minutes: white noise only, and why
    assert not cal.bias_walk_determined
    f = check_result(cal, "noise")
    assert set(f) == {"imu.noise.accel_white_m_s2_rtHz", "imu.noise.gyro_white_rad_s_rtHz"}
    need = cal.quality()["required_duration_s"]
    assert 1500 < need < 6000  # 20 x sqrt(3) N / K ~ 45 min for the thesis IMU
    assert "record at least" in cal.accel.note
    # the curve is returned for plots and follows the -1/2 law at short tau
    t, ad = cal.gyro.tau_s, cal.gyro.adev
    assert ad.shape == (3, len(t))
    k = np.argmin(np.abs(t - 1.0))
    assert ad[:, k].mean() * np.sqrt(t[k]) == pytest.approx(noise.gyro_white_rad_s_rtHz, rel=0.1)


def test_bias_walk_recovered_when_long_enough(thesis_rig):
    """Bias walk 10x the thesis IMU's (crossover ~13 s) so that 8 minutes are 'long enough'."""
    n0, fs = thesis_rig.imu.noise, thesis_rig.imu.rate_hz
    noise = ImuNoise(n0.accel_white_m_s2_rtHz, 10 * n0.accel_bias_walk_m_s3_rtHz,
                     n0.gyro_white_rad_s_rtHz, 10 * n0.gyro_bias_walk_rad_s2_rtHz)
    g, a = _recording(noise, fs, 480.0, 1)
    cal = allan_noise(g, a, fs, prior=noise)
    assert cal.bias_walk_determined
    assert cal.gyro.white == pytest.approx(noise.gyro_white_rad_s_rtHz, rel=0.03)
    assert cal.accel.white == pytest.approx(noise.accel_white_m_s2_rtHz, rel=0.03)
    assert cal.gyro.bias_walk == pytest.approx(noise.gyro_bias_walk_rad_s2_rtHz, rel=0.35)
    assert cal.accel.bias_walk == pytest.approx(noise.accel_bias_walk_m_s3_rtHz, rel=0.35)
    assert len(check_result(cal, "noise")) == 4
    # with white noise only the fitted walk is not 'determined'
    g0, a0 = _recording(ImuNoise(noise.accel_white_m_s2_rtHz, 0.0, noise.gyro_white_rad_s_rtHz, 0.0), fs, 480.0, 2)
    assert not allan_noise(g0, a0, fs).bias_walk_determined


def test_too_short_recording_refused(thesis_rig):
    g, a = _recording(thesis_rig.imu.noise, 250.0, 5.0, 3)
    with pytest.raises(CalibrationError, match="too short"):
        allan_noise(g, a, 250.0)
