"""The ``calibration_target`` scenario: the planar LED target in many held poses, with their truth."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from fusion import camera, so3
from rig.io import load_target
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def target_run(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "calibration_target", 3, SimOptions.ideal()).generate(56.0)
    frames, stats = decode_bytes(data)
    assert stats.dropped_total == 0
    return frames, truth


def _in_hold(truth, t):
    for k, (a, b) in enumerate(truth.target_t_s):
        if a <= t <= b:
            return k
    return None


def test_holds_are_still_and_match_the_truth(thesis_rig, target_run):
    frames, truth = target_run
    assert len(truth.target_t_s) >= 24
    held = np.diff(truth.target_t_s, axis=1)[:, 0]
    assert np.all(held[:-1] > 0.9) and held[-1] >= 0.2  # held 1 s (the last may be cut by the run's end)
    g = thesis_rig.gravity_C_m_s2
    for (a, b), p, q in zip(truth.target_t_s, truth.target_p_C, truth.target_q_TC):
        sel = (truth.t_s >= a) & (truth.t_s <= b)
        assert sel.sum() >= 0.2 * 250
        assert np.allclose(truth.p_C[sel], p, atol=1e-12) and np.allclose(truth.q_BC[sel], q, atol=1e-12)
        assert np.allclose(truth.omega_B[sel], 0.0) and np.allclose(truth.v_C[sel], 0.0)
        # the IMU (fixed to the target) sees only gravity while held
        assert np.allclose(truth.f_B[sel], so3.quat_to_rot(q).T @ -g, atol=1e-9)
    # and between holds it moves
    assert np.ptp(truth.p_C, axis=0).max() > 0.2


def test_held_blobs_are_the_target_leds(thesis_rig, target_run):
    frames, truth = target_run
    leds = load_target().markers_T_m
    seen = {0: [], 1: []}
    per_hold = {}
    for f in frames:
        if not isinstance(f, CameraFrame):
            continue
        k = _in_hold(truth, f.t_s)
        if k is None:
            continue
        cam = thesis_rig.cameras[f.camera]
        R = so3.quat_to_rot(truth.target_q_TC[k])
        m_C = truth.target_p_C[k] + leds @ R.T
        U, _, Vt = np.linalg.svd(cam.R_Ci_C)  # rig rotations are rounded: the nearest rotation
        rvec, _ = cv2.Rodrigues(U @ Vt)
        ref, _ = cv2.projectPoints(m_C.reshape(-1, 1, 3), rvec, cam.t_Ci_C_m, cam.K, cam.dist)
        ref = ref.reshape(-1, 2)
        xy = f.xy()
        if len(xy):
            d = np.linalg.norm(xy[:, None] - ref[None], axis=2)
            r, c = linear_sum_assignment(d)
            assert len(r) == len(xy) and d[r, c].max() < 0.06  # 1/16-px wire resolution
        per_hold.setdefault(k, {})[f.camera] = len(xy)
        if len(xy) == 4:
            seen[f.camera].append(xy)
    both = sum(1 for v in per_hold.values() if v.get(0) == 4 and v.get(1) == 4)
    assert both >= 0.6 * len(per_hold)  # two thirds are made for stereo
    for c, cam in enumerate(thesis_rig.cameras):  # well spread over each image
        xy = np.vstack(seen[c])
        assert np.ptp(xy[:, 0]) > 0.7 * cam.width and np.ptp(xy[:, 1]) > 0.7 * cam.height


def test_poses_are_tilted_and_at_several_depths(target_run):
    _, truth = target_run
    n_T = np.array([so3.quat_to_rot(q)[:, 2] for q in truth.target_q_TC])  # target normal in C
    tilt = np.rad2deg(np.arccos(np.clip(-n_T[:, 2], -1, 1)))  # 0 = facing the reference camera
    assert tilt.min() > 5 and tilt.max() < 45 and np.ptp(tilt) > 20
    z = truth.target_p_C[:, 2]
    assert z.min() < 0.8 and z.max() > 1.1


def test_switching_into_the_target_scenario(thesis_rig):
    # switched in at the start: the target's holds come after the transition, still in their windows
    sim2 = SensorUnitSim(thesis_rig, "freehand", 1, SimOptions.ideal())
    sim2.switch_scenario("calibration_target")
    data, tr = sim2.generate(12.0)
    assert len(tr.target_t_s) >= 3 and tr.target_t_s[0, 0] > 1.0
    for (a, b), p in zip(tr.target_t_s, tr.target_p_C):
        sel = (tr.t_s >= a) & (tr.t_s <= b)
        assert np.allclose(tr.p_C[sel], p, atol=1e-12)
    # its camera frames show 4 target LEDs in the holds
    frames, _ = decode_bytes(data)
    a, b = tr.target_t_s[0]
    cams = [f for f in frames if isinstance(f, CameraFrame) and a <= f.t_s <= b]
    leds = load_target().markers_T_m
    m_C = tr.target_p_C[0] + leds @ so3.quat_to_rot(tr.target_q_TC[0]).T
    for f in cams:
        uv = camera.project(thesis_rig.cameras[f.camera], m_C)
        if len(f.blobs):
            assert np.linalg.norm(f.xy()[:, None] - uv[None], axis=2).min(axis=1).max() < 0.05
