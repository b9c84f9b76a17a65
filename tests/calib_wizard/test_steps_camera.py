"""Camera intrinsics and stereo wizards fed with the simulator's calibration-target frames."""
from __future__ import annotations

import json

import numpy as np
import pytest

from calib_wizard import recording_io as rio
from calib_wizard.steps import CameraWizard, StereoWizard
from calib_wizard.steps.camera import StillSegmenter
from rig.fields import rotation_angle_rad
from rig.io import rig_to_dict
from sensor.decoder import decode_bytes
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def target_obs(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "calibration_target", 5).generate(45.0)
    return rio.sensor_data(decode_bytes(data)[0], thesis_rig).observations, truth


def test_still_segmenter_matches_average_still_views(target_obs):
    obs, _ = target_obs
    seg = StillSegmenter(4)
    live = [v for o in obs if o.camera == 0 for v in [seg.add(o.t_s, o.uv_px)] if v is not None]
    last = seg.flush()
    live += [last] if last is not None else []
    batch = rio.still_views(obs, 0, 4)
    assert len(live) == len(batch) > 10
    for a, b in zip(live, batch):
        assert a.t_start_s == b.t_start_s and np.allclose(np.sort(a.points_px, 0), np.sort(b.points_px, 0))


def test_camera_wizard(thesis_rig, target_obs):
    obs, truth = target_obs
    w = CameraWizard(thesis_rig, camera=1, min_views=10, distortion="none", target_views=60)
    assert w.index == 1 and w.step == "views"
    w.feed(obs[: len(obs) // 4])
    p1 = w.progress()
    assert not p1["ready"] and "too few views" in p1["reason"]
    w.feed(obs[len(obs) // 4:])
    p2 = w.progress()
    json.dumps(p2, allow_nan=False)
    fb = p2["feedback"]
    assert p2["ready"] and fb["n_views"] > 10 and p2["fraction"] > p1["fraction"]
    assert np.asarray(fb["coverage"]["grid_counts"]).sum() == 4 * fb["n_views"]
    assert sum(fb["coverage"]["tilt_hist"]) == fb["n_views"] and fb["n_tilted"] >= 3
    assert p2["blobs_seen"] == {"0": 4, "1": 4} or set(p2["blobs_seen"]) == {"0", "1"}
    # the same poses again add nothing: refused as near duplicates
    n = fb["n_views"]
    dt = obs[-1].t_s - obs[0].t_s + 10.0
    w.feed([o.__class__(o.t_s + dt, o.camera, o.uv_px) for o in obs])
    fb = w.progress()["feedback"]
    assert fb["n_views"] <= n + 2 and fb["n_refused"] >= n - 2  # (a period cut differently at the start may pass)
    assert not fb["last_decision"]["accepted"] and "nearly the same pose" in fb["last_decision"]["reason"]
    res = w.compute()
    K = thesis_rig.cameras[1].K
    assert abs(res.K[0, 0] - K[0, 0]) < 4 * res.std_fx_px + 1 and abs(res.K[1, 2] - K[1, 2]) < 4 * res.std_cy_px + 1
    rv = w.review(rig_to_dict(thesis_rig))
    assert set(rv["fields"]) == {"cameras[1].K", "cameras[1].dist"} and rv["index"] == 1


def test_stereo_wizard(thesis_rig, target_obs):
    obs, _ = target_obs
    w = StereoWizard(thesis_rig, min_views=10)
    w.feed(obs[:200])
    assert not w.can_compute()[0]
    w.feed(obs[200:])
    p = w.progress()
    assert p["ready"] and p["feedback"]["n_pairs"] >= 10
    res = w.compute()
    c1 = thesis_rig.cameras[1]
    assert np.degrees(rotation_angle_rad(res.R_Ci_C, c1.R_Ci_C)) < 0.2
    assert np.linalg.norm(res.t_Ci_C_m - c1.t_Ci_C_m) < 3e-3
    with pytest.raises(Exception, match="stereo needs a camera index"):
        StereoWizard(thesis_rig, camera=0)
