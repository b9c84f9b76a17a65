"""The numba backend (fusion._kernels) against the reference (Python floats and numpy).

Both implement the same math; they may differ only by rounding (the order of the sums in the
matrix products, LAPACK's Cholesky against the kernels' own). Checked over runs that exercise
every path of the hot code: linear and zero-order input hold, sub-steps, frames between IMU
samples (``propagate_to``), per-camera and joint updates, large first corrections (reset
Jacobian on), rejected markers, a refused update, a gap, reordered samples, late frames,
snapshot/restore, a parameter swap and a backend swap in the middle of a run. Everything else
(first-principles checks of Phi, Qd, H, retraction) runs on the default (numba) backend in the
other filter tests.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from _fusion_traj import Trajectory, offset_state, simulate

from fusion import filter_base, so3
from fusion.indirect import IndirectRIEKF
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample

FILTERS = (RIEKF, LIEKF, MEKF, IndirectRIEKF)


@pytest.fixture(scope="module")
def data(thesis_rig):
    rng = np.random.default_rng(21)
    return simulate(thesis_rig, Trajectory.random(rng), 1.6, rng=rng, imu_noise=True, bias_walk=True, sigma_px=0.4)


def _pair(F, rig, **kw):
    fs = [F(rig, FilterParams.from_rig(rig, sigma_px=0.5, backend=b, **kw)) for b in ("numba", "python")]
    assert [f.backend for f in fs] == ["numba", "python"]
    return fs


def _assert_same(a, b, what=""):
    sa, sb = a.state, b.state
    for u, v in zip((sa.p_C, sa.v_C, sa.q_BC, sa.a_b_B_m_s2, sa.w_b_B_rad_s),
                    (sb.p_C, sb.v_C, sb.q_BC, sb.a_b_B_m_s2, sb.w_b_B_rad_s)):
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-12, err_msg=what)
    d = np.sqrt(np.diag(b.P))
    np.testing.assert_allclose(a.P / np.outer(d, d), b.P / np.outer(d, d), rtol=0, atol=1e-10, err_msg=what)
    assert a.t_s == b.t_s
    for n in ("n_predict", "n_correct", "n_out_of_order", "n_late", "n_gaps", "n_no_input", "n_bad_update"):
        assert getattr(a, n) == getattr(b, n), (what, n)


def _same_report(ra, rb):
    assert (ra.camera, ra.n_used, ra.n_rejected, ra.dof) == (rb.camera, rb.n_used, rb.n_rejected, rb.dof)
    assert (np.isnan(ra.nis) and np.isnan(rb.nis)) or ra.nis == pytest.approx(rb.nis, rel=1e-9)


def _same_gating(a, b, cam):
    for u, v in zip(a.predict_markers(cam), b.predict_markers(cam)):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(a.innovation_cov(cam), b.innovation_cov(cam), rtol=1e-9)
    np.testing.assert_allclose(a.pose_covariance(), b.pose_covariance(), rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(a.covariance_common(), b.covariance_common(), rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize("F", FILTERS)
@pytest.mark.parametrize("hold", ["linear", "zoh"])
def test_backends_agree_over_a_run_with_corrections(F, hold, data, thesis_rig):
    fs = _pair(F, thesis_rig, input_hold=hold)
    x0 = offset_state(data.truth[0], dp=(0.01, -0.008, 0.01), dth_deg=(4.0, -2.0, 3.0))  # large corrections first
    for f in fs:
        f.initialize(data.t_imu[0], x0)
    rng = np.random.default_rng(3)
    pending = []
    k_imu = 0
    for ev in data.events:
        if isinstance(ev, ImuSample):
            k_imu += 1
            if pending:  # one exposure: joint update every other frame, else per camera, a frame
                t = pending[0][1]  # time slightly off the IMU sample (propagate_to, then the rest)
                t_c = t + 0.0013 if k_imu % 3 == 0 else t
                for f in fs:
                    f.propagate_to(t_c)
                if k_imu % 2:
                    obs = [(c, uv, idx) for _, _, c, uv, idx in pending]
                    if k_imu % 5 == 0:  # a non-finite blob and a single-marker camera
                        obs = [(obs[0][0], np.r_[obs[0][1][:1], [[np.nan, 1.0]]], obs[0][2][:2]),
                               (obs[1][0], obs[1][1][[2]], obs[1][2][[2]])]
                    ra, rb = (f.correct_frame(t_c, obs) for f in fs)
                    _same_report(ra, rb)
                else:
                    for _, _, c, uv, idx in pending:
                        perm = rng.permutation(len(idx))
                        ra, rb = (f.correct(t_c, c, uv[perm], idx[perm]) for f in fs)
                        _same_report(ra, rb)
                pending.clear()
            if k_imu % 7 == 3:
                continue  # a dropped sample: an 8 ms interval, integrated in two sub-steps
            for f in fs:
                f.propagate(ev)
            if k_imu % 50 == 0:
                _same_gating(*fs, k_imu // 50 % 2)
                _assert_same(*fs, f"t={ev.t_s}")
        else:
            pending.append(ev)
    _assert_same(*fs, "end")
    assert fs[0].n_correct > 100 and fs[0].n_predict > 300


def test_backends_agree_on_time_handling_and_refusals(data, thesis_rig):
    for F in (RIEKF, LIEKF, MEKF):
        fs = _pair(F, thesis_rig)
        t0 = data.t_imu[0]
        imus = [ev for ev in data.events if isinstance(ev, ImuSample)][:40]
        for f in fs:
            f.initialize(t0, data.truth[0])
            f.propagate_to(t0 + 0.002)  # nothing held yet: coasts
            for s in imus[:10]:
                f.propagate(s)
            f.propagate(imus[5])  # out of order
            f.propagate(imus[9])  # same time: nothing to integrate
            f.propagate(ImuSample(imus[9].t_s + 0.7, imus[9].omega_B_rad_s, imus[9].a_B_m_s2))  # a gap
            for s in imus[10:20]:
                f.propagate(ImuSample(s.t_s + 0.7, s.omega_B_rad_s, s.a_B_m_s2))
        _assert_same(*fs, F.name)
        a, b = fs
        # coasting without input counts as a gap; imus[0] is before the coasted time (not held, so
        # imus[1] has no input either)
        assert a.n_gaps == 2 and a.n_out_of_order == 2 and a.n_no_input == 2
        uv = a.measure(a.state, 0)
        ra, rb = (f.correct(f.t_s - 0.01, 0, uv, np.arange(4)) for f in fs)  # late
        _same_report(ra, rb)
        assert a.n_late == 1
        # a refused update (S not positive definite) leaves both unchanged
        x, P = a.state, a.P
        Hs = np.ones((2, 6))
        for f in fs:
            assert f._update(Hs, np.zeros(2), -np.eye(2) * 1e9) is None
        assert a.n_bad_update == b.n_bad_update == 1
        np.testing.assert_array_equal(a.state.p_C, x.p_C)
        np.testing.assert_array_equal(a.P, P)
        # snapshot / restore, then the same correction on both
        snaps = [f.snapshot() for f in fs]
        for f in fs:
            f.correct(f.t_s, 1, f.measure(f.state, 1) + 3.0, np.arange(4))
        for f, s in zip(fs, snaps):
            f.restore(s)
        _assert_same(*fs, "restored")
        np.testing.assert_array_equal(a.P, P)


def test_indirect_points_agree(data, thesis_rig):
    fs = _pair(IndirectRIEKF, thesis_rig)
    rng = np.random.default_rng(5)
    for f in fs:
        f.initialize(data.t_imu[0], offset_state(data.truth[0]))
    done = set()
    for ev in data.events[:400]:
        if isinstance(ev, ImuSample):
            for f in fs:
                f.propagate(ev)
        elif ev[1] not in done:
            done.add(ev[1])
            x = data.truth_at(ev[1])
            m_C = x.p_C + fs[0].markers_B_m @ so3.quat_to_rot(x.q_BC).T + rng.normal(0, 3e-4, (4, 3))
            L = rng.normal(0, 1e-4, (4, 3, 3))
            cov = L @ L.transpose(0, 2, 1) + 1e-8 * np.eye(3)
            ra, rb = (f.correct_points(ev[1], m_C, cov, np.arange(4)) for f in fs)
            _same_report(ra, rb)
    _assert_same(*fs, "indirect")
    for u, v in zip(fs[0].predict_points(), fs[1].predict_points()):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-12)


def test_params_and_backend_swap_while_running(data, thesis_rig):
    """The estimate lives in one storage for both backends: switching in the middle of a run (or
    replacing sigma_px) continues exactly as the filter that never switched."""
    ref, sw = _pair(RIEKF, thesis_rig)
    for f in (ref, sw):
        f.initialize(data.t_imu[0], offset_state(data.truth[0]))
    k = 0
    for ev in data.events[:300]:
        k += 1
        if k == 150:
            ref.params = ref.params.with_(sigma_px=0.8)
            sw.params = sw.params.with_(sigma_px=0.8, backend="numba")
            assert sw.backend == "numba"
        for f in (ref, sw):
            if isinstance(ev, ImuSample):
                f.propagate(ev)
            else:
                f.correct(*ev[1:])
    _assert_same(ref, sw, "swap")


def test_backend_validation_and_lazy_import(thesis_rig):
    with pytest.raises(ValueError):
        FilterParams.from_rig(thesis_rig, backend="cython")
    assert filter_base.warm_up() is True
    # importing the filters neither imports numba nor compiles anything
    code = ("import sys; import fusion.riekf, fusion.liekf, fusion.mekf, fusion.indirect; "
            "assert 'numba' not in sys.modules, 'numba imported at import time'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(_repo_root()))


def _repo_root():
    from pathlib import Path

    return Path(filter_base.__file__).resolve().parents[1]


def test_gating_equals_predict_markers_and_innovation_cov(thesis_rig):
    """``gating`` (one pixel-model pass) gives exactly what the two separate calls give, both backends."""
    from fusion import so3 as _so3
    from fusion.mekf import MEKF as _MEKF
    from fusion.params import FilterParams as _FP
    from fusion.riekf import RIEKF as _RIEKF
    from fusion.types import NavState as _NS

    for cls in (_RIEKF, _MEKF):
        for be in ("numba", "python"):
            f = cls(thesis_rig, _FP.from_rig(thesis_rig, backend=be))
            f.initialize(1.0, _NS(np.array([0.01, -0.01, 0.93]), np.zeros(3), _so3.quat_exp(np.array([3.0, 0.1, 0.2])),
                                  np.zeros(3), np.zeros(3)))
            for c in (0, 1):
                uv, H, d = f.predict_markers(c)
                S = f.innovation_cov(c)
                uv2, Hp, d2, S2 = f.gating(c)
                assert np.array_equal(uv, uv2) and np.array_equal(d, d2) and np.array_equal(S, S2)
                assert np.array_equal(H[:, :, [0, 1, 2, 6, 7, 8]], Hp)
                assert not np.any(np.delete(H, [0, 1, 2, 6, 7, 8], axis=2))
