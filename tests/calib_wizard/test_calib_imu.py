"""Static detection, accelerometer (Dorveaux), gyro bias / g-sensitivity, gravity: synthetic truth."""
from __future__ import annotations

import numpy as np
import pytest
from calib_synth import G_C, check_result, imu_with, random_rotations, static_orientations

from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms import accel, gravity, gyro
from calib_wizard.algorithms import static_detect as sd
from calib_wizard.algorithms._common import polar
from fusion import so3

G_TRUE = np.array([[1.0, 2.0, -1.0], [0.5, -1.0, 2.0], [-2.0, 1.0, 0.5]]) * 2e-5  # ~0.04 deg/s/g
BG_TRUE = np.array([0.01, -0.02, 0.005])


@pytest.fixture(scope="module")
def imu(thesis_rig):
    return imu_with(thesis_rig.imu, gyro_bias_rad_s=BG_TRUE, gyro_g_sensitivity_rad_s_per_m_s2=G_TRUE)


def _detect(imu, g, a, **kw):
    return sd.detect_static_intervals(g, a, imu.rate_hz, imu.noise, gyro_lsb_rad_s=imu.gyro_lsb_rad_s,
                                      accel_lsb_m_s2=imu.accel_lsb_m_s2, **kw)


@pytest.fixture(scope="module")
def session(imu):
    """30 orientations x 20 s (10 min at rest: what the bias target needs with this IMU's noise)."""
    rng = np.random.default_rng(7)
    R = random_rotations(30, rng)
    g, a, holds = static_orientations(imu, R, 20.0, rng)
    return R, g, a, holds


def test_static_intervals_match_the_holds(imu, session):
    R, g, a, holds = session
    iv = _detect(imu, g, a)
    assert len(iv) == len(holds)
    for s, (h0, h1) in zip(iv, holds):
        assert h0 <= s.start and s.end <= h1  # never includes motion
        assert s.n > 0.9 * (h1 - h0)  # and keeps most of the hold
        # standard error agrees with the white-noise density
        sem_expected = imu.noise.accel_white_m_s2_rtHz * np.sqrt(imu.rate_hz / s.n)
        assert np.allclose(s.accel_sem_m_s2, sem_expected, rtol=0.15)


def test_slow_rotation_is_not_static(imu):
    """A steady 1 deg/s turn hides from the variance test; the drift test catches it."""
    rng = np.random.default_rng(1)
    fs, n = imu.rate_hz, int(8 * imu.rate_hz)
    rate = np.radians(1.0)
    t = np.arange(n) / fs
    R = np.array([so3.exp(np.array([rate * ti, 0.0, 0.0])) for ti in t])
    from calib_synth import imu_counts
    f = -np.einsum("nji,j->ni", R, G_C)
    gc, ac = imu_counts(imu, np.tile([rate, 0, 0], (n, 1)), f, rng)
    g, a = gc * imu.gyro_lsb_rad_s, ac * imu.accel_lsb_m_s2
    assert _detect(imu, g, a) == []
    with pytest.raises(CalibrationError, match="motion during a static step"):
        sd.check_static_step(g, a, fs, imu.noise)
    # the same recording without the turn is accepted
    gc, ac = imu_counts(imu, np.zeros((n, 3)), np.tile(f[0], (n, 1)), rng)
    step = sd.check_static_step(gc * imu.gyro_lsb_rad_s, ac * imu.accel_lsb_m_s2, fs, imu.noise)
    assert step.n == n


def test_bump_during_static_step_is_refused(imu):
    rng = np.random.default_rng(2)
    n = int(5 * imu.rate_hz)
    from calib_synth import imu_counts
    f = np.tile(-G_C, (n, 1))
    f[600:640] += np.array([0.0, 0.0, 1.5])  # a 0.16 s knock of 1.5 m/s^2
    gc, ac = imu_counts(imu, np.zeros((n, 3)), f, rng)
    with pytest.raises(CalibrationError, match="accelerometer variance"):
        sd.check_static_step(gc * imu.gyro_lsb_rad_s, ac * imu.accel_lsb_m_s2, imu.rate_hz, imu.noise)


def test_quasi_static_mask_excludes_accelerations(imu):
    rng = np.random.default_rng(3)
    n = 2000
    from calib_synth import imu_counts
    f = np.tile(-G_C, (n, 1))
    f[1000:1100, 1] += 2.0 * np.sin(np.linspace(0, np.pi, 100))
    _, ac = imu_counts(imu, np.zeros((n, 3)), f, rng)
    m = sd.quasi_static_mask(ac * imu.accel_lsb_m_s2, imu.rate_hz, imu.noise)
    assert not m[1030:1070].any()
    assert m[:900].mean() > 0.95 and m[1250:].mean() > 0.95
    means = sd.block_means(ac * imu.accel_lsb_m_s2, m, 50)
    assert len(means) > 25


def test_accelerometer_recovers_truth(imu, session):
    R, g, a, holds = session
    iv = _detect(imu, g, a)
    cal = accel.calibrate_accelerometer(np.array([s.accel_mean_m_s2 for s in iv]), g_m_s2=9.81)
    dA, db = accel.compare_calibrations(cal.A, cal.bias_m_s2, imu.accel_A, imu.accel_bias_m_s2)
    assert dA < 2e-3 and db < 5e-3  # product targets
    assert np.allclose(cal.A, cal.A.T)  # the stated convention
    # the fit reaches the noise floor: residual ~ per-interval sigma of the norm
    sigma = imu.noise.accel_white_m_s2_rtHz / np.sqrt(iv[0].n / imu.rate_hz)
    assert 0.6 * sigma < cal.residual_rms_m_s2 < 1.5 * sigma
    # reported uncertainty is honest (errors within ~4 sigma)
    S, b = accel.canonical(imu.accel_A, imu.accel_bias_m_s2)
    assert np.all(np.abs(cal.bias_m_s2 - b) < 4 * cal.std_bias_m_s2)
    # calibrated norms are g; fields under the rig names
    f = cal.apply(np.array([s.accel_mean_m_s2 for s in iv]))
    assert np.allclose(np.linalg.norm(f, axis=1), 9.81, atol=0.04)
    fl = check_result(cal, "accel")
    assert set(fl) == {"imu.accel_A", "imu.accel_bias_m_s2"} and np.shape(fl["imu.accel_A"]) == (3, 3)


def test_dorveaux_fixed_point_is_rotation_equivalent(imu, session):
    """The iteration's own (A, b) and the symmetric representative fit the data identically."""
    R, g, a, holds = session
    iv = _detect(imu, g, a)
    y = np.array([s.accel_mean_m_s2 for s in iv])
    cal = accel.calibrate_accelerometer(y)
    n1 = np.linalg.norm(y @ cal.A_dorveaux.T + cal.bias_dorveaux_m_s2, axis=1)
    n2 = np.linalg.norm(cal.apply(y), axis=1)
    assert np.allclose(n1, n2, atol=1e-9)
    # and a rotated truth compares equal to itself
    Q = so3.exp(np.array([0.02, -0.01, 0.03]))
    assert max(accel.compare_calibrations(Q @ imu.accel_A, Q @ imu.accel_bias_m_s2,
                                          imu.accel_A, imu.accel_bias_m_s2)) < 1e-12
    assert accel.compare_calibrations(imu.accel_A * 1.001, imu.accel_bias_m_s2,
                                      imu.accel_A, imu.accel_bias_m_s2)[0] > 9e-4


def test_accelerometer_refuses_planar_and_few_orientations(imu):
    rng = np.random.default_rng(4)
    # rotations about one horizontal axis only: gravity directions in a plane
    R = np.array([so3.exp(np.array([0.0, 0.0, th])) for th in np.linspace(0, 2 * np.pi, 16, endpoint=False)])
    g, a, _ = static_orientations(imu, R, 3.0, rng)
    iv = _detect(imu, g, a)
    assert len(iv) == 16
    with pytest.raises(CalibrationError, match="do not span enough directions"):
        accel.calibrate_accelerometer(np.array([s.accel_mean_m_s2 for s in iv]))
    with pytest.raises(CalibrationError, match="too few orientations"):
        accel.calibrate_accelerometer(np.array([s.accel_mean_m_s2 for s in iv[:3]] * 5))
    # a narrow cone (all within 30 deg of one direction)
    R = np.array([so3.exp(0.5 * rng.uniform(-1, 1, 3)) for _ in range(20)])
    g, a, _ = static_orientations(imu, R, 3.0, rng)
    with pytest.raises(CalibrationError, match="do not span"):
        accel.calibrate_accelerometer(np.array([s.accel_mean_m_s2 for s in _detect(imu, g, a)]))


def test_gyro_bias_and_g_sensitivity(imu, session):
    R, g, a, holds = session
    iv = _detect(imu, g, a)
    cal_a = accel.calibrate_accelerometer(np.array([s.accel_mean_m_s2 for s in iv]))
    f = cal_a.apply(np.array([s.accel_mean_m_s2 for s in iv]))
    wm = np.array([s.gyro_mean_rad_s for s in iv])
    sem = np.array([s.gyro_sem_rad_s for s in iv])
    # the g-sensitivity is defined against the calibrated accelerometer in the rig's own frame:
    # the truth G maps the truth-calibrated a; in the symmetric frame a_sym = Q^T a, so G_sym = G Q
    Q, _ = polar(imu.accel_A)
    cal = gyro.calibrate_gyro(wm, f, gyro_sem_rad_s=sem)
    assert cal.g_sensitivity_estimated
    assert np.abs(cal.bias_rad_s - BG_TRUE).max() < 2e-4  # product target
    assert np.abs(cal.G_rad_s_per_m_s2 - G_TRUE @ Q).max() < 5 * cal.std_G.max()
    assert np.all(np.abs(cal.bias_rad_s - BG_TRUE) < 4 * cal.std_bias_rad_s)
    assert set(check_result(cal, "gyro")) == {"imu.gyro_bias_rad_s", "imu.gyro_g_sensitivity_rad_s_per_m_s2"}
    # ignoring G biases nothing much here but the fit says it did not estimate it
    b_only = gyro.calibrate_gyro(wm, f, estimate_g_sensitivity=False)
    assert not b_only.g_sensitivity_estimated and np.all(b_only.G_rad_s_per_m_s2 == 0)


def test_gyro_falls_back_to_bias_with_few_orientations(imu, session):
    R, g, a, holds = session
    iv = _detect(imu, g, a)[:3]
    wm = np.array([s.gyro_mean_rad_s for s in iv])
    f = np.array([s.accel_mean_m_s2 for s in iv])
    cal = gyro.calibrate_gyro(wm, f, G_assumed=G_TRUE)
    assert not cal.g_sensitivity_estimated
    assert "not estimated" in cal.notes[0]
    assert np.allclose(cal.G_rad_s_per_m_s2, G_TRUE)
    assert np.abs(cal.bias_rad_s - BG_TRUE).max() < 5e-4
    with pytest.raises(CalibrationError):
        gyro.calibrate_gyro(np.zeros((0, 3)), np.zeros((0, 3)))


def test_gravity_from_static_orientations():
    rng = np.random.default_rng(5)
    g_true = so3.exp(np.radians([1.5, 0.0, -2.0])) @ G_C  # a camera tilted by ~2.5 deg
    R = random_rotations(8, rng)
    q = np.array([so3.rot_to_quat(Ri) for Ri in R])
    f = -np.einsum("nji,j->ni", R, g_true) + rng.normal(0, 0.01, (8, 3))
    f[3] = -R[3].T @ (so3.exp(np.radians([10.0, 0, 0])) @ g_true)  # one bad interval (moved)
    cal = gravity.estimate_gravity(q, f, g_C_initial=G_C)
    assert cal.n_rejected == 1
    ang = np.degrees(np.arccos(cal.g_C_m_s2 @ g_true / (np.linalg.norm(cal.g_C_m_s2) * 9.81)))
    assert ang < 0.1
    assert abs(cal.angle_from_initial_deg - 2.5) < 0.1
    assert abs(cal.norm_m_s2 - 9.81) < 0.02
    assert list(check_result(cal, "gravity")) == ["gravity_C_m_s2"]
    with pytest.raises(CalibrationError, match="too few"):
        gravity.estimate_gravity(q[:1], f[:1])
    # a marker-body rotation error makes orientations disagree: refused when the spread is large
    E = so3.exp(np.radians([0.0, 6.0, 0.0]))
    f_bad = -np.einsum("nji,j->ni", R @ E, g_true)
    with pytest.raises(CalibrationError, match="disagree"):
        gravity.estimate_gravity(q, f_bad, max_spread_deg=1.0)
