"""The Kalman update kernel (:func:`fusion._kernels.update`) from first principles.

It updates the covariance as ``P - W^T W`` (``W = L^-1 H P``, ``S = L L^T``) on one triangle instead of
the Joseph form. Here: against a dense numpy Kalman update in the Joseph form (``K = P H^T S^-1``, ``dx =
K y``, ``P+ = (I - K H) P (I - K H)^T + K R K^T``) on random positive definite priors, with the pixel
noise ``r_px I`` and with a block noise ``Rm``, with time-offset columns, and on a very informative
measurement (the prior a million times wider than the noise); and over long runs of every direct filter:
the covariance stays exactly symmetric and positive definite.
"""
from __future__ import annotations

import numpy as np
import pytest
from _fusion_traj import Trajectory, offset_state, simulate

from fusion import _kernels as fk
from fusion._layout import B_PM, B_P, B_X_END, C_RESET, b_static, update_ws_size
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample


def _hcols(nh):
    return [fk._hcol(c) for c in range(nh)]


def _random_spd(rng, n, scale):
    A = rng.normal(size=(n, n))
    d = np.diag(scale)
    return d @ (A @ A.T / n + 0.05 * np.eye(n)) @ d


@pytest.mark.parametrize("case", ["r_px", "Rm", "time_offset", "informative"])
def test_update_equals_a_dense_joseph_update(thesis_rig, case):
    rng = np.random.default_rng({"r_px": 1, "Rm": 2, "time_offset": 3, "informative": 4}[case])
    f = RIEKF(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5, estimate_time_offset=case == "time_offset"))
    n = f._n
    nh = 6 + (n - 15)
    scale = np.r_[np.full(3, 1e-3), np.full(3, 1e-2), np.full(3, 1e-2), np.full(3, 1e-2), np.full(3, 1e-3),
                  np.full(n - 15, 3e-3)]
    if case == "informative":
        scale = scale * 1e3  # prior variances 1e6 times those above; the noise as below
    cfg = f._cfg.copy()
    cfg[C_RESET] = 0.0  # the reset is tested against finite differences elsewhere (test_filter_common)
    for trial in range(5):
        m = 2 * (trial + 1)
        buf = f._buf.copy()
        buf[B_P:B_P + 3] = rng.normal(size=3)
        buf[6:10] = [1.0, 0.0, 0.0, 0.0]
        P = _random_spd(rng, n, scale)
        buf[B_PM:B_PM + n * n] = P.ravel()
        Hs = np.ascontiguousarray(rng.normal(size=(m, nh)) * 800.0)
        y = rng.normal(size=m)
        H = np.zeros((m, n))
        H[:, _hcols(nh)] = Hs
        if case == "Rm":
            B = rng.normal(size=(m, m))
            Rm = B @ B.T / m + 0.1 * np.eye(m)
            r_px, use_Rm = 0.0, True
        else:
            Rm = 0.25 * np.eye(m)
            r_px, use_Rm = 0.25, False
        S = H @ P @ H.T + Rm
        K = np.linalg.solve(S, H @ P).T
        dx = K @ y
        IKH = np.eye(n) - K @ H
        P_want = IKH @ P @ IKH.T + K @ Rm @ K.T
        nis_want = y @ np.linalg.solve(S, y)
        ws = np.zeros(update_ws_size(m, n))
        prior = buf.copy()
        got = fk.update(f._spec, buf, cfg, Hs, y, m, r_px, np.ascontiguousarray(Rm) if use_Rm else np.zeros((0, 0)),
                        use_Rm, ws)
        P_got = buf[B_PM:B_PM + n * n].reshape(n, n)
        assert np.array_equal(P_got, P_got.T)
        sd = np.sqrt(np.outer(np.diag(P), np.diag(P)))
        np.testing.assert_allclose(P_got / sd, P_want / sd, rtol=0, atol=1e-11)
        np.linalg.cholesky(P_got)  # positive definite
        # (both solves lose digits with the condition number of S: 1e7 in the informative case)
        assert got == pytest.approx(nis_want, rel=max(1e-10, 1e-14 * np.linalg.cond(S)))
        # the state moved by the retraction of the dense dx
        fk.retract(f._spec, prior, np.ascontiguousarray(dx))
        tol = 1e-12 + 1e-14 * np.linalg.cond(S) * np.abs(dx).max()
        np.testing.assert_allclose(buf[:B_X_END], prior[:B_X_END], rtol=0, atol=tol)
        if n > 15:
            o = b_static(n)
            np.testing.assert_allclose(buf[o:o + n - 15], prior[o:o + n - 15], rtol=0, atol=tol)


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_covariance_stays_symmetric_positive_definite_on_a_long_run(thesis_rig, F):
    """20 s of hand-held motion from a large initial error (first corrections reset the covariance),
    every camera corrected: after every update ``P`` is exactly symmetric and its Cholesky exists, and
    the estimate converges (the covariance is not merely positive but right: NEES of the pose)."""
    rng = np.random.default_rng(11)
    data = simulate(thesis_rig, Trajectory.random(rng), 20.0, rng=rng, imu_noise=True, bias_walk=True, sigma_px=0.4)
    f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.4))
    x0 = offset_state(data.truth[0], dp=(0.01, -0.008, 0.01), dth_deg=(4.0, -2.0, 3.0))
    f.initialize(data.events[0].t_s, x0)
    n_upd = 0
    nees = []
    for e in data.events:
        if isinstance(e, ImuSample):
            f.propagate(e)
            continue
        _, t, cam, uv, idx = e
        rep = f.correct(t, cam, uv, idx)
        assert rep.n_used == len(idx)
        P = f.P
        assert np.array_equal(P, P.T)
        np.linalg.cholesky(P)
        n_upd += 1
        if t - data.events[0].t_s > 5.0:
            x, tr = f.state, data.truth_at(t)
            err = np.r_[x.p_C - tr.p_C]
            nees.append(err @ np.linalg.solve(f.pose_covariance()[:3, :3], err))
    assert n_upd > 1900
    assert 0.5 < np.mean(nees) < 6.0  # 3 dof: mean 3 (the pose NEES bounds are bench.run's)
