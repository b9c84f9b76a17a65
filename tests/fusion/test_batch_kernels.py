"""The replay's compiled IMU run (:mod:`fusion._batch_kernels`) against the per-sample calls it
replaces, and against itself interpreted (``NUMBA_DISABLE_JIT=1``).

:func:`imu_run` must give, sample for sample, the rows of :meth:`InertialFilter.propagate_pose`
(the same kernels: bit for bit), the snapshots the roll-back would take, and stop where the
per-sample path would do something else: a camera frame, a gap, a repeated or out-of-order sample,
a non-finite one, and the sample at which :meth:`fusion.track.Track.update_status` changes the
status (that one propagated, its row written, ``pending``).
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _fusion_traj import Trajectory, offset_state, simulate

from fusion import _batch_kernels as bk
from fusion._layout import N_POSE_OUT
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.riekf import RIEKF
from fusion.types import ImuSample

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


def _arrays(rig, seed=3, seconds=0.4):
    """A simulated run as input arrays (camera frames as kind 1), a start state, with a gap, a repeated
    and an out-of-order sample."""
    rng = np.random.default_rng(seed)
    data = simulate(rig, Trajectory.random(rng), seconds, rng=rng, imu_noise=True, bias_walk=True, sigma_px=0.4)
    x0 = offset_state(data.truth[0], dp=(0.004, -0.003, 0.002), dth_deg=(1.0, -0.5, 0.8))
    ev = list(data.events)
    imu_i = [i for i, e in enumerate(ev) if isinstance(e, ImuSample)]
    seq = []
    for k, e in enumerate(ev):
        if isinstance(e, ImuSample) and imu_i[30] <= k < imu_i[40]:
            continue  # 40 ms without samples: one step of sub-steps
        seq.append(e)
        if k == imu_i[50]:
            seq.append(e)  # the same sample again
            seq.append(ev[imu_i[49]])  # an older one
    # a gap (longer than max_gap_s) from the 70th sample on
    k70 = next(k for k, e in enumerate(seq) if e is ev[imu_i[70]])
    seq = seq[:k70] + [ImuSample(e.t_s + 1.0, e.omega_B_rad_s, e.a_B_m_s2) if isinstance(e, ImuSample) else
                       (e[0], e[1] + 1.0, *e[2:]) for e in seq[k70:]]
    kind = np.array([0 if isinstance(e, ImuSample) else 1 for e in seq], dtype=np.int8)
    t = np.array([e.t_s if isinstance(e, ImuSample) else e[1] for e in seq])
    imus = [e for e in seq if isinstance(e, ImuSample)]
    index = np.cumsum(kind == 0) - 1
    W = np.array([e.omega_B_rad_s for e in imus], dtype=float)
    A = np.array([e.a_B_m_s2 for e in imus], dtype=float)
    return seq, kind, t, index.astype(np.int64), W, A, x0, t[0]


def _st(active=True, code=bk.CODE_TRACKING, last_used=0.0, lost=1e9, confirm=1e9, coast=1e9, sigma=1e9):
    st = np.zeros(bk.N_ST)
    st[:] = (1.0 if active else 0.0, code, last_used, lost, confirm, coast, sigma)
    return st


def _drive(f, kind, t, index, W, A, st, every=5, snaps_cap=8):
    """imu_run from every input it can take; the per-sample path elsewhere. Returns the rows, the
    inputs each call stopped at, the snapshots (sample input index, state) and the pending inputs."""
    rows = np.zeros((len(kind), N_POSE_OUT))
    rows_t = np.zeros(len(kind))
    rows_ctx = np.full(len(kind), -1, dtype=np.int64)
    snaps = np.zeros((snaps_cap, len(f._buf)))
    i, r, n_rb = 0, 0, 0
    stops, snap_log, pending_at, rows_at = [], [], [], []
    while i < len(kind):
        if kind[i] == 0:
            i1, r1, pending, n_steps, k, t_f = bk.imu_run(
                f._spec, f._buf, f._A, f._cfg, f._ws_pred, f._wm_pred, kind, t, index, W, A, i, f._t, rows, rows_t,
                rows_ctx, 7, r, st, snaps, 0, n_rb, every)
            done = i1 - i - pending
            m0 = (-(n_rb + 1)) % every
            snap_log += [(i + m0 + q * every, snaps[q].copy()) for q in range(k)]
            n_rb += done
            rows_at += list(range(i, i1))
            if pending:
                pending_at.append(i1 - 1)
            if i1 > i:
                f._t = t_f
                f.n_predict += n_steps
                r = r1
                i = i1
                stops.append(i)
                continue
            j = index[i]
            f.propagate(ImuSample(t[i], W[j].copy(), A[j].copy()))
        i += 1
    return rows[:r], rows_t[:r], rows_ctx[:r], rows_at, stops, snap_log, pending_at


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_imu_run_gives_the_per_sample_rows(thesis_rig, F):
    seq, kind, t, index, W, A, x0, t0 = _arrays(thesis_rig)
    a, b = F(thesis_rig), F(thesis_rig)
    a.initialize(t0, x0.copy())
    b.initialize(t0, x0.copy())
    rows, rows_t, rows_ctx, rows_at, stops, snaps, pending = _drive(a, kind, t, index, W, A, _st())
    assert pending == [] and np.all(rows_ctx == 7)
    # the reference: one propagate_pose per sample; the rows of the samples the compiled run took
    ref, n_rb, ref_snaps, out = {}, 0, [], np.empty(N_POSE_OUT)
    for i, e in enumerate(seq):
        if kind[i]:
            continue
        moved = b.propagate_pose(e, out)
        if i in rows_at:
            ref[i] = out.copy()
            n_rb += 1
            if n_rb % 5 == 0:
                ref_snaps.append((i, b._buf.copy()))
        else:  # left to the per-sample path: the repeated, older, non-finite, gap samples and nothing else
            assert not moved or e.t_s - rows_t[-1] > 1.0 or b.n_gaps, (i, e.t_s)
    got = {i: rows[k] for k, i in enumerate(rows_at)}
    assert got.keys() == ref.keys() and len(got) > 50
    for i in ref:
        np.testing.assert_array_equal(got[i], ref[i], err_msg=f"sample {i}")
    np.testing.assert_array_equal(rows_t, t[rows_at])
    assert [i for i, _ in snaps] == [i for i, _ in ref_snaps]
    for (_, s), (_, r) in zip(snaps, ref_snaps):
        np.testing.assert_array_equal(s, r)
    np.testing.assert_array_equal(a._buf, b._buf)
    assert a.t_s == b.t_s and a.n_predict == b.n_predict
    # it stopped at every camera frame and at each odd sample
    assert sum(1 for i in stops if i < len(kind) and kind[i] == 1) > 8
    assert b.n_out_of_order == 1 and b.n_gaps == 1


def test_imu_run_leaves_a_non_finite_sample_alone(thesis_rig):
    seq, kind, t, index, W, A, x0, t0 = _arrays(thesis_rig)
    f = RIEKF(thesis_rig)
    f.initialize(t0, x0.copy())
    i = int(np.flatnonzero(kind == 0)[3])
    _drive(f, kind[:i], t[:i], index[:i], W, A, _st())
    buf = f._buf.copy()
    for w_bad, t_bad in ((np.array([math.nan, 0.0, 0.0]), t[i]), (W[index[i]], math.inf)):
        W2 = W.copy()
        W2[index[i]] = w_bad
        t2 = t.copy()
        t2[i] = t_bad
        rows = np.zeros((4, N_POSE_OUT))
        r = bk.imu_run(f._spec, f._buf, f._A, f._cfg, f._ws_pred, f._wm_pred, kind, t2, index, W2, A, i, f._t, rows,
                       np.zeros(4), np.zeros(4, dtype=np.int64), 0, 0, _st(), np.zeros((2, len(buf))), 0, 0, 5)
        assert r[:3] == (i, 0, 0)
        np.testing.assert_array_equal(f._buf, buf)


@pytest.mark.parametrize("lost, coast, sigma, code, want", [
    (1e9, 1e9, 1e9, bk.CODE_TRACKING, bk.CODE_TRACKING),
    (1e9, 0.05, 1e9, bk.CODE_TRACKING, bk.CODE_COASTING),  # no marker used for 50 ms: coasting
    (1e9, -1.0, 1e9, bk.CODE_COASTING, bk.CODE_COASTING),
    (0.08, 0.05, 1e9, bk.CODE_COASTING, -1.0),  # lost
    (1e9, 1e9, 1e-9, bk.CODE_TRACKING, -1.0),  # uncertainty after the confirmation time
])
def test_imu_run_stops_where_the_status_changes(thesis_rig, lost, coast, sigma, code, want):
    """The status machine's checks: the run returns after the first sample whose status differs from
    ``code`` (pending), which is the sample where Track.update_status would change it."""
    seq, kind, t, index, W, A, x0, t0 = _arrays(thesis_rig)
    f = RIEKF(thesis_rig)
    f.initialize(t0, x0.copy())
    st = _st(code=code, last_used=t0, lost=lost, confirm=0.01, coast=coast, sigma=sigma)
    rows, rows_t, _, rows_at, stops, _, pending = _drive(f, kind, t, index, W, A, st)
    for k, ti in enumerate(rows_t):
        s = bk.status_after(ti, rows[k], st)
        since = ti - t0
        sig = math.sqrt(max(float(rows[k][16] + rows[k][23] + rows[k][30]), 0.0))
        spec = -1.0 if since > lost or (sig > sigma and since > 0.01) else (
            bk.CODE_COASTING if since > coast else bk.CODE_TRACKING)
        assert s == spec
        assert (s != code) == (rows_at[k] in pending)
    if want == code:
        assert pending == []
    else:
        assert want in {bk.status_after(t[i], rows[rows_at.index(i)], st) for i in pending}


def test_imu_run_interpreted_equals_compiled(thesis_rig, tmp_path):
    """The same runs without JIT (the readable reference) give the same numbers, bit for bit."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=os.pathsep.join([str(REPO), str(HERE)]))
    out = tmp_path / "nojit.npz"
    subprocess.run([sys.executable, __file__, str(out)], check=True, cwd=str(REPO), env=env, timeout=600)
    ref = dict(np.load(out))
    got = _runs(thesis_rig)
    assert set(got) == set(ref) and len(got) == 8
    for k in got:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)


def _corrections(rig, F, seconds=0.3):
    """Two filters fed alike, corrected at each frame, one by correct() + post_fit_ss(), the other by
    correct_post_fit(): their states, NIS and residuals."""
    rng = np.random.default_rng(8)
    data = simulate(rig, Trajectory.random(rng), seconds, rng=rng, imu_noise=True, bias_walk=True, sigma_px=0.4)
    x0 = offset_state(data.truth[0], dp=(0.004, -0.003, 0.002), dth_deg=(1.0, -0.5, 0.8))
    a, b = F(rig), F(rig)
    t0 = data.events[0].t_s
    a.initialize(t0, x0.copy())
    b.initialize(t0, x0.copy())
    got, ref = [], []
    for k, e in enumerate(data.events):
        if isinstance(e, ImuSample):
            a.propagate(e)
            b.propagate(e)
            continue
        _, t, cam, uv, idx = e
        a.propagate_to(t)
        b.propagate_to(t)
        uv = np.ascontiguousarray(uv, dtype=float)
        idx = np.ascontiguousarray(idx[::-1] if k % 3 else idx, dtype=np.int64)  # any order of markers
        uv = np.ascontiguousarray(uv[::-1]) if k % 3 else uv
        if k % 7 == 0:
            uv = uv.copy()
            uv[0] = math.nan  # a blob not used
        ra = a.correct(t, cam, uv, idx)
        qa = a.post_fit_ss(cam, uv, idx) if ra.n_used > 0 else None
        rb, qb = b.correct_post_fit(t, cam, uv, idx)
        assert (ra.n_used, ra.n_rejected, ra.dof, qa) == (rb.n_used, rb.n_rejected, rb.dof, qb)
        assert ra.nis == rb.nis or (math.isnan(ra.nis) and math.isnan(rb.nis))
        np.testing.assert_array_equal(a._buf, b._buf)
        got.append(b._buf.copy())
        ref.append([ra.nis, *(qb or (0.0, 0.0, 0))])
    assert a.n_correct == b.n_correct > 5
    return np.array(got), np.array(ref)


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_correct_post_fit_is_correct_then_post_fit(thesis_rig, F):
    _corrections(thesis_rig, F)
    f = F(thesis_rig)
    f.initialize(0.0, offset_state(_fusion_state(thesis_rig), dp=(0.0, 0.0, 0.0), dth_deg=(0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="marker"):  # a marker twice: the checks of correct()
        f.correct_post_fit(0.0, 0, np.zeros((2, 2)), np.array([1, 1], dtype=np.int64))


def _fusion_state(rig):
    rng = np.random.default_rng(1)
    return simulate(rig, Trajectory.random(rng), 0.05, rng=rng).truth[0]


def _runs(rig) -> dict:
    res = {}
    res["riekf.corrections"], res["riekf.corrections.nis"] = _corrections(rig, RIEKF)
    for F in (RIEKF, MEKF):
        seq, kind, t, index, W, A, x0, t0 = _arrays(rig)
        f = F(rig)
        f.initialize(t0, x0.copy())
        rows, rows_t, _, _, _, snaps, pending = _drive(f, kind, t, index, W, A, _st(last_used=t0, coast=0.1))
        res[f"{F.name}.rows"] = rows
        res[f"{F.name}.snaps"] = np.array([s for _, s in snaps])
        res[f"{F.name}.pending"] = np.array(pending, dtype=float)
    return res


if __name__ == "__main__":  # the interpreted run (NUMBA_DISABLE_JIT=1), for the test above
    from rig.io import default_rig

    np.savez(sys.argv[1], **_runs(default_rig()))


def test_frame_run_interpreted_equals_compiled(thesis_rig, tmp_path):
    """The replay with the camera frames compiled (:func:`fusion._batch_kernels.frame_run`,
    :func:`~fusion._batch_kernels.camera_frame` and the pixel-noise estimator's njit functions) gives,
    run as plain Python (``NUMBA_DISABLE_JIT=1``, the readable reference), the same rows, contexts,
    estimator state, health and frame paths, bit for bit -- with most frames compiled and some handed back."""
    import _frame_runs

    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=os.pathsep.join([str(REPO), str(HERE)]))
    out = tmp_path / "nojit.npz"
    subprocess.run([sys.executable, str(HERE / "_frame_runs.py"), str(out)], check=True, cwd=str(REPO), env=env,
                   timeout=900)
    ref = dict(np.load(out))
    got = _frame_runs.runs(thesis_rig)
    assert set(got) == set(ref)
    for k in got:
        np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    for name in ("riekf", "mekf"):
        paths = got[f"{name}.paths"]
        # compiled (some without a marker used: the occlusion), and handed back (e.g. a new NIS limit)
        assert paths[bk.HB_DONE] > 60 and paths[bk.HB_UNUSED] > 5, paths
        assert paths[bk.HB_DONE + 1:bk.HB_UNUSED].sum() >= 1, paths
