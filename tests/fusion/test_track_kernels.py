"""The tracker's compiled glue (:mod:`fusion._track_kernels`) against the filter methods it fuses.

Each fused call must give the numbers of the calls it replaces, bit for bit (the same kernels in
the same order): ``propagate_pose`` = ``propagate`` + ``state`` + ``pose_covariance``; ``gate_blobs``
= ``gating`` + :func:`fusion.association.associate`; ``post_fit_ss`` = the residual of
``predict_markers``. Run on every direct filter over a simulated run with sub-steps, a gap, samples
out of order and frames between samples.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _fusion_traj import Trajectory, offset_state, simulate

from fusion._layout import N_POSE_OUT
from fusion._nav_kernels import residual_ss
from fusion.association import associate
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.riekf import RIEKF
from fusion.types import Estimate, ImuSample, LossReason, TrackStatus, make_estimate


def _run(rig, seed=3, seconds=0.5):
    rng = np.random.default_rng(seed)
    data = simulate(rig, Trajectory.random(rng), seconds, rng=rng, imu_noise=True, bias_walk=True, sigma_px=0.4)
    x0 = offset_state(data.truth[0], dp=(0.004, -0.003, 0.002), dth_deg=(1.0, -0.5, 0.8))
    return data, x0


def _events(data):
    """The events with a gap (80 ms of samples left out), a repeated and an out-of-order sample."""
    ev = list(data.events)
    imu_i = [i for i, e in enumerate(ev) if isinstance(e, ImuSample)]
    out = []
    for k, e in enumerate(ev):
        if isinstance(e, ImuSample) and imu_i[40] <= k < imu_i[60]:
            continue  # 80 ms without samples: sub-steps
        out.append(e)
        if k == imu_i[70]:
            out.append(e)  # the same sample again (held only)
            out.append(ev[imu_i[69]])  # an older one (out of order)
    return out


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_fused_calls_give_the_numbers_of_the_calls_they_replace(thesis_rig, F):
    data, x0 = _run(thesis_rig)
    a, b = F(thesis_rig), F(thesis_rig)
    t0 = data.events[0].t_s
    a.initialize(t0, x0.copy())
    b.initialize(t0, x0.copy())
    n_imu = n_gate = n_fit = n_unmatched = 0
    out = np.empty(N_POSE_OUT)
    gate = 13.8
    for e in _events(data):
        if isinstance(e, ImuSample):
            ra = a.propagate(e)
            rb = b.propagate_pose(e, out)
            assert ra == rb
            s = a.state
            np.testing.assert_array_equal(out[:16], np.r_[s.p_C, s.v_C, s.q_BC, s.a_b_B_m_s2, s.w_b_B_rad_s])
            np.testing.assert_array_equal(out[16:].reshape(6, 6), a.pose_covariance())
            assert (a.t_s, a.n_predict, a.n_out_of_order, a.n_gaps) == (b.t_s, b.n_predict, b.n_out_of_order, b.n_gaps)
            n_imu += 1
            continue
        _, t, cam, uv, idx = e
        t = t + 0.001 * (n_gate % 2)  # every other frame between two samples (the blobs are the same)
        uv = np.ascontiguousarray(uv, dtype=float)
        # spurious blobs near two markers make some frames ambiguous (the matching's slow path)
        extra = uv[:2] + np.array([[1.5, -1.0], [0.8, 0.6]]) if n_gate % 4 == 0 else np.zeros((0, 2))
        blobs = np.ascontiguousarray(np.r_[uv, extra])
        a.propagate_to(t)
        b.propagate_to(t)
        uv_pred, Hp, depth, S = a.gating(cam)
        ref = associate(blobs, uv_pred, S, gate_d2=gate, valid=depth > a.params.min_depth_m)
        d2, matching, spd, bi, mj, rej, dv = b.gate_blobs(cam, blobs, gate)
        assert spd
        uv_b, Hp_b = b.gating_rows()
        np.testing.assert_array_equal(uv_b, uv_pred)
        np.testing.assert_array_equal(Hp_b, Hp)
        if matching:
            for x, y in zip((bi, mj, rej, dv), ref):
                np.testing.assert_array_equal(x, y)
        else:
            n_unmatched += 1
        n_gate += 1
        if len(ref.blob_idx) == 0:
            continue
        ra = a.correct(t, cam, blobs[ref.blob_idx], ref.marker_idx)
        rb = b.correct(t, cam, blobs[ref.blob_idx], ref.marker_idx)
        assert ra == rb
        if ra.n_used:
            uv_post, _, dep = a.predict_markers(cam)
            want = residual_ss(blobs[ref.blob_idx], uv_post, ref.marker_idx.astype(np.int64), dep,
                               1e3 / thesis_rig.cameras[cam].fx)
            assert b.post_fit_ss(cam, blobs[ref.blob_idx], ref.marker_idx) == want
            n_fit += 1
        np.testing.assert_array_equal(a._buf, b._buf)
    assert n_imu > 100 and n_gate > 20 and n_fit > 20 and n_unmatched > 0
    assert b.n_out_of_order > 0


def test_make_estimate_is_the_dataclass():
    p, q, P = np.arange(3.0), np.array([1.0, 0, 0, 0]), np.eye(6)
    args = (1.5, p, q, p + 1, p + 2, p + 3, P, TrackStatus.COASTING, 2.5, (4, 3), 14, LossReason.UNCERTAINTY,
            "riekf", "unit", (), (), "ref")
    e = make_estimate(*args)
    ref = Estimate(*args[:10], nis_dof=14, loss_reason=LossReason.UNCERTAINTY, filter="riekf", body="unit",
                   reference="ref")
    for f in dataclasses.fields(Estimate):
        va, vb = getattr(e, f.name), getattr(ref, f.name)
        if isinstance(va, np.ndarray):
            assert va is vb
        else:
            assert va == vb, f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        e.t_s = 2.0
    assert dataclasses.replace(e, nis=1.0).nis == 1.0 and e.extra == {} and e.extra is not make_estimate(*args).extra


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_gated_correction_gives_the_bits_of_the_correction_that_recomputes_the_rows(thesis_rig, F):
    """``correct_post_fit_gated`` (the pixel rows of the frame's ``gate_blobs``) against
    ``correct_post_fit`` (the rows computed again) after the same gating: the same results and the same
    state to the bit, also when the pixel noise changed between the gating and the correction, for a
    blob behind nothing (non-finite), a marker subset out of order, and an index used twice."""
    from fusion import _track_kernels as tk

    data, x0 = _run(thesis_rig, seed=5)
    b, c = F(thesis_rig), F(thesis_rig)
    t0 = data.events[0].t_s
    b.initialize(t0, x0.copy())
    c.initialize(t0, x0.copy())
    n_used = n_frames = n_refused = 0
    for e in _events(data):
        if isinstance(e, ImuSample):
            b.propagate(e)
            c.propagate(e)
            continue
        _, t, cam, uv, idx = e
        b.propagate_to(t)
        c.propagate_to(t)
        blobs = np.ascontiguousarray(uv, dtype=float)
        rb = b.gate_blobs(cam, blobs, 13.8)
        rc = c.gate_blobs(cam, blobs, 13.8)
        assert all(np.array_equal(x, y) for x, y in zip(rb, rc))
        k = n_frames % 5
        mj = np.ascontiguousarray(idx[::-1] if k == 1 else idx, dtype=np.int64)  # out of order
        uvk = np.ascontiguousarray(blobs[::-1] if k == 1 else blobs)
        if k == 2:
            uvk[0] = np.nan  # not usable: left out
        if k == 3:
            mj = np.r_[mj[:-1], mj[0]].astype(np.int64)  # a marker twice: refused (-2)
        r_px = b._r_px * (1.44 if k == 4 else 1.0)  # a new pixel noise since the gating
        got = []
        for f, fn in ((b, tk.correct_post_fit), (c, tk.correct_post_fit_gated)):
            got.append(fn(f._spec, f._buf, f._cfg, f._cams, cam, f.markers_B_m, mj, uvk, f._Hs_ws, f._y_ws,
                          f._uvh_ws, f._depth_ws, r_px, np.zeros((0, 0)), f._ws_upd, 1e3 / thesis_rig.cameras[cam].fx))
        np.testing.assert_array_equal(np.array(got[0], dtype=float), np.array(got[1], dtype=float))
        np.testing.assert_array_equal(b._buf, c._buf)
        n_used += got[0][0] > 0
        n_refused += got[0][0] == -2
        n_frames += 1
    assert n_frames > 20 and n_used >= 0.7 * n_frames and n_refused >= n_frames // 5


def test_gated_correction_refuses_workspaces_too_small(thesis_rig):
    from fusion import _track_kernels as tk

    f = RIEKF(thesis_rig)
    data, x0 = _run(thesis_rig)
    f.initialize(data.events[0].t_s, x0.copy())
    uv = np.ascontiguousarray(f.measure(f.state, 0))
    f.gate_blobs(0, uv, 13.8)
    idx = np.arange(4, dtype=np.int64)
    before = f._buf.copy()
    for ws, Hs in ((np.zeros(20), f._Hs_ws), (f._ws_upd, np.zeros((4, 6)))):
        r = tk.correct_post_fit_gated(f._spec, f._buf, f._cfg, f._cams, 0, f.markers_B_m, idx, uv, Hs, f._y_ws,
                                      f._uvh_ws, f._depth_ws, f._r_px, np.zeros((0, 0)), ws, 2.0)
        assert r[0] == -2
    np.testing.assert_array_equal(f._buf, before)
    r = tk.correct_post_fit_gated(f._spec, f._buf, f._cfg, f._cams, 0, f.markers_B_m, idx, uv, f._Hs_ws, f._y_ws,
                                  f._uvh_ws, f._depth_ws, f._r_px, np.zeros((0, 0)), f._ws_upd, 2.0)
    assert r[0] == 4 and r[1] == pytest.approx(0.0, abs=1e-9)  # the blobs are the prediction: no innovation
