"""Several bodies in one tracker: the Sensor Unit (inertial filter) and every optical-only tool of
the navigation rig from the same unlabelled blobs, against the simulator's truth per body; a tool
leaving and returning; a late start that steals no blobs; a lost reference making every relative
pose lost; the one-body case unchanged by the multi-body machinery."""
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from bench.metrics import TruthSeries, attitude_errors_C, rmse
from fusion import so3
from fusion.tracker import Tracker
from fusion.types import TrackStatus
from pipeline.inputs import to_inputs
from rig.io import load_rig
from rig.model import Tool
from sensor.decoder import decode_bytes
from sim.options import Occlusion, SimOptions
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def nav_rig():
    return load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))


def _simulate(rig, seed, duration, occlusions=()):
    data, truth = SensorUnitSim(rig, "navigation", seed, SimOptions(occlusions=tuple(occlusions))).generate(duration)
    return truth, to_inputs(decode_bytes(data)[0], rig)


def _track(rig, inputs, hook=None, filter_name="riekf"):
    tr = Tracker(rig, filter_name)
    tr.on_association = hook
    ests = [e for e in (tr.step(i) for i in inputs) if e is not None]
    return tr, ests


def _truth_of(rig, truth, name, t):
    if name == rig.unit.name:
        T = TruthSeries(truth.t_s, truth.p_C, truth.q_BC).at(t)
        return T.p_C, T.q_BC
    return truth.bodies[name].interp(t)


def _errors(rig, truth, ests, name, statuses=(TrackStatus.TRACKING,)):
    """Position (m) and attitude (rad) errors of ``name`` at the estimates where it has one of ``statuses``."""
    bs = [e.body_state(name) for e in ests]
    keep = np.array([b.status in statuses for b in bs])
    t = np.array([b.t_s for b in bs])[keep]
    p = np.array([b.p_C for b in bs])[keep]
    q = np.array([b.q_XC for b in bs])[keep]
    p_true, q_true = _truth_of(rig, truth, name, t)
    return t, p - p_true, attitude_errors_C(q_true, q)


class _Labels:
    """The simulator's labels of each blob (nearest noise-free marker of any body, 0.3 px noise and
    bodies tens of pixels apart) and a count of the tracker's wrong assignments."""

    def __init__(self, rig, truth):
        self.t = truth.cam_t_s
        names = [rig.unit.name] + [t.name for t in rig.tools]
        uv = [truth.cam_uv_px] + [truth.bodies[n].cam_uv_px for n in names[1:]]
        self.uv = np.concatenate(uv, axis=2)  # (M, n_cam, all markers, 2)
        self.owner = [(n, k) for n, u in zip(names, uv) for k in range(u.shape[2])]
        self.n_assigned = self.n_wrong = 0

    def __call__(self, obs, by_body):
        j = int(np.argmin(np.abs(self.t - obs.t_s)))
        assert abs(self.t[j] - obs.t_s) < 1e-3
        uv = np.asarray(obs.uv_px, float).reshape(-1, 2)
        d = np.linalg.norm(uv[:, None] - self.uv[j, obs.camera][None], axis=2)
        for name, a in by_body.items():
            for b, m in zip(a.blob_idx, a.marker_idx):
                self.n_assigned += 1
                self.n_wrong += self.owner[int(np.argmin(d[b]))] != (name, int(m))


def test_every_body_tracked_from_the_same_blobs(nav_rig):
    truth, inputs = _simulate(nav_rig, 5, 4.0)
    labels = _Labels(nav_rig, truth)
    tr, ests = _track(nav_rig, inputs, labels)
    # one estimate per IMU sample, every body in each, the Sensor Unit first
    assert len(ests) > 0.98 * sum(1 for i in inputs if type(i).__name__ == "ImuSample")
    assert [b.name for b in ests[-1].bodies] == [b.name for b in nav_rig.bodies]
    assert labels.n_assigned > 0.95 * 12 * 2 * 50 * 4 and labels.n_wrong == 0
    for name, max_mm, max_deg in (("tool", 1.0, 0.3), ("Reference", 1.0, 0.5), ("Stylus", 1.5, 1.0)):
        t, ep, eth = _errors(nav_rig, truth, ests, name)
        m = t > t[0] + 1.0
        assert m.sum() > 600, name
        assert 1e3 * rmse(ep[m]) < max_mm, (name, 1e3 * rmse(ep[m]))
        assert np.degrees(rmse(eth[m])) < max_deg, name
    h = tr.health()
    assert h["losses"] == 0 and all(b["losses"] == 0 and b["initialisations"] == 1 for b in h["bodies"].values())
    # quality per body: markers per camera, residual in px and mm (the px at ~1 m over fx ~ 1 mm/px), NIS
    last = ests[-1].body_state("Stylus")
    assert last.markers_used == (4, 4) and last.state == "tracking"
    assert 0.1 < last.rms_px < 2.0 and 0.05 < last.rms_mm < 2.0 and last.nis_dof == 8


def test_relative_poses_and_tips_at_the_imu_rate(nav_rig):
    truth, inputs = _simulate(nav_rig, 6, 4.0)
    _, ests = _track(nav_rig, inputs)
    late = [e for e in ests if e.t_s > ests[0].t_s + 1.0]
    assert np.allclose(np.diff([e.t_s for e in late]), 1.0 / nav_rig.imu.rate_hz, atol=1e-4)  # IMU rate
    t = np.array([e.t_s for e in late])
    pR, qR = truth.bodies["Reference"].interp(t)
    pS, qS = truth.bodies["Stylus"].interp(t)
    RR = so3.quat_to_rot_batch(qR)
    p_true = np.einsum("nji,nj->ni", RR, pS - pR)  # Stylus origin in the reference frame
    rel = [e.relative_state("Stylus") for e in late]
    assert all(r.status == TrackStatus.TRACKING and r.name == "StylusToReference" for r in rel)
    assert 1e3 * rmse(np.array([r.p_R for r in rel]) - p_true) < 2.0
    tip_true = np.einsum("nji,nj->ni", RR, _tip_C(truth, t) - pR)
    tips = np.array([r.tip_R.p_F for r in rel])
    err_mm = 1e3 * np.linalg.norm(tips - tip_true, axis=1)
    r95 = np.array([r.tip_R.r95_mm for r in rel])
    assert np.sqrt(np.mean(err_mm ** 2)) < 3.0
    assert 0.8 < np.mean(err_mm < r95) <= 1.0  # the 95 % radius covers about 95 % (a bound on the largest axis)
    assert ests[-1].relative_state("Reference") is None  # the reference is not relative to itself


def _tip_C(truth, t):
    b = truth.bodies["Stylus"]
    return np.column_stack([np.interp(t, b.t_s, b.tip_C[:, k]) for k in range(3)])


def test_a_tool_leaves_and_returns_without_disturbing_the_others(nav_rig):
    truth, inputs = _simulate(nav_rig, 5, 7.0, [Occlusion(3.0, 4.5, body="Stylus")])
    labels = _Labels(nav_rig, truth)
    tr, ests = _track(nav_rig, inputs, labels)
    t0 = truth.t_s[0]
    states = [(e.t_s - t0, e.body_state("Stylus").state) for e in ests]
    assert any(s == "coasting" for t, s in states if 3.0 < t < 3.5)
    assert all(s == "missing" for t, s in states if 4.0 < t < 4.5)  # lost: no pose in C ...
    gone = [e for e in ests if 4.0 < e.t_s - t0 < 4.5]
    assert all(np.isnan(e.body_state("Stylus").p_C).all() for e in gone)
    assert all(e.relative_state("Stylus").status == TrackStatus.LOST for e in gone)  # ... nor in R
    assert all(s == "tracking" for t, s in states if t > 4.7)  # back within 0.2 s
    h = tr.health()
    assert h["bodies"]["Stylus"]["initialisations"] == 2 and h["bodies"]["Stylus"]["losses"] == 1
    assert h["bodies"]["Reference"]["losses"] == 0 and h["losses"] == 0  # the others never noticed
    t, ep, _ = _errors(nav_rig, truth, ests, "Stylus")
    assert 1e3 * rmse(ep[t - t0 > 4.7]) < 1.5
    assert labels.n_wrong == 0


def test_a_late_start_steals_no_blobs(nav_rig):
    # the Reference is hidden for the first 2 s: it starts while the unit and the tool track, from
    # the blobs neither explains (the unit hidden at the same time from one camera: its blobs in the
    # other camera are explained, not free)
    occ = [Occlusion(0.0, 2.0, body="Reference"), Occlusion(1.9, 2.3, cameras=(0,))]
    truth, inputs = _simulate(nav_rig, 8, 4.0, occ)
    labels = _Labels(nav_rig, truth)
    tr, ests = _track(nav_rig, inputs, labels)
    h = tr.health()
    assert h["bodies"]["Reference"]["initialisations"] == 1 and h["initialisations"] == 1
    assert h["losses"] == 0 and h["bodies"]["Stylus"]["losses"] == 0
    assert labels.n_wrong == 0
    t, ep, _ = _errors(nav_rig, truth, ests, "Reference")
    assert t[0] - truth.t_s[0] < 2.2 and 1e3 * rmse(ep) < 1.0


def test_a_lost_reference_makes_every_relative_pose_lost(nav_rig):
    truth, inputs = _simulate(nav_rig, 5, 5.0, [Occlusion(2.5, 4.0, body="Reference")])
    _, ests = _track(nav_rig, inputs)
    t0 = truth.t_s[0]
    for e in ests:
        ref = e.body_state("Reference")
        if ref.status == TrackStatus.TRACKING:
            continue
        for r in e.relative:
            assert r.status != TrackStatus.TRACKING and r.reason.startswith("reference Reference")
            if ref.status != TrackStatus.COASTING:
                assert np.isnan(r.p_R).all() and r.tip_R is None
    lost = [e for e in ests if 3.6 < e.t_s - t0 < 3.95]  # lost 1 s after the last marker
    assert lost and all(e.body_state("Reference").state == "missing" for e in lost)
    assert all(e.body_state("Stylus").state == "tracking" for e in lost)  # the tools themselves still track


def test_the_one_body_case_is_unchanged_by_absent_tools(thesis_rig):
    """A tool that is never in view changes nothing of the Sensor Unit's estimates (bit for bit)."""
    data, _ = SensorUnitSim(thesis_rig, "freehand", 3, SimOptions(spurious_prob=0.3)).generate(4.0)
    inputs = to_inputs(decode_bytes(data)[0], thesis_rig)
    _, one = _track(thesis_rig, inputs)
    far = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.0, 0.07]]) + [0, 0, -5.0]
    rig2 = replace(thesis_rig, tools=(Tool("ghost", far),))
    tr2, two = _track(rig2, inputs)
    two = [e for e in two if e.body_state(thesis_rig.unit.name).status != TrackStatus.INITIALISING]
    assert len(one) == len(two) > 500
    for a, b in zip(one, two):
        assert a.t_s == b.t_s and a.status == b.status
        assert np.array_equal(a.p_C, b.p_C) and np.array_equal(a.q_BC, b.q_BC) and np.array_equal(a.P_pose, b.P_pose)
    assert tr2.health()["bodies"]["ghost"]["status"] == "initialising"
