"""Model correspondence and the optical tracker on synthetic frames, the simulator and the shared sample."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fusion import camera, optical, so3
from fusion.types import CameraObservation, TrackStatus

R_FACING = so3.quat_to_rot(np.array([0.0, 1.0, 0.0, 0.0]))  # tool facing the cameras (as in the sample)


def random_pose(rng, rig, z=(0.6, 1.2)):
    """A body pose in the working volume with every marker inside both images."""
    while True:
        p = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.08, 0.08), rng.uniform(*z)])
        R = so3.exp(rng.normal(scale=0.25, size=3)) @ R_FACING
        X = rig.unit.markers_B_m @ R.T + p
        if all(np.all(camera.in_image(c, camera.project(c, X), 5.0)) for c in rig.cameras):
            return p, R


def exposure(rig, p, R, rng, sigma=0.3, rounded=True, t_s=10.0, drop=None, extra=None):
    """Camera observations of the markers at the body pose (noise, whole pixels, shuffled)."""
    X = rig.unit.markers_B_m @ R.T + p
    out = []
    for i, c in enumerate(rig.cameras):
        uv = camera.project(c, X) + rng.normal(scale=sigma, size=(len(X), 2))
        if rounded:
            uv = np.round(uv)
        if drop is not None and i in drop:
            uv = np.delete(uv, drop[i], axis=0)
        if extra is not None and i in extra:
            uv = np.vstack([uv, extra[i]])
        out.append(CameraObservation(t_s, i, uv[rng.permutation(len(uv))]))
    return out


def _err(res, p, R):
    return np.linalg.norm(res.p_C - p), so3.angle_between(res.q_BC, so3.rot_to_quat(R))


# ---------------------------------------------------------------------------------------------
# model correspondence


@pytest.mark.parametrize("seed", range(5))
def test_label_points_shuffled_missing_spurious(thesis_rig, seed):
    rng = np.random.default_rng(seed)
    M = thesis_rig.unit.markers_M_m
    R = so3.exp(rng.normal(size=3))
    t = np.array([0.0, 0.0, 0.9])
    P = M @ R.T + t + rng.normal(scale=0.0005, size=M.shape)
    perm = rng.permutation(4)
    lab = optical.label_points(P[perm], M)
    assert lab.ok and lab.n_markers == 4
    assert np.array_equal(perm[lab.point_idx], lab.marker_idx)
    assert so3.angle_between(so3.rot_to_quat(lab.R), so3.rot_to_quat(R)) < np.radians(1)
    # one spurious point near the tool
    Ps = np.vstack([P[perm], t + [0.03, 0.02, 0.01]])
    lab = optical.label_points(Ps, M)
    assert lab.ok and lab.n_markers == 4 and 4 not in lab.point_idx.tolist()
    assert np.array_equal(perm[lab.point_idx], lab.marker_idx)
    # one missing marker (not marker 2: markers 1, 3, 4 are a near-isosceles triangle, below)
    gone = [0, 2, 3][seed % 3]
    keep = [i for i in perm if i != gone]
    lab = optical.label_points(np.vstack([P[keep], t + [0.03, 0.02, 0.01]]), M)
    assert lab.ok and lab.n_markers == 3
    assert np.array_equal(np.array(keep)[lab.point_idx], lab.marker_idx)


def test_near_isosceles_subset_is_ambiguous_unless_a_prior_decides(thesis_rig):
    M = thesis_rig.unit.markers_M_m
    d = np.linalg.norm(M[:, None] - M[None], axis=2)
    assert abs(d[0, 2] - d[2, 3]) < 0.002  # the model's near-symmetry (154.5 and 153.0 mm)
    rng = np.random.default_rng(7)
    R = so3.exp(np.array([0.2, -0.1, 0.3]))
    P = M @ R.T + [0.0, 0.0, 0.9] + rng.normal(scale=0.0004, size=M.shape)
    lab = optical.label_points(P[[0, 2, 3]], M)
    assert not lab.ok and "ambiguous" in lab.reason
    lab = optical.label_points(P[[0, 2, 3]], M, prior_R=so3.exp(np.array([0.25, -0.1, 0.3])))
    assert lab.ok and lab.marker_idx.tolist() == [0, 2, 3] and lab.point_idx.tolist() == [0, 1, 2]


def test_label_points_rejects_a_wrong_model(thesis_rig):
    M = thesis_rig.unit.markers_M_m
    P = (1.08 * M) + [0.0, 0.0, 0.9]  # 8 % too large: no rigid motion fits
    lab = optical.label_points(P, M)
    assert not lab.ok and "mm" in lab.reason
    lab = optical.label_points(P[:2], M)
    assert not lab.ok and "only 2" in lab.reason
    assert optical.label_points(P, M, dist_tol_m=0.05, rms_max_m=0.02).ok  # loosened, it fits


def test_candidates_contain_the_truth_and_prune(thesis_rig):
    M = thesis_rig.unit.markers_M_m
    c = optical.candidate_labellings(M[[2, 0, 3, 1]], M, max_missing=0)
    assert (1, 3, 0, 2) in c
    assert len(c) < 24 // 4  # distance consistency prunes most of the 24 permutations


# ---------------------------------------------------------------------------------------------
# pose pieces


def test_reprojection_jacobian_left_perturbation(thesis_rig):
    cam = thesis_rig.cameras[1]
    mB = thesis_rig.unit.markers_B_m
    p = np.array([0.02, -0.01, 0.9])
    R = so3.exp(np.array([0.1, 0.2, -0.1])) @ R_FACING
    uv, J, _ = optical.reprojection_jacobian(cam, mB, p, R)
    h = 1e-7
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        up = camera.project(cam, mB @ (so3.exp(d[3:]) @ R).T + p + d[:3])
        um = camera.project(cam, mB @ (so3.exp(-d[3:]) @ R).T + p - d[:3])
        assert np.allclose(J[:, :, k], (up - um) / (2 * h), rtol=1e-5, atol=1e-2)


def test_marker_to_body(thesis_rig):
    u = thesis_rig.unit
    R_BC = so3.exp(np.array([0.3, -0.2, 0.1]))
    p_C = np.array([0.01, 0.02, 0.8])
    R_MC = R_BC @ u.R_MB
    t_MC = p_C + R_BC @ u.d_B_m
    assert np.allclose(u.markers_M_m @ R_MC.T + t_MC, u.markers_B_m @ R_BC.T + p_C)
    p, R = optical.marker_to_body(u, R_MC, t_MC)
    assert np.allclose(p, p_C) and np.allclose(R, R_BC)


# ---------------------------------------------------------------------------------------------
# the tracker


def test_tracker_accuracy_on_synthetic_frames(thesis_rig):
    rng = np.random.default_rng(11)
    tr = optical.OpticalTracker(thesis_rig, use_prior=False)
    ep, ea = [], []
    for _ in range(40):
        p, R = random_pose(rng, thesis_rig)
        res = tr.process(exposure(thesis_rig, p, R, rng))
        assert res.ok, res.reason
        assert res.n_markers == 4 and res.n_blobs == 8
        e_p, e_a = _err(res, p, R)
        ep.append(e_p)
        ea.append(e_a)
        # every blob got its marker
        for cam_i, (bi, mj) in enumerate(res.labels):
            assert len(bi) == 4
    ep, ea = np.array(ep), np.degrees(ea)
    assert np.sqrt(np.mean(ep ** 2)) < 1.5e-3 and ep.max() < 4e-3
    assert np.sqrt(np.mean(ea ** 2)) < 0.8 and ea.max() < 2.0
    # the output is the body (IMU) pose, not the marker frame, which is 12 mm and 5.8 deg away
    u = thesis_rig.unit
    assert np.linalg.norm(u.d_B_m) > 0.01 and np.degrees(so3.angle_between(u.q_MB_wxyz, [1, 0, 0, 0])) > 5


def test_angle_between_resolves_small_angles():
    """``so3.angle_between`` resolves 1e-9 rad (``2 atan2(|vec|, |w|)``; the arccos of the dot product it
    used before could not resolve less than ~2e-8 rad: the flaky tolerance below)."""
    q = so3.rot_to_quat(so3.exp(np.array([0.3, -0.2, 0.1])))
    dq = so3.rot_to_quat(so3.exp(np.array([1e-9, 0.0, 0.0])))
    assert abs(so3.angle_between(q, so3.quat_mul(q, dq)) - 1e-9) < 1e-13


def test_refinement_beats_triangulate_then_align_and_methods_agree(thesis_rig):
    rng = np.random.default_rng(12)
    trs = {name: optical.OpticalTracker(thesis_rig, method=name, refine=False, use_prior=False)
           for name in ("umeyama", "horn", "walker")}
    ref = optical.OpticalTracker(thesis_rig, refine=True, use_prior=False)
    e_ao, e_gn = [], []
    for _ in range(40):
        p, R = random_pose(rng, thesis_rig)
        obs = exposure(thesis_rig, p, R, rng)
        outs = {k: t.process(obs) for k, t in trs.items()}
        for o in outs.values():
            assert np.allclose(o.p_C, outs["umeyama"].p_C, atol=1e-9)
            assert so3.angle_between(o.q_BC, outs["umeyama"].q_BC) < 1e-8
        r = ref.process(obs)
        e_ao.append(_err(outs["umeyama"], p, R))
        e_gn.append(_err(r, p, R))
        assert r.residual_px <= outs["umeyama"].residual_px + 1e-9  # it minimises the reprojection error
    e_ao, e_gn = np.array(e_ao), np.array(e_gn)
    assert np.mean(e_gn[:, 0] ** 2) < np.mean(e_ao[:, 0] ** 2)
    assert np.mean(e_gn[:, 1] ** 2) < np.mean(e_ao[:, 1] ** 2)


def test_covariance_matches_monte_carlo(thesis_rig):
    rng = np.random.default_rng(13)
    p, R = random_pose(rng, thesis_rig, z=(0.9, 1.0))
    tr = optical.OpticalTracker(thesis_rig, sigma_px=0.3, use_prior=False)
    E, P = [], None
    for _ in range(250):
        res = tr.process(exposure(thesis_rig, p, R, rng, sigma=0.3, rounded=False))
        E.append(np.r_[res.p_C - p, so3.log(res.R_BC @ R.T)])  # left error, like P_pose
        P = res.P_pose
    E = np.array(E)
    C = np.cov(E.T)
    w, V = np.linalg.eigh(P)
    ratio = np.diag(V.T @ C @ V) / w
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio
    nees = np.einsum("ni,ij,nj->n", E, np.linalg.inv(P), E).mean()
    assert 5.4 < nees < 6.6
    # a wrong sign convention for dtheta would show as a large NEES: check that it can fail
    E2 = E * np.r_[np.ones(3), -np.ones(3)]
    assert np.einsum("ni,ij,nj->n", E2, np.linalg.inv(P), E2).mean() > 7.0


def test_tracker_with_missing_and_spurious_blobs(thesis_rig):
    rng = np.random.default_rng(14)
    tr = optical.OpticalTracker(thesis_rig, use_prior=False)
    for k in range(10):
        p, R = random_pose(rng, thesis_rig)
        drop = {1: [0]} if k % 2 else {0: [3]}
        res = tr.process(exposure(thesis_rig, p, R, rng, drop=drop, extra={0: [[30.0, 700.0]], 1: [[900.0, 40.0]]}))
        assert res.ok, res.reason
        e_p, e_a = _err(res, p, R)
        assert e_p < 4e-3 and np.degrees(e_a) < 2.0
        assert res.n_markers == 4 and res.n_blobs == 7  # the marker seen once still counts in the refinement


def test_tracker_failure_reasons(thesis_rig):
    rng = np.random.default_rng(15)
    tr = optical.OpticalTracker(thesis_rig)
    assert not tr.process([]).ok
    empty = [CameraObservation(1.0, 0, np.zeros((0, 2))), CameraObservation(1.0, 1, np.zeros((0, 2)))]
    r = tr.process(empty)
    assert not r.ok and "fewer than 3 blobs" in r.reason
    p, R = random_pose(rng, thesis_rig)
    r = tr.process(exposure(thesis_rig, p, R, rng, drop={0: [0, 1], 1: [0, 1]}))
    assert not r.ok and "fewer than 3" in r.reason
    # a rig whose marker model is wrong by 8 %: no labelling fits
    u = replace(thesis_rig.unit, markers_M_m=1.08 * thesis_rig.unit.markers_M_m)
    bad = replace(thesis_rig, sensor_units=(u,))
    r = optical.OpticalTracker(bad).process(exposure(thesis_rig, p, R, rng))
    assert not r.ok and "mm" in r.reason
    est = tr.to_estimate(r)
    assert est.status == TrackStatus.LOST
    with pytest.raises(ValueError, match="unknown"):
        optical.OpticalTracker(thesis_rig, method="arun")


def test_group_exposures_and_estimates(thesis_rig):
    rng = np.random.default_rng(16)
    p, R = random_pose(rng, thesis_rig)
    v = np.array([0.1, 0.0, -0.05])
    obs = []
    for k in range(3):
        obs += exposure(thesis_rig, p + v * 0.02 * k, R, rng, sigma=0.0, rounded=False, t_s=5.0 + 0.02 * k)
    groups = optical.group_exposures(obs[::-1])
    assert [len(g) for g in groups] == [2, 2, 2] and groups[0][0].t_s == 5.0
    tr = optical.OpticalTracker(thesis_rig)
    poses = tr.process_stream(obs)
    est = tr.to_estimate(poses[2], poses[1])
    assert est.status == TrackStatus.TRACKING and np.allclose(est.v_C, v, atol=1e-6)
    assert est.P_pose.shape == (6, 6) and np.all(np.linalg.eigvalsh(est.P_pose) > 0)


# ---------------------------------------------------------------------------------------------
# the simulator and the independent sample


def _rmse(poses, p_true, q_true):
    ep = np.array([r.p_C for r in poses]) - p_true
    ea = np.array([so3.angle_between(r.q_BC, q) for r, q in zip(poses, q_true)])
    return np.sqrt(np.mean(np.sum(ep ** 2, axis=1))), np.degrees(np.sqrt(np.mean(ea ** 2)))


def test_tracker_on_simulator_with_spurious_blobs_and_occlusion(thesis_rig):
    sim = pytest.importorskip("sim.sensor_unit")
    from pipeline.inputs import to_inputs
    from sensor.decoder import decode_bytes
    from sim.options import SimOptions, parse_occlusion

    opts = SimOptions(spurious_prob=0.4, occlusions=(parse_occlusion("1:2:1"), parse_occlusion("2.5:3:2:0")))
    data, truth = sim.SensorUnitSim(thesis_rig, "freehand", seed=3, options=opts).generate(4.0)
    frames, _ = decode_bytes(data)
    obs = [o for o in to_inputs(frames, thesis_rig) if isinstance(o, CameraObservation)]
    poses = optical.OpticalTracker(thesis_rig).process_stream(obs)
    ok = [r for r in poses if r.ok]
    assert len(ok) >= 0.97 * len(poses)
    p, q = truth.interp(np.array([r.t_s for r in ok]))
    rmse_p, rmse_a = _rmse(ok, p, q)
    assert rmse_p < 1.5e-3 and rmse_a < 1.0
    worst = max(np.linalg.norm(r.p_C - pt) for r, pt in zip(ok, p))
    assert worst < 5e-3  # no frame took a reflection for a marker


def test_tracker_on_the_independent_sample(shared_dir, thesis_rig):
    """The shared recording from another simulator (0.3 px noise, whole pixels): the first 6 s.

    Measured on the whole 20 s: 0.62 mm / 0.44 deg with the refinement, 0.80 mm /
    0.64 deg triangulate-then-align; the README's optical tracker: about 2.3 mm / 0.8 deg.
    """
    decoder = pytest.importorskip("sensor.decoder")
    from pipeline.inputs import to_inputs

    path = shared_dir / "samples" / "freehand-20s.bin"
    frames, stats = decoder.decode_bytes(Path(path).read_bytes())
    obs = [o for o in to_inputs(frames, thesis_rig) if isinstance(o, CameraObservation)]
    t0 = obs[0].t_s
    obs = [o for o in obs if o.t_s < t0 + 6.0]
    poses = optical.OpticalTracker(thesis_rig).process_stream(obs)
    assert all(r.ok for r in poses), {r.reason for r in poses if not r.ok}
    truth = np.loadtxt(shared_dir / "samples" / "freehand-20s.truth.csv", delimiter=",", skiprows=1)
    t = np.array([r.t_s for r in poses])
    i = np.searchsorted(truth[:, 0], t)
    assert np.allclose(truth[i, 0], t, atol=1e-6)  # camera instants are IMU instants
    rmse_p, rmse_a = _rmse(poses, truth[i, 1:4], truth[i, 4:8])
    assert rmse_p < 1.2e-3 and rmse_a < 0.7
    # and the covariance is honest on someone else's data (sigma 0.5 px vs about 0.42 px true)
    E = np.array([np.r_[r.p_C - pt, so3.log(r.R_BC @ so3.quat_to_rot(qt).T)]
                  for r, pt, qt in zip(poses, truth[i, 1:4], truth[i, 4:8])])
    nees = np.mean([e @ np.linalg.solve(r.P_pose, e) for e, r in zip(E, poses)])
    assert 2.5 < nees < 7.0


def test_tracker_with_three_cameras(thesis_rig):
    """A third camera (above, looking down) joins the refinement through re-association."""
    c0, c1 = thesis_rig.cameras
    R2 = so3.exp(np.array([0.3, 0.0, 0.0]))
    c2 = replace(c1, name="top", R_Ci_C=R2, t_Ci_C_m=-R2 @ np.array([0.15, -0.3, 0.0]))
    rig3 = replace(thesis_rig, cameras=(c0, c1, c2))
    rng = np.random.default_rng(17)
    tr2 = optical.OpticalTracker(thesis_rig, use_prior=False)
    tr3 = optical.OpticalTracker(rig3, use_prior=False)
    P2 = P3 = None
    for _ in range(5):
        p, R = random_pose(rng, rig3)
        obs = exposure(rig3, p, R, rng)
        r3 = tr3.process(obs)
        assert r3.ok and r3.n_blobs == 12
        e_p, e_a = _err(r3, p, R)
        assert e_p < 3e-3 and np.degrees(e_a) < 1.5
        # camera 0 blind: the pair (1, 2) carries the stereo step
        r = tr3.process([CameraObservation(o.t_s, o.camera, o.uv_px[:0] if o.camera == 0 else o.uv_px) for o in obs])
        assert r.ok and r.extra["pair"] == (1, 2) and r.n_blobs == 8
        P3 = r3.P_pose
        P2 = tr2.process(obs[:2]).P_pose
    assert np.trace(P3) < np.trace(P2)  # a third view can only add information
