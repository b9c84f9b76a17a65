"""Marker-body and gravity wizards fed with the simulator's frames (static orientations, brisk motion)."""
from __future__ import annotations

import json

import numpy as np

from calib_wizard.steps import GravityWizard, MarkerBodyWizard
from fusion import so3
from rig.io import rig_to_dict
from sensor.decoder import decode_bytes
from sim.sensor_unit import SensorUnitSim


def _frames(rig, scenario, seconds, seed):
    return decode_bytes(SensorUnitSim(rig, scenario, seed).generate(seconds)[0])[0]


def test_marker_body_wizard_two_steps(thesis_rig):
    w = MarkerBodyWizard(thesis_rig)
    assert [s["id"] for s in w.steps] == ["static", "motion"] and w.step == "static"
    ok, why = w.advance()
    assert not ok and "static orientations" in why  # nothing held yet
    assert not w.can_compute()[0]
    w.feed(_frames(thesis_rig, "static_orientations", 50.0, 4))
    p = w.progress()
    json.dumps(p, allow_nan=False)
    assert p["feedback"]["static"]["n_orientations"] >= 4 and p["fraction"] > 0.6
    assert w.advance() == (True, "step 'motion'") and w.step == "motion"
    assert "too short" in w.can_compute()[1]
    w.feed(_frames(thesis_rig, "calibration_motion", 14.0, 2))
    p = w.progress()
    assert p["ready"], p["reason"]
    assert min(p["feedback"]["rms_rate_B_rad_s"]) > 0.4 and p["feedback"]["markers_visible_fraction"] > 0.9
    rv = w.review(rig_to_dict(thesis_rig))
    json.dumps(rv, allow_nan=False)
    u = thesis_rig.unit
    q = np.array(rv["fields"]["sensor_units[0].q_MB_wxyz"])
    d = np.array(rv["fields"]["sensor_units[0].d_B_m"])
    assert np.degrees(so3.angle_between(q, u.q_MB_wxyz)) < 3 * rv["quality"]["std_rot_deg"] + 0.1
    assert np.linalg.norm(d - u.d_B_m) < 3 * np.sqrt(3) * rv["quality"]["std_d_m_max"] + 5e-4
    st = rv["static_rotation"]
    assert np.degrees(so3.angle_between(np.array(st["q_MB_wxyz"]), u.q_MB_wxyz)) < 3 * st["quality"]["std_deg"] + 0.1


def test_gravity_wizard(thesis_rig):
    w = GravityWizard(thesis_rig)
    frames = _frames(thesis_rig, "static_orientations", 28.0, 5)
    w.feed(frames[:1500])
    assert not w.can_compute()[0]
    w.feed(frames[1500:])
    assert w.progress()["ready"]
    res = w.compute()
    g = res.g_C_m_s2
    assert np.degrees(np.arccos(g @ thesis_rig.gravity_C_m_s2 / np.linalg.norm(g) / 9.81)) < 0.5
