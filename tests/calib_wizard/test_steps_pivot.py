"""The pivot wizard fed from a simulated navigation stream: live poses, spread and residual,
readiness, the result in the tool's rig field, and refusals."""
from importlib import resources

import numpy as np
import pytest

from calib_wizard.algorithms import CalibrationError
from calib_wizard.steps import WIZARDS, make_wizard
from rig.io import load_rig, rig_to_dict
from sensor.decoder import decode_bytes
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def nav():
    rig = load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))
    data, truth = SensorUnitSim(rig, "navigation", 8).generate(6.0)
    return rig, decode_bytes(data)[0]


def _feed(w, frames, chunk=150):
    hist = []
    for k in range(0, len(frames), chunk):
        w.feed(frames[k:k + chunk])
        hist.append(w.progress())
    return hist


def test_pivot_wizard_live_feedback_and_result(nav):
    rig, frames = nav
    w = make_wizard("pivot", rig, tool=1, every=4, min_poses=40, live_per_analysis=4)
    assert w.kind == "pivot" and w.index == 1 and w.body.name == "Stylus"
    first = w.progress()
    assert not first["ready"] and first["feedback"]["live_poses"] == 0
    hist = _feed(w, frames)
    fb = hist[-1]["feedback"]
    assert fb["body"] == "Stylus" and fb["tip_field"] == "tools[1].tip_T_m"
    assert fb["live_poses"] >= 20 and fb["live_poses"] == fb["live_tried"]  # every sampled exposure has a pose
    assert [h["feedback"]["live_poses"] for h in hist] == sorted(h["feedback"]["live_poses"] for h in hist)
    assert fb["spread_deg"] > 8.0 and 15.0 < fb["max_angle_deg"] < 40.0
    assert 0.5 < fb["rms_residual_mm"] < 4.0  # a trial pivot on the live poses
    assert hist[-1]["ready"], hist[-1]["reason"]
    res = w.compute()
    assert np.linalg.norm(res.tip_X_m - rig.body("Stylus").tip_X_m) < 1.5e-3
    rv = w.review(rig_to_dict(rig))
    assert rv["kind"] == "pivot" and rv["index"] == 1 and list(rv["fields"]) == ["tools[1].tip_T_m"]
    assert rv["quality"]["method"] == "ransac" and rv["current"] == {"tools[1].tip_T_m": [0.03, -0.16, 0.0]}


def test_pivot_wizard_refusals(nav, thesis_rig):
    rig, frames = nav
    w = make_wizard("pivot", rig, tool=1)
    assert not w.can_compute()[0] and "pivot for longer" in w.can_compute()[1]
    with pytest.raises(CalibrationError, match="pivot for longer"):
        w.compute()
    # the Sensor Unit moves free-hand in this recording: not a pivot
    u = make_wizard("pivot_unit", rig, unit=0, every=5, min_poses=20, live_per_analysis=3)
    assert u.kind == "pivot_unit" and u.body.tip_field == "sensor_units[0].tip_B_m"
    _feed(u, frames, chunk=300)
    ok, why = u.can_compute()
    if ok:
        with pytest.raises(CalibrationError, match="did not stay|agree|too little"):
            u.compute()
    else:
        assert "too little" in why
    with pytest.raises(CalibrationError, match="tool 0 out of range"):
        make_wizard("pivot", thesis_rig, tool=0)
    assert set(WIZARDS) >= {"pivot", "pivot_unit"}
