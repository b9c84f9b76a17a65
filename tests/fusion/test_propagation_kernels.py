"""The covariance propagation of the kernels (:func:`fusion._kernels._propagate_cov`, through the
filters' ``propagate``) against its specification with numpy, dense: ``P <- Phi P Phi^T + Qd`` with the
third-order series of ``A`` (thesis 4.3.6) for ``Phi`` and ``Qd``, static states (time offsets) with
identity rows of ``Phi`` and their random walk.

The kernels form it as ``P + N P + (N P)^T + N P N^T + Qd`` on the non-zero 3 x 3 blocks
(``N = Phi - I``), a different order of the sums: every entry must agree to what floating point
allows, ``1e-12`` of its correlation scale ``sqrt(P_ii P_jj)``, for every direct filter (their ``A``
blocks), with and without static states, on random states, inputs and covariances. The
first-principles checks of ``Phi`` and ``Qd`` (finite differences, Van Loan) are in
``test_filter_common.py``."""
from __future__ import annotations

import numpy as np
import pytest

from fusion._layout import C_QC, C_QTD, N_ERR
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample, NavState


def _series(A, q, dt):
    """``(Phi, Qd)``: the third-order series of ``A`` (15 x 15) over ``dt``, ``Qc = diag(q)``."""
    Ad = A * dt
    A2 = Ad @ Ad
    Qc = np.diag(q)
    Phi = np.eye(N_ERR) + Ad + A2 / 2 + A2 @ Ad / 6
    Qd = dt * (Qc + (Ad @ Qc + Qc @ Ad.T) / 2 + (A2 @ Qc + 2 * Ad @ Qc @ Ad.T + Qc @ A2.T) / 6)
    return Phi, Qd


def _random_cov(rng, n):
    """An SPD matrix with the spread of scales of a filter's ``P`` (mm, mrad, tiny biases, ms)."""
    sig = np.concatenate([rng.uniform(1e-4, 1e-1, 9), rng.uniform(1e-5, 1e-2, 6), rng.uniform(1e-4, 3e-3, n - 15)])
    L = rng.normal(size=(n, n))
    C = L @ L.T / n + 0.3 * np.eye(n)
    d = 1.0 / np.sqrt(np.diag(C))
    return (C * d[:, None] * d[None, :]) * sig[:, None] * sig[None, :]


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
@pytest.mark.parametrize("td", [False, True])
def test_propagation_equals_phi_p_phi_t_plus_qd(F, td, thesis_rig):
    rng = np.random.default_rng(11 + 3 * (F is LIEKF) + 7 * (F is MEKF) + td)
    params = FilterParams.from_rig(thesis_rig, sigma_px=0.5, estimate_time_offset=td)
    f = F(thesis_rig, params)
    n = f._Pv.shape[0]
    assert (n > N_ERR) == td
    t = 1.0
    for trial in range(20):
        q = rng.normal(size=4)
        x = NavState(p_C=rng.normal(0, 0.3, 3), v_C=rng.normal(0, 0.5, 3), q_BC=q / np.linalg.norm(q),
                     a_b_B_m_s2=rng.normal(0, 0.05, 3), w_b_B_rad_s=rng.normal(0, 0.01, 3))
        f.initialize(t, x)
        f._Pv[...] = _random_cov(rng, n)
        w, a = rng.normal(0, 2.0, 3), rng.normal(0, 3.0, 3) + np.array([0.0, 0.0, 9.81])
        f.propagate(ImuSample(t, w, a))
        P0 = f._Pv.copy()
        dt = float(rng.uniform(0.001, params.max_step_s))
        t1 = t + dt
        f.propagate(ImuSample(t1, w + rng.normal(0, 0.2, 3), a + rng.normal(0, 0.5, 3)))
        dt = t1 - t  # the interval the filter integrated
        Phi, Qd = _series(f.A_matrix(), f._cfg[C_QC:C_QC + N_ERR], dt)
        Phi_n = np.eye(n)
        Phi_n[:N_ERR, :N_ERR] = Phi
        ref = Phi_n @ P0 @ Phi_n.T
        ref[:N_ERR, :N_ERR] += Qd
        ref[N_ERR:, N_ERR:] += np.eye(n - N_ERR) * f._cfg[C_QTD] * dt
        got = f._Pv
        assert np.array_equal(got, got.T)  # exactly symmetric
        scale = np.sqrt(np.outer(np.diag(ref), np.diag(ref)))
        err = np.abs(got - ref) / scale
        assert err.max() < 1e-12, (trial, np.unravel_index(err.argmax(), err.shape), err.max())
        t = t1 + 0.01


@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_discretise_equals_the_series(F, thesis_rig):
    """``discretise`` (the blocks of ``N = Phi - I`` and ``Qd``, assembled) against the series in numpy."""
    rng = np.random.default_rng(5)
    f = F(thesis_rig, FilterParams.from_rig(thesis_rig, sigma_px=0.5))
    f.initialize(1.0, NavState(p_C=np.zeros(3), v_C=np.array([0.1, -0.2, 0.3]),
                               q_BC=np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2]),
                               a_b_B_m_s2=np.full(3, 0.02), w_b_B_rad_s=np.full(3, 0.003)))
    f.propagate(ImuSample(1.0, rng.normal(0, 1, 3), rng.normal(0, 3, 3)))
    f.propagate(ImuSample(1.004, rng.normal(0, 1, 3), rng.normal(0, 3, 3)))
    for dt in (0.001, 0.004, 0.02):
        Phi, Qd = f.discretise(dt)
        Phi_r, Qd_r = _series(f.A_matrix(), f._cfg[C_QC:C_QC + N_ERR], dt)
        np.testing.assert_allclose(Phi, Phi_r, rtol=0, atol=1e-15)
        assert np.array_equal(Qd, Qd.T)
        scale = np.sqrt(np.outer(np.diag(Qd_r), np.diag(Qd_r)))
        assert (np.abs(Qd - Qd_r) / scale).max() < 1e-13
