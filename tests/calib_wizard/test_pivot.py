"""Pivot calibration: exact on noise-free poses, the same as scikit-surgerycalibration's (an
independent implementation of Yaniv 2015) on noisy ones, robust with RANSAC, refused when the
rotations span too little; on the simulator's pivoting stylus through the optical pose code."""
from importlib import resources

import numpy as np
import pytest
from sksurgerycalibration.algorithms import pivot as sks

from calib_wizard import calibrate as cal
from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms.pivot import pivot_calibration, spread
from fusion import so3

TIP = np.array([0.02, -0.17, 0.0])
PIVOT = np.array([0.30, 0.22, 0.93])
R0 = np.diag([1.0, -1.0, -1.0])


def _poses(n=300, amp_deg=(20, 8, 20), noise_m=0.0, seed=0):
    rng = np.random.default_rng(seed)
    phi = rng.normal(size=(n, 3)) * np.radians(amp_deg)
    R = np.array([R0 @ so3.exp(f) for f in phi])
    p = PIVOT - np.einsum("nij,j->ni", R, TIP) + rng.normal(0, noise_m, (n, 3))
    return p, R


def _matrices(p, R, scale=1.0):
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = p * scale
    return T


def test_exact_on_noise_free_poses():
    p, R = _poses()
    for method in ("lsq", "ransac"):
        r = pivot_calibration(p, R, method=method, tip_field="tools[1].tip_T_m", body="Stylus")
        assert np.allclose(r.tip_X_m, TIP, atol=1e-9) and np.allclose(r.pivot_F_m, PIVOT, atol=1e-9)
        assert r.rms_m < 1e-9 and r.n_used == 300
        assert r.to_fields() == {"tools[1].tip_T_m": pytest.approx(TIP.tolist(), abs=1e-9)}
    q = np.array([so3.rot_to_quat(x) for x in R])  # quaternions work as well
    assert np.allclose(pivot_calibration(p, q).tip_X_m, TIP, atol=1e-9)


def test_agrees_with_scikit_surgery_calibration():
    """Same least squares (tip, pivot to 1e-9 m); RMS: ours is 3-D, theirs per coordinate (x sqrt 3)."""
    p, R = _poses(noise_m=0.3e-3, seed=1)
    ours = pivot_calibration(p, R)
    off, piv, rms = sks.pivot_calibration_aos(_matrices(p, R))
    assert np.allclose(ours.tip_X_m, np.ravel(off), atol=1e-9)
    assert np.allclose(ours.pivot_F_m, np.ravel(piv), atol=1e-9)
    assert ours.rms_m == pytest.approx(rms * np.sqrt(3), rel=1e-9)
    assert np.linalg.norm(ours.tip_X_m - TIP) < 0.1e-3
    # the reported tip uncertainty is honest: the error is within a few of its sigmas
    sd = np.sqrt(np.diag(ours.tip_cov_m2))
    assert np.all(np.abs(ours.tip_X_m - TIP) < 4 * sd) and np.all(sd < 0.1e-3)
    q = ours.quality()
    assert q["n_poses"] == 300 and 0.3 < q["rms_residual_mm"] < 0.8 and q["tip_r95_mm"] > 0


def test_ransac_ignores_outliers_like_scikit_surgery(capsys):
    import random

    p, R = _poses(noise_m=0.2e-3, seed=2)
    rng = np.random.default_rng(3)
    bad = rng.choice(len(p), 60, replace=False)  # 20 % of the poses 4-10 mm off (mislabelled markers)
    p = p.copy()
    p[bad] += rng.uniform(4e-3, 10e-3, (60, 1)) * rng.normal(size=(60, 3)) / np.sqrt(3)
    lsq = pivot_calibration(p, R)
    rs = pivot_calibration(p, R, method="ransac", inlier_mm=1.5)
    assert np.linalg.norm(rs.tip_X_m - TIP) < 0.1e-3 < np.linalg.norm(lsq.tip_X_m - TIP)
    auto = pivot_calibration(p, R, method="ransac")  # least median: no threshold given
    assert np.linalg.norm(auto.tip_X_m - TIP) < 0.1e-3 and abs(auto.extra["inlier_mm"] - 0.8) < 0.2
    assert set(np.nonzero(~rs.inliers)[0]) >= set(bad[np.linalg.norm(p[bad] - _poses(seed=2)[0][bad], axis=1) > 2.5e-3])
    assert rs.quality()["method"] == "ransac" and rs.n_used < 300
    # the same answer from the same data (seeded)
    assert np.array_equal(pivot_calibration(p, R, method="ransac", inlier_mm=1.5).tip_X_m, rs.tip_X_m)
    assert np.array_equal(pivot_calibration(p, R, method="ransac").tip_X_m, auto.tip_X_m)
    random.seed(0)  # theirs samples with the global random module
    off, piv, _ = sks.pivot_calibration_with_ransac(_matrices(p, R, 1e3), 100, 1.5, 0.5)  # mm
    assert np.linalg.norm(np.ravel(off) * 1e-3 - rs.tip_X_m) < 0.05e-3
    capsys.readouterr()


def test_spread_measures_the_least_turned_axis():
    rng = np.random.default_rng(4)
    sig = np.radians(10.0)
    cone = np.array([so3.exp(v) for v in rng.normal(size=(4000, 3)) * [sig, sig, 0.1 * sig]])
    sp, mx = spread(cone)
    # min over u of RMS |dtheta x u|: u = x gives sqrt(sig_y^2 + sig_z^2) = 1.005 sig
    assert sp == pytest.approx(np.degrees(sig) * np.sqrt(1.01), rel=0.05)
    hinge = np.array([so3.exp([0.0, 0.0, a]) for a in rng.uniform(-0.5, 0.5, 200)])
    assert spread(hinge)[0] < 0.01 and spread(hinge)[1] > 25.0


def test_refusals_say_how_much():
    p, R = _poses()
    hinge_R = np.array([R0 @ so3.exp([0.0, 0.0, a]) for a in np.linspace(-0.4, 0.4, 100)])
    hinge_p = PIVOT - np.einsum("nij,j->ni", hinge_R, TIP)
    with pytest.raises(CalibrationError, match=r"turned too little about its tip: rotation spread 0\.0 deg") as ei:
        pivot_calibration(hinge_p, hinge_R)
    assert "need at least 5 deg" in ei.value.reason and "largest tilt 22.9 deg" in ei.value.reason
    small_p, small_R = _poses(amp_deg=(2, 2, 2))
    with pytest.raises(CalibrationError, match="spread 2"):
        pivot_calibration(small_p, small_R)
    with pytest.raises(CalibrationError, match="only 5 poses"):
        pivot_calibration(p[:5], R[:5])
    with pytest.raises(CalibrationError, match="unknown pivot method"):
        pivot_calibration(p, R, method="sphere")
    with pytest.raises(CalibrationError, match="300 positions but 299"):
        pivot_calibration(p, R[:-1])
    pp = p.copy()
    pp[::2] += 0.02  # half the poses elsewhere: no consensus
    with pytest.raises(CalibrationError, match="agree on one tip"):
        pivot_calibration(pp, R, method="ransac", inlier_mm=1.5, min_inlier_fraction=0.6)


@pytest.fixture(scope="module")
def nav_recording():
    from sensor.decoder import decode_bytes
    from sim.sensor_unit import SensorUnitSim

    from rig.io import load_rig
    rig = load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))
    data, truth = SensorUnitSim(rig, "navigation", 3).generate(8.0)
    return rig, rio.sensor_data(decode_bytes(data)[0], rig), truth


def test_stylus_on_the_simulator_against_truth_and_scikit_surgery(nav_recording):
    """The optical poses of the Stylus from frames that also show the Sensor Unit and the Reference
    (0.3 px noise, whole pixels), every 4th exposure of 8 s: the tip within 1 mm of the truth and
    within 4 of its reported sigmas (its attitude noise, ~0.5 deg at 17 cm, makes the residual
    about 2 mm RMS)."""
    rig, data, truth = nav_recording
    t, p, q, _ = rio.body_poses(rig, data.observations, "Stylus", every=4)
    assert len(t) >= 95  # the optical pose of nearly every exposure
    tip_true = rig.body("Stylus").tip_X_m
    for method, tol in (("ransac", 1.0e-3), ("lsq", 1.5e-3)):
        r = cal.calibrate_pivot(data, rig, body="Stylus", poses=(p, q), method=method)
        err = r.tip_X_m - tip_true
        assert np.linalg.norm(err) < tol, method
        assert np.all(np.abs(err) < 4 * np.sqrt(np.diag(r.tip_cov_m2))), method
        assert np.linalg.norm(r.pivot_F_m - truth.bodies["Stylus"].tip_C[0]) < tol
        assert r.rms_mm < 2.5 and r.spread_deg > 8.0
    assert r.method == "lsq"
    off, piv, rms = sks.pivot_calibration_aos(_matrices(p, so3.quat_to_rot_batch(q)))
    assert np.allclose(r.tip_X_m, np.ravel(off), atol=1e-9) and r.rms_m == pytest.approx(np.sqrt(3) * rms)
    assert r.to_fields().keys() == {"tools[1].tip_T_m"} and r.extra["kind"] == "pivot"


def test_pivot_relative_to_the_reference(nav_recording):
    """In the Reference's frame (a divot on the patient): the same tip, the pivot point where the
    simulator put it relative to the (slightly breathing) Reference."""
    rig, data, truth = nav_recording
    every = 12
    a = rio.body_poses(rig, data.observations, "Stylus", every=every)
    b = rio.body_poses(rig, data.observations, "Reference", every=every)
    t, p, q = rio.relative_poses(a, b)
    assert len(t) >= min(len(a[0]), len(b[0])) - 2
    r = cal.calibrate_pivot(data, rig, body="Stylus", poses=(p, q), method="lsq", min_poses=10)
    assert np.linalg.norm(r.tip_X_m - rig.body("Stylus").tip_X_m) < 2.5e-3  # 33 poses only
    with pytest.raises(CalibrationError, match="relative to itself"):
        cal.calibrate_pivot(data, rig, body="Stylus", relative_to="Stylus")
    with pytest.raises(CalibrationError, match="no body 'Pointer'"):
        cal.calibrate_pivot(data, rig, body="Pointer")
    with pytest.raises(CalibrationError, match="tool 2 out of range"):
        cal.calibrate_pivot(data, rig, index=2)
