"""Wizard steps for the IMU (accelerometer, gyro, noise) fed with the simulator's frames."""
from __future__ import annotations

import json

import numpy as np
import pytest

from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms.accel import compare_calibrations
from calib_wizard.steps import AccelWizard, GyroWizard, NoiseWizard, make_wizard
from pipeline.inputs import to_inputs
from rig.io import rig_to_dict
from sensor.decoder import decode_bytes
from sim.sensor_unit import SensorUnitSim


def _frames(rig, scenario, seconds, seed=1):
    data, truth = SensorUnitSim(rig, scenario, seed).generate(seconds)
    return decode_bytes(data)[0], truth


def _feed_in_chunks(w, frames, n=10):
    out = []
    for part in np.array_split(np.arange(len(frames)), n):
        w.feed([frames[i] for i in part])
        p = w.progress()
        json.dumps(p, allow_nan=False)
        out.append(p)
    return out


def test_accel_wizard_progress_refusal_compute_review(thesis_rig):
    frames, truth = _frames(thesis_rig, "tumbling", 50.0)
    w = make_wizard("accel", thesis_rig)
    assert isinstance(w, AccelWizard) and w.steps[0]["id"] == "turn" and w.steps[0]["instructions"]
    ok, why = w.can_compute()
    assert not ok and "too few orientations" in why
    with pytest.raises(CalibrationError):
        w.compute()
    ps = _feed_in_chunks(w, frames)
    fr = [p["fraction"] for p in ps]
    assert fr[0] < 0.5 < fr[-1] and fr[-1] >= max(fr[:3])  # coverage grows as the unit turns
    assert not ps[0]["ready"] and ps[-1]["ready"]
    fb = ps[-1]["feedback"]
    assert fb["sphere_coverage"] > 0.5 and fb["quasi_static_fraction"] > 0.8 and len(fb["directions_B"]) > 20
    assert np.allclose(np.linalg.norm(fb["directions_B"], axis=1), 1.0)
    res = w.compute()
    imu = thesis_rig.imu
    dA, db = compare_calibrations(res.A, res.bias_m_s2, imu.accel_A, imu.accel_bias_m_s2 - truth.b_a.mean(axis=0))
    assert dA < 4 * res.std_A.max() + 5e-4 and db < 4 * np.sqrt(3) * res.std_bias_m_s2.max() + 0.01
    rv = w.review(rig_to_dict(thesis_rig))
    json.dumps(rv, allow_nan=False)
    assert rv["kind"] == "accel" and set(rv["fields"]) == {"imu.accel_A", "imu.accel_bias_m_s2"}
    assert rv["current"]["imu.accel_A"] == imu.accel_A.tolist() and all(d["changed"] for d in rv["diff"])
    # the same stream as calibrated pipeline inputs (the rig's calibration un-applied) gives the same result
    w2 = AccelWizard(thesis_rig)
    w2.feed(to_inputs(frames, thesis_rig))
    res2 = w2.compute()
    assert np.allclose(res2.A, res.A, atol=1e-9) and np.allclose(res2.bias_m_s2, res.bias_m_s2, atol=1e-9)
    w.reset()
    assert w.progress()["imu_samples"] == 0 and not w.can_compute()[0]


def test_gyro_wizard_detects_rest_and_calibrates(thesis_rig):
    frames, truth = _frames(thesis_rig, "static_orientations", 40.0, seed=2)
    w = GyroWizard(thesis_rig)
    w.feed(frames[:300])  # ~0.5 s: no static interval yet
    ok, why = w.can_compute()
    assert not ok and "no static interval" in why
    ps = _feed_in_chunks(w, frames[300:], 6)
    fb = ps[-1]["feedback"]
    assert ps[-1]["ready"] and fb["n_intervals"] >= 4 and fb["static_s"] > 10
    assert ps[-1]["fraction"] > ps[0]["fraction"]
    res = w.compute()
    b_true = thesis_rig.imu.gyro_bias_rad_s + truth.b_w.mean(axis=0)
    assert np.all(np.abs(res.bias_rad_s - b_true) < 4 * res.std_bias_rad_s + 1e-4)
    assert w.review(rig_to_dict(thesis_rig))["index"] == 0


def test_noise_wizard_restarts_on_motion(thesis_rig):
    moving, _ = _frames(thesis_rig, "freehand", 3.0)
    still, _ = _frames(thesis_rig, "static", 14.0, seed=3)
    w = NoiseWizard(thesis_rig, min_duration_s=10.0)
    w.feed(moving)
    w.feed(still)  # the device clock restarts: same times as the motion; the buffer keeps order of arrival
    p = w.progress()
    assert any("restarted" in x for x in p["warnings"])
    assert p["feedback"]["rest_s"] < 14.0 and p["ready"], p
    assert 0 < p["fraction"] < 0.05 and p["feedback"]["bias_walk_s"] > 1000  # the thesis IMU: ~45 min
    res = w.compute()
    n = thesis_rig.imu.noise
    assert abs(res.gyro.white / n.gyro_white_rad_s_rtHz - 1) < 0.15
    w2 = NoiseWizard(thesis_rig)
    w2.feed(still[:2000])
    ok, why = w2.can_compute()
    assert not ok and "too short" in why
