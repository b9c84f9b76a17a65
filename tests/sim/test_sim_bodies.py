"""Several bodies in the simulator: mixed unlabelled frames, per-body truth and occlusions, the
physical max_blobs cap, blob merging, the navigation scenario's motions (checked from first principles)."""
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

from fusion import so3
from fusion.camera import project
from rig.io import load_rig
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame
from sim.camera_model import BodyView, CameraModel
from sim.kinematics import Kinematics
from sim.options import Occlusion, SimOptions, parse_occlusion
from sim.sensor_unit import SensorUnitSim
from sim.truth import BODY_COLUMNS, TIP_COLUMNS, TRUTH_COLUMNS, body_csv_path, read_body_csv, read_truth_csv


@pytest.fixture(scope="module")
def nav_rig():
    return load_rig(resources.files("rig").joinpath("data/navigation-rig.json"))


@pytest.fixture(scope="module")
def nav(nav_rig):
    return SensorUnitSim(nav_rig, "navigation", 7, SimOptions.ideal()).generate(6.0)


def _cams(data):
    return [f for f in decode_bytes(data)[0] if isinstance(f, CameraFrame)]


def _all_uv(truth):
    """Noise-free blobs of every body per exposure and camera: (M, n_cam, 12, 2)."""
    return np.concatenate([truth.cam_uv_px] + [b.cam_uv_px for b in truth.bodies.values()], axis=2)


def test_every_body_in_the_same_shuffled_frames(nav, nav_rig):
    data, truth = nav
    cams = _cams(data)
    assert {len(f.blobs) for f in cams} == {12}  # 4 + 4 + 4 markers in every frame of both cameras
    uv = _all_uv(truth)
    owners = set()
    for j, f in enumerate(cams):
        d = np.linalg.norm(f.xy()[:, None] - uv[j // 2, f.camera][None], axis=2)
        assert d.min(axis=1).max() < 0.045  # every blob is a marker of some body (1/16 px rounding)
        k = np.argmin(d, axis=1)
        assert sorted(k) == list(range(12))  # each marker once
        owners.add(tuple(k // 4))
    assert len(owners) > 50  # which body's blob comes first is random: unlabelled and mixed
    # the bodies stay apart in the images (no merging in the example scenario)
    for a in range(3):
        for b in range(a + 1, 3):
            dd = np.linalg.norm(uv[:, :, 4 * a:4 * a + 4, None] - uv[:, :, None, 4 * b:4 * b + 4], axis=-1)
            assert dd.min() > 30.0


def test_tool_truth_is_consistent_with_its_blobs(nav, nav_rig):
    _, truth = nav
    for tool in nav_rig.tools:
        b = truth.bodies[tool.name]
        assert b.present.all() and b.cam_visible.all()
        p, q = b.interp(truth.cam_t_s)
        m_C = p[:, None] + np.einsum("nij,mj->nmi", so3.quat_to_rot_batch(q), tool.markers_T_m)
        for i, cam in enumerate(nav_rig.cameras):
            uv = project(cam, m_C.reshape(-1, 3)).reshape(b.cam_uv_px[:, i].shape)
            assert np.abs(uv - b.cam_uv_px[:, i]).max() < 0.05  # exposures fall on IMU instants


def test_stylus_pivots_about_its_fixed_tip(nav, nav_rig):
    _, truth = nav
    st = truth.bodies["Stylus"]
    tip = st.p_C + np.einsum("nij,j->ni", so3.quat_to_rot_batch(st.q_TC), nav_rig.tools[1].tip_T_m)
    assert np.allclose(tip, tip[0], atol=1e-12) and np.allclose(st.tip_C, tip)
    # it turns by tens of degrees about the tip (what a pivot calibration needs) ...
    ang = np.degrees([so3.angle_between(st.q_TC[0], q) for q in st.q_TC])
    assert ang.max() > 15.0
    # ... and its velocity is the derivative of its position (central differences)
    dt = np.diff(st.t_s)
    v_fd = np.diff(st.p_C, axis=0) / dt[:, None]
    assert np.abs(v_fd - 0.5 * (st.v_C[1:] + st.v_C[:-1])).max() < 1e-4
    # body rate from the attitude: Log(q_k^-1 q_k+1) / dt
    w_fd = np.array([so3.quat_log(so3.quat_mul(so3.quat_conj(a), b)) for a, b in zip(st.q_TC[:-1], st.q_TC[1:])]) / dt[:, None]
    assert np.abs(w_fd - 0.5 * (st.omega_T[1:] + st.omega_T[:-1])).max() < 1e-3


def test_reference_breathes_slowly_by_a_few_mm(nav_rig):
    from sim.trajectories import make_scenario
    traj = make_scenario("navigation", nav_rig, np.random.default_rng(3)).tools["Reference"]
    t = np.arange(0, 40.0, 0.004)
    k = traj(t)
    ref = type("R", (), dict(p_C=k.p_C, q_TC=k.q_BC, t_s=t))
    # velocity is the derivative of the position
    assert np.abs(np.diff(k.p_C, axis=0) / 0.004 - 0.5 * (k.v_C[1:] + k.v_C[:-1])).max() < 1e-6
    x = ref.p_C - ref.p_C.mean(axis=0)
    u, s, vt = np.linalg.svd(x, full_matrices=False)
    s1 = x @ vt[0]
    assert 3e-3 < s1.max() - s1.min() < 8e-3  # a few mm peak to peak, mostly along one direction
    assert s[1] < 0.05 * s[0]
    spec = np.abs(np.fft.rfft(s1))
    f = np.fft.rfftfreq(len(s1), np.median(np.diff(ref.t_s)))
    assert 0.2 <= f[np.argmax(spec)] <= 0.3
    ang = np.degrees([so3.angle_between(ref.q_TC[0], q) for q in ref.q_TC])
    assert ang.max() < 1.0


def test_tools_absent_from_other_scenarios_leave_the_stream_unchanged(nav_rig, thesis_rig):
    a, ta = SensorUnitSim(nav_rig, "freehand", 2).generate(3.0)
    b, _ = SensorUnitSim(thesis_rig, "freehand", 2).generate(3.0)
    assert a == b
    assert all(not x.present.any() for x in ta.bodies.values())
    # the navigation scenario on a rig without tools is the unit alone, free-hand
    c, tc = SensorUnitSim(thesis_rig, "navigation", 2).generate(3.0)
    assert c == b and tc.bodies == {}


def test_per_body_occlusion(nav_rig):
    occ = (Occlusion(1.0, 2.0, None, None, "Reference"), Occlusion(1.5, 2.5, (0,), (1,), "Stylus"))
    data, truth = SensorUnitSim(nav_rig, "navigation", 4, SimOptions.ideal(occlusions=occ)).generate(3.0)
    t = truth.cam_t_s - truth.cam_t_s[0] + (truth.cam_t_s[0] - 1.0)  # s since the start (1 s first stamp)
    ref, sty = truth.bodies["Reference"].cam_visible, truth.bodies["Stylus"].cam_visible
    win = (t >= 1.0) & (t < 2.0)
    assert not ref[win].any() and ref[~win].all()
    w2 = (t >= 1.5) & (t < 2.5)
    assert not sty[w2][:, 1, 0].any() and sty[w2][:, 0].all() and sty[~w2].all()
    assert truth.cam_visible.all()  # the Sensor Unit is not hidden by the tools' windows
    n = {(f.t_s, f.camera): len(f.blobs) for f in _cams(data)}
    assert min(n.values()) == 7 and max(n.values()) == 12
    assert parse_occlusion("1:2:all:all:Reference") == occ[0]
    assert parse_occlusion("1.5:2.5:0:1:Stylus") == occ[1]
    assert parse_occlusion("1:2:0").body is None


def test_capped_camera_keeps_the_largest_blobs(nav_rig):
    """A camera that reports at most 6 blobs keeps the nearest markers' (largest, brightest) ones.
    The rig reader refuses such a rig (tests/rig); the simulator shows why."""
    from fusion.camera import to_camera

    cams = tuple(replace(c, max_blobs=6) for c in nav_rig.cameras)
    rig = replace(nav_rig, cameras=cams)
    opt = SimOptions.ideal()
    data, truth = SensorUnitSim(rig, "navigation", 5, opt).generate(2.0)
    frames = _cams(data)
    assert {len(f.blobs) for f in frames} == {6}
    vis = np.concatenate([truth.cam_visible] + [b.cam_visible for b in truth.bodies.values()], axis=2)
    uv = _all_uv(truth)
    # depth of every marker from the truth poses, and the blob size the sensor ranks by
    poses = [(truth.interp(truth.cam_t_s), rig.unit.markers_B_m)]
    poses += [(truth.bodies[t.name].interp(truth.cam_t_s), t.markers_T_m) for t in rig.tools]
    m_C = np.concatenate([p[:, None] + np.einsum("nij,mj->nmi", so3.quat_to_rot_batch(q), m) for (p, q), m in poses],
                         axis=1)
    for j, f in enumerate(frames):
        kept = vis[j // 2, f.camera]
        assert kept.sum() == 6
        d = np.linalg.norm(f.xy()[:, None] - uv[j // 2, f.camera][None], axis=2)
        assert set(np.argmin(d, axis=1)) == set(np.nonzero(kept)[0])
        z = to_camera(rig.cameras[f.camera], m_C[j // 2])[:, 2]
        size = np.clip(np.rint(opt.blob_size_k_m / z), 0, 15)
        assert size[kept].min() >= size[~kept].max()
        assert sorted(b.size for b in f.blobs) == sorted(size[kept].astype(int).tolist())
    # the Reference is the farthest body: its blobs are the ones lost most
    share = {n: b.cam_visible.mean() for n, b in truth.bodies.items()}
    assert share["Reference"] < 0.1 < share["Stylus"]


def test_blobs_that_fall_on_each_other_merge(thesis_rig):
    """Two bodies whose markers project 2 px apart give one blob at the size-weighted centroid."""
    cm = CameraModel(thesis_rig, SimOptions.ideal(), np.random.default_rng(0))
    m = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0]])
    q = np.array([[1.0, 0.0, 0.0, 0.0]])
    kin_a = Kinematics(np.array([[0.0, 0.0, 1.0]]), np.zeros((1, 3)), np.zeros((1, 3)), q, np.zeros((1, 3)))
    kin_b = Kinematics(np.array([[0.0015, 0.0, 1.0]]), np.zeros((1, 3)), np.zeros((1, 3)), q, np.zeros((1, 3)))
    blobs, uv0, vis = cm.observe_bodies(np.zeros(1), [BodyView(None, m, kin_a), BodyView("B", m, kin_b)])
    assert len(blobs[0][0]) == 3  # 6 markers, 3 pairs 2 px apart
    assert not vis[0].any() and not vis[1].any()
    xy = np.array(sorted((x, y) for x, y, _ in blobs[0][0]))
    want = np.array(sorted(map(tuple, (0.5 * (uv0[0][0, 0] + uv0[1][0, 0])).tolist())))
    assert np.abs(xy - want).max() < 0.07  # equal sizes: the midpoint (1/16 px rounding)
    # 3 cm apart: no merge
    kin_c = replace(kin_b, p_C=np.array([[0.03, 0.0, 1.0]]))
    blobs, _, vis = cm.observe_bodies(np.zeros(1), [BodyView(None, m, kin_a), BodyView("B", m, kin_c)])
    assert len(blobs[0][0]) == 6 and vis[0].all() and vis[1].all()


def test_truth_csv_per_body(nav, nav_rig, tmp_path):
    _, truth = nav
    paths = truth.to_csv(tmp_path / "truth.csv")
    assert [p.name for p in paths] == ["truth.csv", "truth.Reference.csv", "truth.Stylus.csv"]
    assert (tmp_path / "truth.csv").read_text().splitlines()[0] == ",".join(TRUTH_COLUMNS)
    unit = read_truth_csv(tmp_path / "truth.csv")
    assert np.allclose(unit.p_C, truth.p_C, atol=1e-9)
    ref = read_body_csv(body_csv_path(tmp_path / "truth.csv", "Reference"))
    assert ref.name == "Reference" and ref.tip_C is None
    assert paths[1].read_text().splitlines()[0] == ",".join(BODY_COLUMNS)
    st = read_body_csv(paths[2])
    assert paths[2].read_text().splitlines()[0] == ",".join(BODY_COLUMNS + TIP_COLUMNS)
    assert np.allclose(st.p_C, truth.bodies["Stylus"].p_C, atol=1e-8)
    assert np.allclose(st.tip_C, truth.bodies["Stylus"].tip_C, atol=1e-8)
    with pytest.raises(ValueError, match="body truth CSV"):
        read_body_csv(tmp_path / "truth.csv")
