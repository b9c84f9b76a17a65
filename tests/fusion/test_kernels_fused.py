"""The filters' packed and fused kernels against the kernels they wrap, bit for bit.

:func:`fusion._kernels.propagate_ctx` is :func:`~fusion._kernels.propagate` with ``cfg``, ``A`` and
the workspace packed into one array; :func:`~fusion._kernels.correct_rows` (what ``correct`` calls) is
:func:`~fusion._kernels.correct_pixels` on the packed row workspaces, which is
:func:`~fusion._kernels.check_idx` + :func:`~fusion._kernels.stack_pixels` + :func:`~fusion._kernels.update`.
A filter driven through its methods (which call the packed and fused kernels) and a second one whose
arrays are driven by the separate kernels must hold the same bits after every IMU sample and camera
frame (the same kernels in the same order), on every direct filter, with and without the time-offset
state. (The interpreted reference, ``NUMBA_DISABLE_JIT=1``, runs the same methods in
``test_kernels_nojit.py``.)
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _fusion_traj import Trajectory, offset_state, simulate

from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import ImuSample


@pytest.mark.parametrize("td", [False, True])
@pytest.mark.parametrize("F", [RIEKF, LIEKF, MEKF])
def test_packed_and_fused_kernels_give_the_bits_of_the_separate_ones(thesis_rig, F, td):
    rng = np.random.default_rng(11)
    data = simulate(thesis_rig, Trajectory.random(rng), 0.4, rng=rng, imu_noise=True, sigma_px=0.4)
    x0 = offset_state(data.truth[0], dp=(0.003, -0.002, 0.001), dth_deg=(0.8, -0.4, 0.6))
    params = FilterParams.from_rig(thesis_rig)
    if td:
        params = dataclasses.replace(params, estimate_time_offset=True)
    a, b = F(thesis_rig, params), F(thesis_rig, params)
    t0 = data.events[0].t_s
    a.initialize(t0, x0.copy())
    b.initialize(t0, x0.copy())
    kb = b._k
    n_imu = n_cam = 0
    for e in data.events:
        if isinstance(e, ImuSample):
            a.propagate(e)
            r = kb.propagate(b._spec, b._buf, b._A, b._cfg, b._ws_pred, b._wm_pred, e.omega_B_rad_s, e.a_B_m_s2,
                             b._t, float(e.t_s))
            assert r >= 0
            b._t = float(e.t_s)
            n_imu += r > 0
        else:
            _, t, cam, uv, idx = e
            a.propagate_to(t)
            b.propagate_to(t)
            uv = np.ascontiguousarray(uv, dtype=np.float64)
            idx = np.ascontiguousarray(idx, dtype=np.int64)
            rep = a.correct(t, cam, uv, idx)
            assert kb.check_idx(idx, len(b.markers_B_m)) == 0
            n = kb.stack_pixels(b._spec, b._buf, b._cfg, b._cams, cam, b.markers_B_m, idx, uv, b._Hs_ws, b._y_ws,
                                b._uvh_ws, b._depth_ws, 0)
            nis = kb.update(b._spec, b._buf, b._cfg, b._Hs_ws, b._y_ws, 2 * n, b._r_px, np.zeros((0, 0)), False,
                            b._ws_upd)
            if b._ntd:
                b._bound_time_offset()
            assert rep.n_used == n and rep.nis == nis
            n_cam += 1
        assert np.array_equal(a._buf, b._buf), f"differ after {n_imu} samples and {n_cam} frames"
    assert n_imu > 90 and n_cam > 30
    # a bad marker index: the one-line error, nothing done
    before = a._buf.copy()
    with pytest.raises(ValueError, match="used once"):
        a.correct(a.t_s, 0, np.zeros((2, 2)), np.array([1, 1]))
    with pytest.raises(ValueError, match="out of range"):
        a.correct(a.t_s, 0, np.zeros((1, 2)), np.array([99]))
    assert np.array_equal(a._buf, before)
