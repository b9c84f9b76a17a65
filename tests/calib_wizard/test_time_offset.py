"""calib_wizard.algorithms.time_offset against first principles (pure numpy, no filter).

- the gyro integral is exact for a rate linear between samples (analytic integral);
- the rate match recovers a known shift of the TRUE orientations (the simulator's truth, not its
  cameras) against the TRUE body rate, and its standard error matches the scatter over noise draws;
- a periodic motion is refused as ambiguous, a still one as not excited (saying what motion);
- one wrongly labelled pose does not move the estimate;
- the likelihood search finds the vertex and the curvature of known quadratics (one and two offsets).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms import time_offset as tof
from fusion import so3
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


def test_gyro_integral_exact_for_piecewise_linear_rate():
    t = np.array([0.0, 0.004, 0.008, 0.013])
    w = np.array([[1.0, 0, 0], [2.0, 0, 0], [0.0, 1.0, 0], [0.0, 1.0, 3.0]])
    g = tof.GyroIntegral(t, w)
    # by hand: 0.004*(1+2)/2 = 0.006, then the first 0.002 s of the second interval, where w_x = 2 - 500 tau
    # and w_y = 250 tau: x = 2*0.002 - 250*0.002^2 = 0.003, y = 125 * 0.002^2 = 0.0005
    assert np.allclose(g.at(np.array([0.004])), [[0.006, 0, 0]])
    assert np.allclose(g.at(np.array([0.006])), [[0.009, 0.0005, 0.0]])
    assert g.angle(np.array([0.004]), np.array([0.006]))[0] == pytest.approx(math.hypot(0.003, 0.0005))
    assert np.allclose(g.at(np.array([0.013])), [[0.006 + 0.004, 0.002 + 0.005, 0.0075]])
    with pytest.raises(CalibrationError):
        tof.GyroIntegral(np.array([0.0, 0.0]), np.zeros((2, 3)))


def _truth_poses(truth, delta_s: float, sigma_rad: float, rng, every: int = 5):
    """Orientations at 50 Hz labelled t but taken at t - delta (interpolated truth), with noise."""
    t_lab = truth.t_s[20:-20:every]
    _, q = truth.interp(t_lab - delta_s)
    if sigma_rad > 0:
        q = np.array([so3.quat_mul(qi, so3.quat_exp(rng.normal(0, sigma_rad, 3))) for qi in q])
    return t_lab, q


@pytest.fixture(scope="module")
def waving(thesis_rig):
    _, truth = SensorUnitSim(thesis_rig, "calibration_motion", 3, SimOptions.ideal()).generate(12.0)
    return truth


def test_rate_match_recovers_a_known_shift_with_a_calibrated_sigma(waving):
    truth = waving
    d_true = 0.0087
    rng = np.random.default_rng(5)
    est, sig = [], []
    for _ in range(10):
        t, q = _truth_poses(truth, d_true, 0.003, rng)  # 3 mrad per pose: like this rig's optical poses
        m = tof.match_rates_poses(t, q, truth.t_s, truth.omega_B, camera_period_s=0.02)
        est.append(m.delta_s)
        sig.append(m.sigma_s)
        assert m.n_pairs > 400 and m.second_minimum_ratio > 1.5
    est, sig = np.array(est), np.array(sig)
    assert abs(est.mean() - d_true) < 3 * sig.mean() / math.sqrt(len(est)) + 2e-5
    ratio = est.std(ddof=1) / sig.mean()
    assert 0.5 < ratio < 1.8, ratio  # the sandwich standard error describes the scatter
    assert sig.mean() < 0.5e-3
    # noise-free: the shift to a few microseconds (the model is the truth's own kinematics)
    t, q = _truth_poses(truth, d_true, 0.0, rng)
    m = tof.match_rates_poses(t, q, truth.t_s, truth.omega_B, camera_period_s=0.02)
    assert abs(m.delta_s - d_true) < 2e-5


def test_one_wrong_pose_is_dropped(waving):
    truth = waving
    rng = np.random.default_rng(2)
    t, q = _truth_poses(truth, 0.004, 0.003, rng)
    ref = tof.match_rates_poses(t, q, truth.t_s, truth.omega_B, camera_period_s=0.02, baselines=(3,))
    q = q.copy()
    q[200] = so3.quat_mul(q[200], np.array([0.0, 1.0, 0.0, 0.0]))  # a 180 deg mislabelling
    m = tof.match_rates_poses(t, q, truth.t_s, truth.omega_B, camera_period_s=0.02, baselines=(3,))
    assert m.n_outliers >= 2 and abs(m.delta_s - ref.delta_s) < 0.3 * ref.sigma_s


def test_periodic_motion_is_ambiguous_and_rest_is_not_excited(thesis_rig):
    _, truth = SensorUnitSim(thesis_rig, "fast_oscillation", 1, SimOptions.ideal()).generate(4.0)
    t = truth.t_s[250::5]
    # a pure rotation at one frequency: |omega| repeats every half period (70 ms)
    f = 7.0
    w = np.c_[0.8 * np.sin(2 * np.pi * f * truth.t_s), np.zeros((len(truth.t_s), 2))]
    ang = -0.8 / (2 * np.pi * f) * np.cos(2 * np.pi * f * (t - 0.003))
    q = np.array([so3.rot_to_quat(so3.exp(np.array([a, 0.0, 0.0]))) for a in ang])
    with pytest.raises(CalibrationError, match="ambiguous"):
        tof.match_rates_poses(t, q, truth.t_s, w, camera_period_s=0.02, baselines=(1,))
    # at rest: nothing to match; the refusal says what motion is needed
    rng = np.random.default_rng(0)
    q0 = np.array([so3.rot_to_quat(so3.exp(rng.normal(0, 0.003, 3))) for _ in t])
    w0 = rng.normal(0, 0.01, (len(truth.t_s), 3))
    try:
        m = tof.match_rates_poses(t, q0, truth.t_s, w0, camera_period_s=0.02)
    except CalibrationError as e:
        assert "wave" in e.reason or "match" in e.reason
    else:
        with pytest.raises(CalibrationError, match="wave the tool") as ei:
            tof.check_precision(m.sigma_s, 3e-3, m, 0.02)
        assert "rad/s^2" in ei.value.reason


def test_fit_parabola_exact():
    x = np.array([-1.0, 0.5, 2.0, 3.0])
    x0, a, c = tof.fit_parabola(x, 3.0 * (x - 0.7) ** 2 + 5.0)
    assert (x0, a, c) == pytest.approx((0.7, 3.0, 5.0))
    assert math.isnan(tof.fit_parabola(x, -(x ** 2))[0])


def test_likelihood_search_on_known_quadratics():
    """J = (d - d*)^T H (d - d*) / ... with -log L = J / 2: the Fisher information is H / 2 per
    unit of J's Hessian, so sigma = 1 / sqrt(a) in one dimension and cov = 2 H^-1 in several."""
    rng = np.random.default_rng(1)
    a, d_star, dof = 25.0e6, 0.0093, 10_000  # sigma 0.2 ms

    def J1(d):
        return float(a * (d[0] - d_star) ** 2 + dof + rng.normal(0, 0.02)), dof

    fit = tof.maximise_likelihood(J1, 1, center_s=0.011, half_width_s=3e-3)
    assert fit.delta_s[0] == pytest.approx(d_star, abs=2e-5)
    assert fit.sigma_s[0] == pytest.approx(1 / math.sqrt(a), rel=0.05)
    assert fit.n_evaluations <= 12
    # two cameras, correlated
    H = np.array([[30e6, 12e6], [12e6, 20e6]])  # J's Hessian / 2 (J = x^T H x)
    c = np.array([0.0091, 0.0102])

    def J2(d):
        e = np.asarray(d) - c
        return float(e @ H @ e + dof), dof

    fit2 = tof.maximise_likelihood(J2, 2, center_s=0.0096, half_width_s=2e-3, per_camera=True)
    assert np.allclose(fit2.delta_s, c, atol=2e-6)
    assert np.allclose(fit2.cov_s2, np.linalg.inv(H), rtol=1e-3)  # 2 (2H)^-1
    # no minimum: refused
    with pytest.raises(CalibrationError, match="no minimum|no clear minimum"):
        tof.maximise_likelihood(lambda d: (float(-1e6 * d[0] ** 2 + dof), dof), 1, 0.0, 1e-3, max_evaluations=10)


def test_result_fields_and_quality():
    r = tof.TimeOffsetCalibration(np.array([0.009, 0.009]), np.array([1e-4, 1e-4]), np.zeros(2), False, None, None,
                                  12.0)
    assert r.to_fields() == {"cameras[0].time_offset_s": 0.009, "cameras[1].time_offset_s": 0.009}
    q = r.quality()
    assert q["time_offset_ms"] == [9.0, 9.0] and q["sigma_ms"] == pytest.approx([0.1, 0.1])
    assert q["method"] == "rate match only" and q["change_ms"] == [9.0, 9.0]


@pytest.mark.slow
def test_per_camera_offsets_through_the_filter_likelihood(thesis_rig):
    """Cameras 7 ms apart (4 and 11 ms), estimated one per camera from 10 s of waving: the rate match
    gives their mean, the likelihood replays (the tracker's rig carrying each candidate, so the frames of
    one trigger still start a stereo track) separate them. Each within 4 of its own standard deviations
    (plus 0.1 ms: the two estimates share the common-mode error of one recording)."""
    from calib_wizard import calibrate as cal
    from calib_wizard import recording_io as rio
    from sensor.decoder import decode_bytes

    td = np.array([0.004, 0.011])
    data, _ = SensorUnitSim(thesis_rig, "calibration_motion", 11, SimOptions(cam_time_offset_s=tuple(td))).generate(10.0)
    r = cal.calibrate_time_offset(rio.sensor_data(decode_bytes(data)[0], thesis_rig), thesis_rig, per_camera=True,
                                  max_sigma_s=1e-3)
    assert r.per_camera and np.all(r.sigma_s < 0.3e-3), r.sigma_s
    assert np.all(np.abs(r.offsets_s - td) < 4 * r.sigma_s + 1e-4), (r.offsets_s, r.sigma_s)
