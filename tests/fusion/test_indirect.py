"""Indirect RIEKF: 3D marker positions (triangulated elsewhere) as measurements."""
from __future__ import annotations

import numpy as np
import pytest
from _fusion_sample import SAMPLE, TRUTH, associate_nearest, read_inputs, read_truth, run_on_sample
from _fusion_traj import Trajectory, offset_state, simulate

from fusion import so3
from fusion.indirect import IndirectRIEKF
from fusion.params import FilterParams
from fusion.types import ImuSample


def _run_points(f, data, sigma_m: float, rng):
    """Feed true marker positions plus isotropic noise ``sigma_m`` once per exposure."""
    m_B = f.markers_B_m
    done = set()
    for ev in data.events:
        if isinstance(ev, ImuSample):
            f.propagate(ev)
        elif ev[1] not in done:
            done.add(ev[1])
            x = data.truth_at(ev[1])
            m_C = x.p_C + m_B @ so3.quat_to_rot(x.q_BC).T
            m_C = m_C + rng.normal(0, sigma_m, m_C.shape) if sigma_m else m_C
            cov = np.repeat((max(sigma_m, 2e-4) ** 2 * np.eye(3))[None], len(m_B), axis=0)
            rep = f.correct_points(ev[1], m_C, cov, np.arange(len(m_B)))
            assert rep.n_used == len(m_B) and rep.dof == 3 * len(m_B) and rep.camera == -1


def test_converges_from_offset_on_noise_free_points(thesis_rig):
    rng = np.random.default_rng(4)
    data = simulate(thesis_rig, Trajectory.random(rng), 8.0)
    f = IndirectRIEKF(thesis_rig, FilterParams.from_rig(thesis_rig))
    assert f.measurement == "points"
    f.initialize(data.t_imu[0], offset_state(data.truth[0]))
    _run_points(f, data, 0.0, rng)
    x, s = data.truth[-1], f.state
    assert np.linalg.norm(s.p_C - x.p_C) < 5e-5
    assert np.degrees(so3.angle_between(s.q_BC, x.q_BC)) < 0.005
    assert np.linalg.norm(s.w_b_B_rad_s - x.w_b_B_rad_s) < 1e-4


def test_nis_matches_point_noise(thesis_rig):
    rng = np.random.default_rng(6)
    data = simulate(thesis_rig, Trajectory.random(rng), 3.0, rng=rng, imu_noise=True)
    f = IndirectRIEKF(thesis_rig, FilterParams.from_rig(thesis_rig))
    f.initialize(data.t_imu[0], data.truth[0])
    nis = []
    orig = f.correct_points

    def spy(*a, **k):
        r = orig(*a, **k)
        nis.append(r.nis / r.dof)
        return r

    f.correct_points = spy
    _run_points(f, data, 1e-3, rng)
    assert 0.8 < np.mean(nis[10:]) < 1.2


def test_rejects_bad_points(thesis_rig):
    f = IndirectRIEKF(thesis_rig, FilterParams.from_rig(thesis_rig))
    x = simulate(thesis_rig, Trajectory.random(np.random.default_rng(0)), 0.0).truth[0]
    f.initialize(0.0, x)
    m_C, _ = f.predict_points()
    m_C[1] = np.nan
    rep = f.correct_points(0.0, m_C[:2], np.repeat(1e-6 * np.eye(3)[None], 2, axis=0), [0, 1])
    assert rep.n_used == 1 and rep.n_rejected == 1
    with pytest.raises(ValueError):
        f.correct_points(0.0, m_C[:2], np.zeros((1, 3, 3)), [0, 1])



def test_unusable_point_first_gives_the_update_of_the_others(thesis_rig):
    """A non-finite point before usable ones: their rows, residuals and covariance blocks are packed
    into place, so the update equals the one given the usable points alone."""
    x = simulate(thesis_rig, Trajectory.random(np.random.default_rng(0)), 0.0).truth[0]
    rng = np.random.default_rng(1)
    filters = [IndirectRIEKF(thesis_rig, FilterParams.from_rig(thesis_rig)) for _ in range(2)]
    for f in filters:
        f.initialize(0.0, x)
    m_C, _ = filters[0].predict_points()
    m_C = m_C[:3] + rng.normal(0.0, 1e-3, (3, 3))
    A = rng.normal(size=(3, 3, 3)) * 1e-3
    cov = A @ A.transpose(0, 2, 1) + 1e-7 * np.eye(3)
    bad = m_C.copy()
    bad[0, 1] = np.nan
    r_all = filters[0].correct_points(0.0, bad, cov, [0, 1, 2])
    r_two = filters[1].correct_points(0.0, m_C[1:], cov[1:], [1, 2])
    assert (r_all.n_used, r_all.n_rejected) == (2, 1) and r_two.n_used == 2
    assert r_all.nis == pytest.approx(r_two.nis, rel=1e-12)
    np.testing.assert_allclose(filters[0].P, filters[1].P, rtol=1e-12, atol=1e-20)
    a, b = filters[0].state, filters[1].state
    for name in ("p_C", "v_C", "q_BC"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-15)

def triangulated_points(sigma_px: float):
    """Per exposure: associate each camera's blobs to the predicted markers, triangulate the
    markers seen by both cameras (``fusion.stereo.triangulate``, Gauss-Newton refined, with its
    first-order covariance from the pixel noise)."""
    from fusion.stereo import triangulate

    def measure(filt, exposure):
        n = len(filt.markers_B_m)
        views, cams = [], []
        for ob in exposure:
            uv = np.full((n, 2), np.nan)
            uv_pred, _, _ = filt.predict_markers(ob.camera)
            r, c = associate_nearest(ob.uv_px, uv_pred)
            uv[c] = ob.uv_px[r]
            views.append(uv)
            cams.append(filt.cameras[ob.camera])
        if len(views) < 2:
            return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0, int)
        both = np.all([np.isfinite(v).all(axis=1) for v in views], axis=0)
        idx = np.nonzero(both)[0]
        if len(idx) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3, 3)), idx
        tri = triangulate(cams, [v[idx] for v in views], sigma_px=sigma_px)
        return tri.X_C, tri.cov_C, idx

    return measure


@pytest.fixture(scope="module")
def sample(shared_dir, thesis_rig):
    return read_inputs(shared_dir / SAMPLE, thesis_rig), read_truth(shared_dir / TRUTH)


def test_sample_recording_triangulated(sample, thesis_rig):
    f = IndirectRIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    r = run_on_sample(f, *sample, point_measurements=triangulated_points(0.5))
    print("indirect RIEKF sigma_px=0.5:", r)
    assert r["pos_rmse_mm"] < 0.8 and r["att_rmse_deg"] < 0.2
    assert 0.4 < r["nis_per_dof"] < 1.0
