"""bench.navigation: the body filter beats the per-exposure optical pose on the slow bodies of the
navigation scenario (truth from the simulator); the report's other numbers."""
from importlib import resources

import pytest

from bench import navigation as nav
from calib_wizard.recording_io import sensor_data
from fusion.body_filter import MotionModel
from rig.io import load_rig
from sensor.decoder import decode_bytes
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def rec():
    rig = load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))
    data, truth = SensorUnitSim(rig, "navigation", 2).generate(3.0)
    return rig, sensor_data(decode_bytes(data)[0], rig).observations, truth


def test_body_filter_beats_the_per_exposure_pose(rec):
    """The breathing Reference (slow): the issue's requirement. The Stylus (hand-held, pivoting)
    is in the benchmark table (python -m bench.navigation)."""
    name, model = "Reference", MotionModel.reference()
    rig, obs, truth = rec
    b = truth.bodies[name]
    t0 = float(truth.t_s[0]) + 0.5
    o = nav.score(nav.optical_track(rig, name, obs), b.t_s, b.p_C, b.q_TC, t0)
    f_track = nav.filter_track(rig, name, obs, model)
    f = nav.score(f_track, b.t_s, b.p_C, b.q_TC, t0)
    assert f["n"] >= 120 and o["n"] >= 120 and f_track.extra["n_init"] == 1  # tracked throughout
    assert f_track.extra["blobs_used_mean"] > 7.5  # the body's 4 markers in both cameras, nothing else
    assert f["pos_rmse_mm"] < 0.85 * o["pos_rmse_mm"] and f["att_rmse_deg"] < 0.85 * o["att_rmse_deg"], (f, o)
    assert 1.0 < f["nees_pose"] < 12.0  # consistent to within model mismatch (sigma_px 0.5 vs 0.42 real)


def test_report_numbers_that_need_no_recording():
    mb = nav.max_blobs_refusal()
    assert mb["thesis-rig.json"] == "accepted"
    assert mb["navigation-rig.json"].startswith("refused: cameras[0].max_blobs") and "12 markers" in mb["navigation-rig.json"]
    mc = nav.relative_nees_mc(4000)
    assert 5.7 < mc["nees_pose_mean"] < 6.3 and mc["tip_inside_r95"] >= 0.95
