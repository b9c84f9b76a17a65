"""The tracker's compiled glue around the filter kernels (scalar loops, numba; run with
``NUMBA_DISABLE_JIT=1`` for the readable reference).

Per IMU sample the tracker needs the state and the pose covariance of the inertial filter after
its propagation (:func:`fusion._kernels.propagate`): :func:`fill_pose` writes both into one array
``out`` (:data:`N_OUT` floats) in one call (``state`` and ``pose_covariance`` are two calls and six
allocations):

``out[0:16]``  the state ``[p_C, v_C, q_BC (wxyz), a_b (B), w_b (B)]`` (``buf[0:16]``, :mod:`fusion._layout`);
``out[16:52]`` the (6, 6) covariance of ``[dp_C, dtheta_C]``, row-major.

(The propagation itself stays a call of its own: fused into the same kernel it was no faster --
numba's dispatch of eleven arguments costs what the second call saved -- and its compiled copy
added 30 ms to every process start.) Per camera frame of the Sensor Unit alone, :func:`gate_blobs`
is the gating and the association's matching, :func:`post_fit_ss` the correction's post-fit
residual.

Each calls the same kernels as the filter's own methods (one implementation): the numbers are
those of the calls it replaces, bit for bit (``tests/fusion/test_track_kernels.py``). Compiled at
install as part of the ``filter`` group of :mod:`fusion._jit` (the console never compiles on the fusion thread).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import _kernels as _fk
from fusion.association import _d2_matching
from fusion._layout import B_X_END, C_MIN_DEPTH, C_N, N_POSE_OUT, O_POSE_P, O_POSE_X

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

O_X, O_P, N_OUT = O_POSE_X, O_POSE_P, N_POSE_OUT  # offsets in ``out`` (fusion._layout): state, pose covariance


@njit(**_JIT)
def fill_pose(spec, buf, cfg, out):
    """``out`` (:data:`N_OUT`) = the state and the pose covariance of ``buf`` (no propagation)."""
    for i in range(B_X_END):
        out[O_X + i] = buf[i]
    _fk._pose_cov_into(spec, buf, int(cfg[C_N]), out, O_P)  # pose_cov's numbers, without a reshape


@njit(**_JIT)
def gate_blobs(spec, buf, cfg, cams, cam, mB, idx, Hs, uvh, depth, S, y, min_depth, gate_d2):
    """One camera frame's gating in one call: :func:`fusion._kernels.innovation_cov` of every marker
    (pixel rows left in ``Hs``, ``uvh``, ``depth``; ``S (n, 2, 2)``), the markers in front of the camera
    (depth above ``min_depth``) and :func:`fusion.association._d2_matching` of the blobs ``y (m, 2)``
    (what :meth:`fusion.filter_base.InertialFilter.gating` then :func:`fusion.association.associate`
    compute, the same numbers)."""
    _fk.innovation_cov(spec, buf, cfg, cams, cam, mB, idx, Hs, uvh, depth, S)
    n = mB.shape[0]
    valid = np.empty(n, np.bool_)
    for j in range(n):
        valid[j] = depth[j] > min_depth
    return _d2_matching(y, uvh[:n], S, valid, gate_d2)


@njit(**_JIT)
def post_fit_ss(spec, buf, cams, cam, mB, idx, uv, Hs, uvh, depth, mm_per_px_per_m):
    """The post-fit residual of the blobs ``uv (k, 2)`` of markers ``idx (k,)``: their projections at the
    current state (:func:`fusion._kernels._pixel_points`, the pixel rows' numbers without ``H``, into the
    scratch ``uvh``, ``depth``; ``Hs`` is not used) and :func:`fusion._nav_kernels.residual_ss` over
    them, ``(ss_px2, ss_mm2, n)``."""
    k = len(idx)
    _fk._pixel_points(spec, buf, cams, cam, mB, idx, k, uvh, depth)
    ss = 0.0
    ss_mm = 0.0
    n = 0
    for i in range(k):  # fusion._nav_kernels.residual_ss with idx = arange(k), inline (no allocation)
        dx = uv[i, 0] - uvh[i, 0]
        dy = uv[i, 1] - uvh[i, 1]
        r2 = dx * dx + dy * dy
        if math.isfinite(r2):
            s = depth[i] * mm_per_px_per_m
            ss += r2
            ss_mm += r2 * s * s
            n += 1
    return ss, ss_mm, n


@njit(**_JIT)
def correct_post_fit(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, r_px, Rm, ws, mm_per_px_per_m):
    """One camera's correction with its associated blobs ``uv (k, 2)`` of markers ``idx (k,)`` and the
    post-fit residual, in one call: :func:`fusion._kernels.stack_pixels`, :func:`fusion._kernels.update`
    (noise ``r_px`` per coordinate) and :func:`post_fit_ss` -- what
    :meth:`fusion.filter_base.InertialFilter.correct` then ``post_fit_ss`` compute, the same numbers.
    Returns ``(n_used, nis, ss_px2, ss_mm2, n_ss)``; ``n_used`` 0 when no blob was usable, -1 when the
    update was refused (NaN NIS: the state unchanged), -2 when ``idx`` is not each marker at most once
    (nothing done: the caller's checks say what is wrong)."""
    if len(idx) != uv.shape[0] or _fk.check_idx(idx, mB.shape[0]):
        return -2, np.nan, 0.0, 0.0, 0
    n = _fk.stack_pixels(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, 0)
    if n == 0:
        return 0, np.nan, 0.0, 0.0, 0
    nis = _fk.update(spec, buf, cfg, Hs, y, 2 * n, r_px, Rm, False, ws)
    if nis != nis:
        return -1, np.nan, 0.0, 0.0, 0
    a, b, m = post_fit_ss(spec, buf, cams, cam, mB, idx, uv, Hs, uvh, depth, mm_per_px_per_m)
    return n, nis, a, b, m


@njit(**_JIT)
def correct_post_fit_gated(spec, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, r_px, Rm, ws,
                           mm_per_px_per_m):
    """:func:`correct_post_fit` on the pixel rows the frame's :func:`gate_blobs` left in ``Hs``,
    ``uvh``, ``depth`` (every marker, rows ``2 j, 2 j + 1`` and ``j`` for marker ``j``) instead of
    computing them again: the same arguments, the same results to the bit (the rows are a function of
    the state, the camera and the marker alone; tested). The caller's contract: ``gate_blobs`` ran on
    this camera at this state, and nothing moved the state since (the association, the pixel-noise fit
    and a new ``r_px`` do not: ``S`` is formed here with the ``r_px`` given). The usable markers' rows
    are gathered into ``ws`` after the update's own scratch (:func:`fusion._kernels.update_ws_need`;
    :func:`fusion._layout.update_ws_size` of ``2 k`` rows holds both). Returns what
    :func:`correct_post_fit` returns."""
    k = len(idx)
    if k != uv.shape[0] or _fk.check_idx(idx, mB.shape[0]):
        return -2, np.nan, 0.0, 0.0, 0
    nh = Hs.shape[1]
    o = _fk.update_ws_need(2 * k, _fk._n_err(cfg))
    if o + 2 * k * nh > ws.shape[0] or Hs.shape[0] < 2 * mB.shape[0] or y.shape[0] < 2 * k:
        return -2, np.nan, 0.0, 0.0, 0  # workspaces too small (compiled code does not check bounds)
    Hg = ws[o:o + 2 * k * nh].reshape((2 * k, nh))
    min_depth = cfg[C_MIN_DEPTH]
    n = 0
    for a in range(k):  # stack_pixels' selection, on the gating's rows
        i = idx[a]
        if depth[i] > min_depth and math.isfinite(uv[a, 0]) and math.isfinite(uv[a, 1]):
            for c in range(nh):
                Hg[2 * n, c] = Hs[2 * i, c]
                Hg[2 * n + 1, c] = Hs[2 * i + 1, c]
            y[2 * n] = uv[a, 0] - uvh[i, 0]
            y[2 * n + 1] = uv[a, 1] - uvh[i, 1]
            n += 1
    if n == 0:
        return 0, np.nan, 0.0, 0.0, 0
    nis = _fk.update(spec, buf, cfg, Hg, y, 2 * n, r_px, Rm, False, ws)
    if nis != nis:
        return -1, np.nan, 0.0, 0.0, 0
    a_, b_, m = post_fit_ss(spec, buf, cams, cam, mB, idx, uv, Hs, uvh, depth, mm_per_px_per_m)
    return n, nis, a_, b_, m


def warm_up() -> None:
    """Load (or compile, once per machine) the kernels of this module."""
    from fusion._layout import B_Q, C_GAP, C_N, C_STEP, C_TOL, N_CFG, N_ERR, N_SPEC, S_A, S_NA, n_buf

    spec = np.zeros(N_SPEC, dtype=np.int64)
    spec[S_NA] = 1
    spec[S_A:S_A + 3] = (0, 1, 1)
    buf = np.zeros(n_buf(N_ERR))
    buf[B_Q] = 1.0
    cfg = np.zeros(N_CFG)
    cfg[C_TOL], cfg[C_GAP], cfg[C_STEP], cfg[C_N] = 1e-7, 0.5, 0.005, N_ERR
    out = np.empty(N_OUT)
    fill_pose(spec, buf, cfg, out)
    cams = np.zeros((1, 21))
    cams[0, 0] = cams[0, 4] = cams[0, 8] = cams[0, 11] = 1.0
    cams[0, 12] = cams[0, 13] = 500.0
    mB = np.array([[0.01, 0.0, 0.0], [0.0, 0.01, 0.0]])
    idx = np.arange(2)
    Hs, uvh, depth = np.zeros((8, 6)), np.zeros((8, 2)), np.zeros(8)
    gate_blobs(spec, buf, cfg, cams, 0, mB, idx, Hs, uvh, depth, np.empty((2, 2, 2)), np.zeros((3, 2)), 0.05, 13.8)
    post_fit_ss(spec, buf, cams, 0, mB, idx, np.zeros((2, 2)), Hs, uvh, depth, 2.0)
    from fusion._layout import B_PM
    from fusion._layout import update_ws_size

    buf[B_PM:B_PM + N_ERR * N_ERR:N_ERR + 1] = 1e-4
    buf[2] = 1.0  # in front of the camera
    for fn in (correct_post_fit, correct_post_fit_gated):
        fn(spec, buf, cfg, cams, 0, mB, idx, np.full((2, 2), 250.0), Hs, np.zeros(8), uvh, depth, 0.25,
           np.zeros((0, 0)), np.zeros(update_ws_size(8)), 2.0)
