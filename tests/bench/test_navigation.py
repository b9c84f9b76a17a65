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


def test_tracker_rows_on_a_short_navigation_run():
    """The multi-body tracker's benchmark rows (bench.navigation.tracker_rows) on 5 s: every body and
    relative pose against truth, the Sensor Unit not degraded by the others' blobs, no association
    error, a pivot on the tracker's own poses."""
    res = nav.tracker_rows(5.0, seed=3, t0_s=1.0, progress=lambda m: None)
    for name, b in res["bodies"].items():
        assert b["tracking_fraction"] > 0.99 and b["pos_rmse_mm"] < 1.5, (name, b)
    assert set(res["relative"]) == {"toolToReference", "StylusToReference"}
    for name, r in res["relative"].items():
        assert r["tracking_fraction"] > 0.99 and r["pos_rmse_mm"] < 2.5 and r["tip_rmse_mm"] < 4.0, (name, r)
        assert r["tip_inside_r95"] > 0.8
    assert abs(res["imu_rate_hz"] - 250.0) < 1.0
    assert res["unit"]["degradation"] < 0.10
    a = res["association"]
    assert a["blobs_assigned"] > 0.95 * a["frames"] * 12 and a["wrong_body"] == 0 and a["wrong_marker"] == 0
    assert res["pivot"]["tip_err_mm"] < 2.0
    assert set(res["cost_us"]) == {"3 bodies", "1 body (alone)"}
    assert "| ratio 3 / 1 |" in nav.tracker_report(res)
