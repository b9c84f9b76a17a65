"""The tracker with the online camera time offset (``FilterParams.estimate_time_offset``).

Simulated recordings (``SimOptions.cam_time_offset_s``: frames showing the scene ``td`` before
their stamps; the rig says 0): the estimate converges within a few of its own reported sigmas for
every direct filter, a negative offset too (frames held for the IMU); at rest it keeps its prior and
does not move (no motion, nothing to see it by); with the rig's offset right the residual is about
0; the health says all of it; the estimate is bounded.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fusion.params import FilterParams
from fusion.tracker import Tracker, TrackerConfig
from pipeline.replay import replay_bytes
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


def _replay(rig, data, filter_name="riekf", sim_rig=None):
    return replay_bytes(data, rig, filter_name, FilterParams.from_rig(rig, estimate_time_offset=True), TrackerConfig())


def _sim(rig, scenario, seed, td, seconds):
    return SensorUnitSim(rig, scenario, seed, SimOptions(cam_time_offset_s=td)).generate(seconds)[0]


@pytest.mark.parametrize("filter_name, td", [("riekf", 0.009), ("liekf", 0.003), ("mekf", -0.004)])
def test_converges_on_waving(thesis_rig, filter_name, td):
    res = _replay(thesis_rig, _sim(thesis_rig, "calibration_motion", 11, td, 8.0), filter_name)
    e = res.estimates[-1]
    assert len(e.time_offset_s) == 1
    est, sd = e.time_offset_s[0], e.time_offset_std_s[0]
    assert sd < 2e-4
    assert abs(est - td) < 4 * sd, (est, sd)
    h = res.health["time_offset"]
    assert h["estimated"] and h["shared"] and h["observable"] and h["clipped"] == 0 and not h["at_bound"]
    assert h["offset_s"] == [pytest.approx(est)] * 2 and h["rig_offset_s"] == [0.0, 0.0]
    assert 0.019 < h["bound_s"] < 0.021  # the measured 50 Hz frame interval


def test_at_rest_keeps_the_prior(thesis_rig):
    res = _replay(thesis_rig, _sim(thesis_rig, "static", 3, 0.009, 6.0))
    tracking = [e for e in res.estimates if e.status.value == "tracking"]
    assert len(tracking) > 1000
    prior = FilterParams.from_rig(thesis_rig).time_offset_prior_std_s
    for e in (tracking[0], tracking[-1]):
        assert e.time_offset_s[0] == 0.0  # the rig's 0, not moved
        assert e.time_offset_std_s[0] == pytest.approx(prior, rel=1e-3)
    assert res.health["time_offset"]["observable"] is False


def test_residual_about_zero_when_the_rig_is_right(thesis_rig):
    rig = replace(thesis_rig, cameras=tuple(replace(c, time_offset_s=0.009) for c in thesis_rig.cameras))
    res = _replay(rig, _sim(thesis_rig, "calibration_motion", 12, 0.009, 8.0))
    h = res.health["time_offset"]
    assert h["rig_offset_s"] == [0.009, 0.009]
    assert abs(h["residual_s"][0]) < 4 * h["std_s"][0] and h["std_s"][0] < 2e-4
    assert h["offset_s"][0] == pytest.approx(0.009 + h["residual_s"][0])


def test_no_bias_from_where_the_exposure_falls_between_imu_samples(thesis_rig):
    """With the rig right, exposures on an IMU sample (8 ms latency: stamps on the 4 ms grid) and 3 ms
    after one (9 ms) read the same residual, about 0. Before the filters interpolated the input up to
    an exposure (InertialFilter.propagate_to with the next sample), 9 ms read -0.22 ms, 8 ms -0.04."""
    res = {}
    for td in (0.008, 0.009):
        rig = replace(thesis_rig, cameras=tuple(replace(c, time_offset_s=td) for c in thesis_rig.cameras))
        h = _replay(rig, _sim(thesis_rig, "calibration_motion", 11, td, 20.0)).health["time_offset"]
        assert h["std_s"][0] < 1e-4
        res[td] = h["residual_s"][0]
    assert abs(res[0.009]) < 1e-4 and abs(res[0.008]) < 1e-4, res
    assert abs(res[0.009] - res[0.008]) < 6e-5, res


def test_refusals_and_no_columns_without_the_option(thesis_rig):
    with pytest.raises(ValueError, match="needs an inertial filter"):
        Tracker(thesis_rig, "optical", FilterParams.from_rig(thesis_rig, estimate_time_offset=True))
    with pytest.raises(ValueError, match="not available for the riekf-indirect"):
        Tracker(thesis_rig, "riekf-indirect", FilterParams.from_rig(thesis_rig, estimate_time_offset=True))
    res = replay_bytes(_sim(thesis_rig, "calibration_motion", 11, 0.0, 3.0), thesis_rig, "riekf")
    assert "time_offset" not in res.health and all(e.time_offset_s == () for e in res.estimates)


def test_per_camera_offsets(thesis_rig):
    """The rig's offsets differ: one state per camera, each converging to its camera's latency."""
    offs = (0.004, 0.011)
    rig = replace(thesis_rig, cameras=tuple(replace(c, time_offset_s=0.002 * i) for i, c in enumerate(thesis_rig.cameras)))
    res = _replay(rig, _sim(thesis_rig, "calibration_motion", 13, offs, 8.0))
    e = res.estimates[-1]
    assert len(e.time_offset_s) == 2
    for est, sd, td in zip(e.time_offset_s, e.time_offset_std_s, offs):
        assert sd < 3e-4 and abs(est - td) < 4 * sd + 0.04 * abs(td), (est, sd, td)
    assert np.isfinite(res.health["time_offset"]["std_s"]).all()
