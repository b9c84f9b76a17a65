"""Numba kernels of the filters' hot path (the ``backend="numba"`` of :class:`fusion.params.FilterParams`).

The math is exactly that of the reference implementation in :mod:`fusion.filter_base`,
:mod:`fusion.riekf`, :mod:`fusion.liekf` and :mod:`fusion.mekf` (pure Python floats and numpy),
written as scalar loops and compiled: the same nominal integration (coning term, trapezoidal
specific force, renormalised quaternion), the same ``A`` (mean of the step's ends), the same
third-order ``Phi`` and ``Qd``, the same Joseph-form update factored by Cholesky on the ``(m, 6)``
non-zero columns of ``H``, the same retractions and reset Jacobians. The two backends agree to
rounding (``tests/fusion/test_filter_backends.py``); only the order of the sums in the matrix
products differs. The filter to run is an integer ``kind`` (``RIEKF``, ``LIEKF``, ``MEKF``): one
compiled kernel serves the three (and the indirect RIEKF, which is ``RIEKF`` here).

Block sparsity: ``A`` has 6 or 7 non-zero 3x3 blocks out of 25 and ``Phi`` is block upper
triangular (13 blocks); the products skip the blocks that are exactly zero (found at run time
from the numbers, so that skipping changes no result), and ``Phi P Phi^T`` is computed as
``Phi (Phi P)^T`` (``P`` is exactly symmetric: it is symmetrised after every step and update),
two products of a block-sparse left factor with a dense right one, row-wise.

No allocation in a step: the filter owns preallocated arrays that the kernels work in.

``buf`` (float64, ``N_BUF``) holds everything that defines the estimate except the time:
``x = [p (0:3), v (3:6), q wxyz (6:10), a_b (10:13), w_b (13:16)]``, the held IMU sample
(flag 16, time 17, rate 18:21, specific force 21:24) and ``P`` row-major (24:249).
``cfg`` (float64, ``N_CFG``) holds the parameters: see ``C_*``. ``cams`` (n_cam, 21):
``R_Ci_C`` row-major (0:9), ``t_Ci_C`` (9:12), ``fx, fy, cx, cy`` (12:16), ``dist`` (16:21).

Compiled on first use (``cache=True``: once per machine, then loaded from ``__pycache__``);
importing this module compiles nothing.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

RIEKF, LIEKF, MEKF = 0, 1, 2

from fusion._layout import (  # noqa: F401 - the layout, defined once (re-exported for callers)
    B_BA, B_BW, B_HA, B_HELD, B_HT, B_HW, B_P, B_PM, B_Q, B_V, C_G, C_GAP, C_LINEAR, C_MIN_DEPTH, C_QC, C_R,
    C_RESET, C_RESET_MIN2, C_STEP, C_TOL, N_BUF, N_CAM, N_CFG, N_MASK, N_WS_PRED, W_A2, W_A3, W_AD, W_PHI,
    W_QD, W_U, W_W, update_ws_size)

# columns of the error state a marker measurement depends on: dp (0:3), dtheta (6:9)
_HC0, _HC1, _HC2, _HC3, _HC4, _HC5 = 0, 1, 2, 6, 7, 8


# --------------------------------------------------------------------------- small helpers


@njit(**_JIT)
def _rot9(w, x, y, z):
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(**_JIT)
def _qexp(x, y, z):
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        w = 1.0 - a2 / 8.0
        s = 0.5 - a2 / 48.0
    else:
        a = math.sqrt(a2)
        w = math.cos(0.5 * a)
        s = math.sin(0.5 * a) / a
    return w, s * x, s * y, s * z


@njit(**_JIT)
def _qmul(w0, x0, y0, z0, w1, x1, y1, z1):
    """Hamilton product, renormalised (as filter_base._qmul)."""
    w = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
    x = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
    y = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
    z = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
    inv = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return w * inv, x * inv, y * inv, z * inv


@njit(**_JIT)
def _exp_jl(x, y, z):
    """``(Exp(phi), J_l(phi))`` row-major 9-tuples (as filter_base._exp_jl)."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-10:
        s1 = 1.0 - a2 / 6.0
        c1 = 0.5 - a2 / 24.0
        c2 = 1.0 / 6.0 - a2 / 120.0
    else:
        a = math.sqrt(a2)
        sa = math.sin(a)
        s1 = sa / a
        c1 = (1.0 - math.cos(a)) / a2
        c2 = (a - sa) / (a2 * a)
    xx, yy, zz, xy, xz, yz = x * x - a2, y * y - a2, z * z - a2, x * y, x * z, y * z
    E = (1.0 + c1 * xx, -s1 * z + c1 * xy, s1 * y + c1 * xz,
         s1 * z + c1 * xy, 1.0 + c1 * yy, -s1 * x + c1 * yz,
         -s1 * y + c1 * xz, s1 * x + c1 * yz, 1.0 + c1 * zz)
    J = (1.0 + c2 * xx, -c1 * z + c2 * xy, c1 * y + c2 * xz,
         c1 * z + c2 * xy, 1.0 + c2 * yy, -c1 * x + c2 * yz,
         -c1 * y + c2 * xz, c1 * x + c2 * yz, 1.0 + c2 * zz)
    return E, J


@njit(**_JIT)
def _set_skew(A, r0, c0, x, y, z):
    """Off-diagonal entries of ``[v]x`` into the 3x3 block at ``(r0, c0)`` (the diagonal is kept)."""
    A[r0, c0 + 1] = -z
    A[r0, c0 + 2] = y
    A[r0 + 1, c0] = z
    A[r0 + 1, c0 + 2] = -x
    A[r0 + 2, c0] = -y
    A[r0 + 2, c0 + 1] = x


@njit(**_JIT)
def _mat(buf, off):
    return buf[off:off + 225].reshape((15, 15))


# --------------------------------------------------------------------------- block-sparse products


@njit(**_JIT)
def _block_mask(M, mask):
    for bi in range(5):
        for bj in range(5):
            nz = False
            for i in range(3):
                for j in range(3):
                    if M[3 * bi + i, 3 * bj + j] != 0.0:
                        nz = True
            mask[bi, bj] = nz


@njit(**_JIT)
def _sparse_left_mul(L, mL, B, out):
    """``out = L @ B`` (15x15), ``L`` block-sparse with mask ``mL``, ``B`` dense; row-wise."""
    for bi in range(5):
        for r in range(3 * bi, 3 * bi + 3):
            for c in range(15):
                out[r, c] = 0.0
        for bk in range(5):
            if not mL[bi, bk]:
                continue
            for r in range(3 * bi, 3 * bi + 3):
                for k in range(3 * bk, 3 * bk + 3):
                    a = L[r, k]
                    for c in range(15):
                        out[r, c] += a * B[k, c]


@njit(**_JIT)
def _sparse_mul(L, mL, Rt, mR, out, mOut):
    """``out = L @ Rt`` (15x15) with both factors block-sparse; sets ``mOut``."""
    for bi in range(5):
        for bj in range(5):
            any_ = False
            for i in range(3):
                for j in range(3):
                    out[3 * bi + i, 3 * bj + j] = 0.0
            for bk in range(5):
                if mL[bi, bk] and mR[bk, bj]:
                    any_ = True
                    for i in range(3 * bi, 3 * bi + 3):
                        for k in range(3 * bk, 3 * bk + 3):
                            a = L[i, k]
                            for j in range(3 * bj, 3 * bj + 3):
                                out[i, j] += a * Rt[k, j]
            mOut[bi, bj] = any_


# --------------------------------------------------------------------------- prediction


@njit(**_JIT)
def _fill_A(kind, A, R0, R1, o0x, o0y, o0z, o1x, o1y, o1z, ah0, ah1, f0, f1):
    """The varying entries of ``A`` (riekf/liekf/mekf ``_fill_A``); constant ones are set once."""
    if kind == RIEKF:
        fx = 0.5 * (f0[0] + f1[0])
        fy = 0.5 * (f0[1] + f1[1])
        fz = 0.5 * (f0[2] + f1[2])
        wx = 0.5 * (R0[0] * o0x + R0[1] * o0y + R0[2] * o0z + R1[0] * o1x + R1[1] * o1y + R1[2] * o1z)
        wy = 0.5 * (R0[3] * o0x + R0[4] * o0y + R0[5] * o0z + R1[3] * o1x + R1[4] * o1y + R1[5] * o1z)
        wz = 0.5 * (R0[6] * o0x + R0[7] * o0y + R0[8] * o0z + R1[6] * o1x + R1[7] * o1y + R1[8] * o1z)
        _set_skew(A, 3, 6, -fx, -fy, -fz)
        _set_skew(A, 9, 9, wx, wy, wz)
        _set_skew(A, 12, 12, wx, wy, wz)
    elif kind == LIEKF:
        mx = -0.5 * (o0x + o1x)
        my = -0.5 * (o0y + o1y)
        mz = -0.5 * (o0z + o1z)
        _set_skew(A, 0, 0, mx, my, mz)
        _set_skew(A, 3, 3, mx, my, mz)
        _set_skew(A, 6, 6, mx, my, mz)
        _set_skew(A, 3, 6, -0.5 * (ah0[0] + ah1[0]), -0.5 * (ah0[1] + ah1[1]), -0.5 * (ah0[2] + ah1[2]))
    else:  # MEKF: -R [a]x at (v, theta), -R at (v, a), -[w]x at (theta, theta)
        for r in range(3):
            i = 3 * r
            A[3 + r, 6] = -0.5 * (R0[i + 1] * ah0[2] - R0[i + 2] * ah0[1] + R1[i + 1] * ah1[2] - R1[i + 2] * ah1[1])
            A[3 + r, 7] = -0.5 * (R0[i + 2] * ah0[0] - R0[i] * ah0[2] + R1[i + 2] * ah1[0] - R1[i] * ah1[2])
            A[3 + r, 8] = -0.5 * (R0[i] * ah0[1] - R0[i + 1] * ah0[0] + R1[i] * ah1[1] - R1[i + 1] * ah1[0])
            for c in range(3):
                A[3 + r, 9 + c] = -0.5 * (R0[i + c] + R1[i + c])
        _set_skew(A, 6, 6, -0.5 * (o0x + o1x), -0.5 * (o0y + o1y), -0.5 * (o0z + o1z))


@njit(**_JIT)
def _discretise(A, cfg, dt, ws, wm):
    """``Phi`` (ws W_PHI) and ``Qd`` (ws W_QD) of ``A`` over ``dt`` (filter_base._discretise)."""
    Ad = _mat(ws, W_AD)
    A2 = _mat(ws, W_A2)
    A3 = _mat(ws, W_A3)
    Phi = _mat(ws, W_PHI)
    Qd = _mat(ws, W_QD)
    mA = wm[0:25].reshape((5, 5))
    m2 = wm[25:50].reshape((5, 5))
    m3 = wm[50:75].reshape((5, 5))
    mP = wm[75:100].reshape((5, 5))
    for i in range(15):
        for j in range(15):
            Ad[i, j] = A[i, j] * dt
    _block_mask(Ad, mA)
    _sparse_mul(Ad, mA, Ad, mA, A2, m2)
    _sparse_mul(A2, m2, Ad, mA, A3, m3)
    for i in range(15):
        for j in range(15):
            Phi[i, j] = A3[i, j] * (1.0 / 6.0) + 0.5 * A2[i, j] + Ad[i, j]
        Phi[i, i] += 1.0
    for bi in range(5):
        for bj in range(5):
            mP[bi, bj] = mA[bi, bj] or m2[bi, bj] or m3[bi, bj] or bi == bj
    # X = A Qc A^T dt^2 (Qc diagonal), into W as scratch; then Y = (X + A2 Qc) / 6 + A Qc / 2
    X = _mat(ws, W_W)
    for bi in range(5):
        for bj in range(5):
            for i in range(3 * bi, 3 * bi + 3):
                for j in range(3 * bj, 3 * bj + 3):
                    X[i, j] = 0.0
            for bk in range(5):
                if mA[bi, bk] and mA[bj, bk]:
                    for i in range(3 * bi, 3 * bi + 3):
                        for j in range(3 * bj, 3 * bj + 3):
                            s = X[i, j]
                            for k in range(3 * bk, 3 * bk + 3):
                                s += (Ad[i, k] * cfg[C_QC + k]) * Ad[j, k]
                            X[i, j] = s
    for i in range(15):
        for j in range(15):
            q = cfg[C_QC + j]
            X[i, j] = (X[i, j] + A2[i, j] * q) * (1.0 / 6.0) + 0.5 * (Ad[i, j] * q)
    for i in range(15):
        for j in range(15):
            Qd[i, j] = X[i, j] + X[j, i]
        Qd[i, i] += cfg[C_QC + i]
    for i in range(15):
        for j in range(15):
            Qd[i, j] *= dt


@njit(**_JIT)
def _propagate_cov(A, cfg, dt, P, ws, wm):
    """``P <- Phi P Phi^T + Qd``, symmetrised (filter_base._propagate_cov)."""
    _discretise(A, cfg, dt, ws, wm)
    Phi = _mat(ws, W_PHI)
    Qd = _mat(ws, W_QD)
    W = _mat(ws, W_W)
    T = _mat(ws, W_A2)  # A2, A3 are free now
    mP = wm[75:100].reshape((5, 5))
    _sparse_left_mul(Phi, mP, P, W)  # W = Phi P
    for i in range(15):
        for j in range(15):
            T[i, j] = W[j, i]  # T = (Phi P)^T = P Phi^T (P symmetric)
    _sparse_left_mul(Phi, mP, T, W)  # W = Phi P Phi^T
    for i in range(15):
        for j in range(i, 15):
            v = 0.5 * ((W[i, j] + Qd[i, j]) + (W[j, i] + Qd[j, i]))
            P[i, j] = v
            P[j, i] = v


@njit(**_JIT)
def _step(kind, buf, A, cfg, u, dt, ws, wm):
    """One step (filter_base._step): nominal state, ``A``, covariance. ``u = [w0, a0, w1, a1]``."""
    bw0, bw1, bw2 = buf[B_BW], buf[B_BW + 1], buf[B_BW + 2]
    ba0, ba1, ba2 = buf[B_BA], buf[B_BA + 1], buf[B_BA + 2]
    o0x, o0y, o0z = u[0] - bw0, u[1] - bw1, u[2] - bw2
    o1x, o1y, o1z = u[6] - bw0, u[7] - bw1, u[8] - bw2
    h = 0.5 * dt
    c = dt * dt / 12.0
    px = h * (o0x + o1x) + c * (o0y * o1z - o0z * o1y)
    py = h * (o0y + o1y) + c * (o0z * o1x - o0x * o1z)
    pz = h * (o0z + o1z) + c * (o0x * o1y - o0y * o1x)
    ang2 = px * px + py * py + pz * pz
    if ang2 < 1e-10:
        dw = 1.0 - ang2 / 8.0
        s = 0.5 - ang2 / 48.0
    else:
        ang = math.sqrt(ang2)
        dw = math.cos(0.5 * ang)
        s = math.sin(0.5 * ang) / ang
    dx, dy, dz = s * px, s * py, s * pz
    qw, qx, qy, qz = buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3]
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q1w, q1x, q1y, q1z = nw * inv, nx * inv, ny * inv, nz * inv
    R0 = _rot9(qw, qx, qy, qz)
    R1 = _rot9(q1w, q1x, q1y, q1z)
    ah0 = (u[3] - ba0, u[4] - ba1, u[5] - ba2)
    ah1 = (u[9] - ba0, u[10] - ba1, u[11] - ba2)
    f0 = (R0[0] * ah0[0] + R0[1] * ah0[1] + R0[2] * ah0[2], R0[3] * ah0[0] + R0[4] * ah0[1] + R0[5] * ah0[2],
          R0[6] * ah0[0] + R0[7] * ah0[1] + R0[8] * ah0[2])
    f1 = (R1[0] * ah1[0] + R1[1] * ah1[1] + R1[2] * ah1[2], R1[3] * ah1[0] + R1[4] * ah1[1] + R1[5] * ah1[2],
          R1[6] * ah1[0] + R1[7] * ah1[1] + R1[8] * ah1[2])
    dt2 = dt * dt
    for i in range(3):
        g = cfg[C_G + i]
        p = buf[B_P + i]
        v = buf[B_V + i]
        buf[B_P + i] = p + v * dt + (0.5 * g + (2.0 * f0[i] + f1[i]) / 6.0) * dt2
        buf[B_V + i] = v + (g + 0.5 * (f0[i] + f1[i])) * dt
    buf[B_Q] = q1w
    buf[B_Q + 1] = q1x
    buf[B_Q + 2] = q1y
    buf[B_Q + 3] = q1z
    _fill_A(kind, A, R0, R1, o0x, o0y, o0z, o1x, o1y, o1z, ah0, ah1, f0, f1)
    _propagate_cov(A, cfg, dt, _mat(buf, B_PM), ws, wm)


@njit(**_JIT)
def _integrate(kind, buf, A, cfg, ws, wm, dt):
    """``dt`` split into sub-steps of at most ``max_step`` (filter_base._integrate); the end inputs
    are in ``ws[W_U:W_U + 12]``. Returns the number of steps."""
    n = max(1, int(math.ceil(dt / cfg[C_STEP] - 1e-9)))
    u = ws[W_U:W_U + 12]
    if n == 1:
        _step(kind, buf, A, cfg, u, dt, ws, wm)
        return 1
    w0x, w0y, w0z, a0x, a0y, a0z = u[0], u[1], u[2], u[3], u[4], u[5]
    w1x, w1y, w1z, a1x, a1y, a1z = u[6], u[7], u[8], u[9], u[10], u[11]
    h = dt / n
    for i in range(n):
        s0 = i / n
        s1 = (i + 1) / n
        u[0] = w0x + s0 * (w1x - w0x)
        u[1] = w0y + s0 * (w1y - w0y)
        u[2] = w0z + s0 * (w1z - w0z)
        u[3] = a0x + s0 * (a1x - a0x)
        u[4] = a0y + s0 * (a1y - a0y)
        u[5] = a0z + s0 * (a1z - a0z)
        u[6] = w0x + s1 * (w1x - w0x)
        u[7] = w0y + s1 * (w1y - w0y)
        u[8] = w0z + s1 * (w1z - w0z)
        u[9] = a0x + s1 * (a1x - a0x)
        u[10] = a0y + s1 * (a1y - a0y)
        u[11] = a0z + s1 * (a1z - a0z)
        _step(kind, buf, A, cfg, u, h, ws, wm)
    return n


@njit(**_JIT)
def _hold(buf, t1, w, a):
    buf[B_HELD] = 1.0
    buf[B_HT] = t1
    for i in range(3):
        buf[B_HW + i] = w[i]
        buf[B_HA + i] = a[i]


@njit(**_JIT)
def propagate(kind, buf, A, cfg, ws, wm, w, a, t0, t1):
    """:meth:`InertialFilter.propagate` for the common cases. Returns the number of steps (> 0,
    moved, sample held), 0 (interval within the time tolerance: held only), -1 (out of order:
    nothing done), -2 (gap: nothing done), -3 (non-finite input: nothing done), -4 (no held
    sample: nothing done)."""
    for i in range(3):
        if not (math.isfinite(w[i]) and math.isfinite(a[i])):
            return -3
    if not math.isfinite(t1):
        return -3
    dt = t1 - t0
    if dt < -cfg[C_TOL]:
        return -1
    if dt > cfg[C_GAP]:
        return -2
    if not dt > cfg[C_TOL]:
        _hold(buf, t1, w, a)
        return 0
    if buf[B_HELD] == 0.0:
        return -4
    u = ws[W_U:W_U + 12]
    if cfg[C_LINEAR] != 0.0:
        th = buf[B_HT]
        s = (t0 - th) / (t1 - th)
        for i in range(3):
            wh = buf[B_HW + i]
            ah = buf[B_HA + i]
            u[i] = wh + s * (w[i] - wh)
            u[3 + i] = ah + s * (a[i] - ah)
            u[6 + i] = w[i]
            u[9 + i] = a[i]
    else:
        for i in range(3):
            u[i] = u[6 + i] = buf[B_HW + i]
            u[3 + i] = u[9 + i] = buf[B_HA + i]
    n = _integrate(kind, buf, A, cfg, ws, wm, dt)
    _hold(buf, t1, w, a)
    return n


@njit(**_JIT)
def integrate(kind, buf, A, cfg, ws, wm, w0, a0, w1, a1, dt):
    """Integrate ``dt`` with the end inputs given (no time checks); the number of steps."""
    u = ws[W_U:W_U + 12]
    for i in range(3):
        u[i] = w0[i]
        u[3 + i] = a0[i]
        u[6 + i] = w1[i]
        u[9 + i] = a1[i]
    return _integrate(kind, buf, A, cfg, ws, wm, dt)


@njit(**_JIT)
def integrate_held(kind, buf, A, cfg, ws, wm, dt):
    """Integrate ``dt`` holding the held sample (zero-order hold); the number of steps."""
    u = ws[W_U:W_U + 12]
    for i in range(3):
        u[i] = u[6 + i] = buf[B_HW + i]
        u[3 + i] = u[9 + i] = buf[B_HA + i]
    return _integrate(kind, buf, A, cfg, ws, wm, dt)


@njit(**_JIT)
def discretise(A, cfg, dt):
    """``(Phi, Qd)`` copies (for tests)."""
    ws = np.zeros(N_WS_PRED)
    wm = np.zeros(N_MASK, dtype=np.bool_)
    _discretise(A, cfg, dt, ws, wm)
    return _mat(ws, W_PHI).copy(), _mat(ws, W_QD).copy()


# --------------------------------------------------------------------------- pixel model


@njit(**_JIT)
def _pixel_rows(kind, buf, cams, cam, mB, idx, k, Hs, uvh, depth, row0):
    """Marker positions, projection and ``H`` (as filter_base._pixel_model) of markers ``idx[:k]``
    in camera ``cam``: ``uvh[row0 + i]``, ``Hs[2 (row0 + i) : 2 (row0 + i) + 2]``, ``depth[row0 + i]``."""
    C = cams[cam]
    t0, t1, t2 = C[9], C[10], C[11]
    fx, fy, cx, cy = C[12], C[13], C[14], C[15]
    k1, k2, p1, p2, k3 = C[16], C[17], C[18], C[19], C[20]
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    px, py, pz = buf[B_P], buf[B_P + 1], buf[B_P + 2]
    body_p = kind == LIEKF
    body_th = kind == LIEKF or kind == MEKF
    M = (C[0] * R[0] + C[1] * R[3] + C[2] * R[6], C[0] * R[1] + C[1] * R[4] + C[2] * R[7],
         C[0] * R[2] + C[1] * R[5] + C[2] * R[8],
         C[3] * R[0] + C[4] * R[3] + C[5] * R[6], C[3] * R[1] + C[4] * R[4] + C[5] * R[7],
         C[3] * R[2] + C[4] * R[5] + C[5] * R[8],
         C[6] * R[0] + C[7] * R[3] + C[8] * R[6], C[6] * R[1] + C[7] * R[4] + C[8] * R[7],
         C[6] * R[2] + C[7] * R[5] + C[8] * R[8])
    for n in range(k):
        i = idx[n]
        a, b, d = mB[i, 0], mB[i, 1], mB[i, 2]
        rx = R[0] * a + R[1] * b + R[2] * d
        ry = R[3] * a + R[4] * b + R[5] * d
        rz = R[6] * a + R[7] * b + R[8] * d
        mx, my, mz = px + rx, py + ry, pz + rz
        X0 = C[0] * mx + C[1] * my + C[2] * mz + t0
        X1 = C[3] * mx + C[4] * my + C[5] * mz + t1
        X2 = C[6] * mx + C[7] * my + C[8] * mz + t2
        iz = 1.0 / X2 if X2 != 0.0 else np.inf
        x = X0 * iz
        y = X1 * iz
        xx, yy, xy = x * x, y * y, x * y
        r2 = xx + yy
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)
        yd = y * rad + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy
        off = 2.0 * xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
        d00 = fx * (rad + 2.0 * xx * dr + 2.0 * p1 * y + 6.0 * p2 * x) * iz
        d01 = fx * off * iz
        d10 = fy * off * iz
        d11 = fy * (rad + 2.0 * yy * dr + 6.0 * p1 * y + 2.0 * p2 * x) * iz
        d02 = -(d00 * x + d01 * y)
        d12 = -(d10 * x + d11 * y)
        r = row0 + n
        uvh[r, 0] = fx * xd + cx
        uvh[r, 1] = fy * yd + cy
        depth[r] = X2
        J = (d00 * C[0] + d01 * C[3] + d02 * C[6], d00 * C[1] + d01 * C[4] + d02 * C[7],
             d00 * C[2] + d01 * C[5] + d02 * C[8],
             d10 * C[0] + d11 * C[3] + d12 * C[6], d10 * C[1] + d11 * C[4] + d12 * C[7],
             d10 * C[2] + d11 * C[5] + d12 * C[8])
        JR = (d00 * M[0] + d01 * M[3] + d02 * M[6], d00 * M[1] + d01 * M[4] + d02 * M[7],
              d00 * M[2] + d01 * M[5] + d02 * M[8],
              d10 * M[0] + d11 * M[3] + d12 * M[6], d10 * M[1] + d11 * M[4] + d12 * M[7],
              d10 * M[2] + d11 * M[5] + d12 * M[8])
        hp = JR if body_p else J
        j = JR if body_th else J
        if body_th:
            lx, ly, lz = a, b, d
        else:
            lx, ly, lz = rx, ry, rz
        h0 = 2 * r
        Hs[h0, 0] = hp[0]
        Hs[h0, 1] = hp[1]
        Hs[h0, 2] = hp[2]
        Hs[h0, 3] = ly * j[2] - lz * j[1]
        Hs[h0, 4] = lz * j[0] - lx * j[2]
        Hs[h0, 5] = lx * j[1] - ly * j[0]
        Hs[h0 + 1, 0] = hp[3]
        Hs[h0 + 1, 1] = hp[4]
        Hs[h0 + 1, 2] = hp[5]
        Hs[h0 + 1, 3] = ly * j[5] - lz * j[4]
        Hs[h0 + 1, 4] = lz * j[3] - lx * j[5]
        Hs[h0 + 1, 5] = lx * j[4] - ly * j[3]


@njit(**_JIT)
def pixel_model(kind, buf, cams, cam, mB, idx):
    """``(uv_hat (k, 2), Hs (k, 2, 6), depth (k,))`` of markers ``idx`` (filter_base._pixel_model)."""
    k = len(idx)
    uvh = np.empty((k, 2))
    Hs = np.empty((2 * k, 6))
    depth = np.empty(k)
    _pixel_rows(kind, buf, cams, cam, mB, idx, k, Hs, uvh, depth, 0)
    return uvh, Hs.reshape((k, 2, 6)), depth


@njit(**_JIT)
def predict_markers(kind, buf, cams, cam, mB, idx, Hs, uv, H, depth):
    """``uv (n, 2)``, ``H (n, 2, 15)`` (zero on entry) and ``depth (n,)`` of every marker
    (InertialFilter.predict_markers; the outputs are allocated by the caller: numba's boxing of a
    returned array costs more than the allocation). ``idx = arange(n)``, ``Hs (>= 2 n, 6)`` scratch."""
    n = mB.shape[0]
    _pixel_rows(kind, buf, cams, cam, mB, idx, n, Hs, uv, depth, 0)
    for i in range(n):
        for r in range(2):
            for c in range(3):
                H[i, r, c] = Hs[2 * i + r, c]
                H[i, r, 6 + c] = Hs[2 * i + r, 3 + c]


@njit(**_JIT)
def innovation_cov(kind, buf, cfg, cams, cam, mB, idx, Hs, uvh, depth, S):
    """``S (n, 2, 2) = H_i P H_i^T + sigma_px^2 I`` of every marker (InertialFilter.innovation_cov)
    into the caller's ``S``; ``Hs``, ``uvh``, ``depth`` scratch, ``idx = arange(n)``."""
    n = mB.shape[0]
    _pixel_rows(kind, buf, cams, cam, mB, idx, n, Hs, uvh, depth, 0)
    P = _mat(buf, B_PM)
    cols = (_HC0, _HC1, _HC2, _HC3, _HC4, _HC5)
    Pp = np.empty((6, 6))
    for a in range(6):
        for b in range(6):
            Pp[a, b] = P[cols[a], cols[b]]
    for i in range(n):
        for r in range(2):
            hr = 2 * i + r
            for s in range(2):
                hs = 2 * i + s
                acc = 0.0
                for a in range(6):
                    t = 0.0
                    for b in range(6):
                        t += Pp[a, b] * Hs[hs, b]
                    acc += Hs[hr, a] * t
                S[i, r, s] = acc
        S[i, 0, 0] += cfg[C_R]
        S[i, 1, 1] += cfg[C_R]


@njit(**_JIT)
def check_idx(idx, n_markers):
    """0 when every index is in range and used once, else 1."""
    k = len(idx)
    for a in range(k):
        if idx[a] < 0 or idx[a] >= n_markers:
            return 1
        for b in range(a):
            if idx[b] == idx[a]:
                return 1
    return 0


@njit(**_JIT)
def stack_pixels(kind, buf, cfg, cams, cam, mB, idx, uv, Hs, y, uvh, depth, row0):
    """Append the usable markers of one camera (depth above ``min_depth``, finite blob) to the
    stacked update rows ``Hs (2 m, 6)``, ``y (2 m,)`` from marker row ``row0``; the new row count.
    ``uvh``, ``depth`` (at least ``row0 + k`` rows) are scratch."""
    k = len(idx)
    _pixel_rows(kind, buf, cams, cam, mB, idx, k, Hs, uvh, depth, row0)
    m = row0
    for n in range(k):
        r = row0 + n
        if depth[r] > cfg[C_MIN_DEPTH] and math.isfinite(uv[n, 0]) and math.isfinite(uv[n, 1]):
            if m != r:
                for c in range(6):
                    Hs[2 * m, c] = Hs[2 * r, c]
                    Hs[2 * m + 1, c] = Hs[2 * r + 1, c]
            y[2 * m] = uv[n, 0] - uvh[r, 0]
            y[2 * m + 1] = uv[n, 1] - uvh[r, 1]
            m += 1
    return m


# --------------------------------------------------------------------------- correction


@njit(**_JIT)
def _retract(kind, buf, d):
    """``x <- x (+) dx`` (the subclasses' ``_retract``), prior attitude for the rotated parts."""
    qw, qx, qy, qz = buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3]
    R = _rot9(qw, qx, qy, qz)
    ew, ex, ey, ez = _qexp(d[6], d[7], d[8])
    if kind == RIEKF:
        for i in range(3):
            buf[B_P + i] += d[i]
            buf[B_V + i] += d[3 + i]
        nq = _qmul(ew, ex, ey, ez, qw, qx, qy, qz)
        for i in range(3):  # R^T d
            buf[B_BA + i] += R[i] * d[9] + R[3 + i] * d[10] + R[6 + i] * d[11]
            buf[B_BW + i] += R[i] * d[12] + R[3 + i] * d[13] + R[6 + i] * d[14]
    else:
        if kind == LIEKF:
            for i in range(3):  # R d
                buf[B_P + i] += R[3 * i] * d[0] + R[3 * i + 1] * d[1] + R[3 * i + 2] * d[2]
                buf[B_V + i] += R[3 * i] * d[3] + R[3 * i + 1] * d[4] + R[3 * i + 2] * d[5]
        else:
            for i in range(3):
                buf[B_P + i] += d[i]
                buf[B_V + i] += d[3 + i]
        nq = _qmul(qw, qx, qy, qz, ew, ex, ey, ez)
        for i in range(3):
            buf[B_BA + i] += d[9 + i]
            buf[B_BW + i] += d[12 + i]
    buf[B_Q] = nq[0]
    buf[B_Q + 1] = nq[1]
    buf[B_Q + 2] = nq[2]
    buf[B_Q + 3] = nq[3]


@njit(**_JIT)
def retract(kind, buf, dx):
    _retract(kind, buf, dx)


@njit(**_JIT)
def _rows_times(P, r0, J, tmp):
    """``P[r0:r0+3, :] <- J P[r0:r0+3, :]`` (J row-major 9-tuple)."""
    for i in range(3):
        for c in range(15):
            tmp[i, c] = J[3 * i] * P[r0, c] + J[3 * i + 1] * P[r0 + 1, c] + J[3 * i + 2] * P[r0 + 2, c]
    for i in range(3):
        for c in range(15):
            P[r0 + i, c] = tmp[i, c]


@njit(**_JIT)
def _cols_times(P, c0, J, tmp):
    """``P[:, c0:c0+3] <- P[:, c0:c0+3] J^T``."""
    for r in range(15):
        for j in range(3):
            tmp[j, r] = P[r, c0] * J[3 * j] + P[r, c0 + 1] * J[3 * j + 1] + P[r, c0 + 2] * J[3 * j + 2]
    for r in range(15):
        for j in range(3):
            P[r, c0 + j] = tmp[j, r]


@njit(**_JIT)
def _reset(kind, Pn, d, tmp):
    """``Pn <- J Pn J^T`` with the block-diagonal reset Jacobian of the retraction (the
    subclasses' ``_reset_jacobian``)."""
    if kind == RIEKF:
        E, Jl = _exp_jl(d[6], d[7], d[8])
        blocks = (6, 9, 12)
        for b in blocks:
            J = Jl if b == 6 else E
            _rows_times(Pn, b, J, tmp)
        for b in blocks:
            J = Jl if b == 6 else E
            _cols_times(Pn, b, J, tmp)
    elif kind == LIEKF:
        Et, Jr = _exp_jl(-d[6], -d[7], -d[8])
        blocks = (0, 3, 6)
        for b in blocks:
            J = Jr if b == 6 else Et
            _rows_times(Pn, b, J, tmp)
        for b in blocks:
            J = Jr if b == 6 else Et
            _cols_times(Pn, b, J, tmp)
    else:
        _, Jr = _exp_jl(-d[6], -d[7], -d[8])
        _rows_times(Pn, 6, Jr, tmp)
        _cols_times(Pn, 6, Jr, tmp)


@njit(**_JIT)
def update(kind, buf, cfg, Hs, y, m, r_px, Rm, use_Rm, ws):
    """Kalman update (filter_base._update) with ``H`` given by its ``(m, 6)`` columns ``[dp, dtheta]``
    (``Hs[:m]``), innovation ``y[:m]`` and noise ``r_px I`` or ``Rm (m, m)`` when
    ``use_Rm``. Returns the NIS, or NaN when refused (``S`` not positive definite or a non-finite
    result; the state is left unchanged)."""
    P = _mat(buf, B_PM)
    cols = (_HC0, _HC1, _HC2, _HC3, _HC4, _HC5)
    o = 0
    PHt = ws[o:o + 15 * m].reshape((15, m))
    o += 15 * m
    L = ws[o:o + m * m].reshape((m, m))
    o += m * m
    X = ws[o:o + 16 * m].reshape((m, 16))
    o += 16 * m
    MHt = ws[o:o + 15 * m].reshape((15, m))
    o += 15 * m
    M = ws[o:o + 225].reshape((15, 15))
    o += 225
    Pn = ws[o:o + 225].reshape((15, 15))
    o += 225
    dx = ws[o:o + 15]
    o += 15
    tmp = ws[o:o + 45].reshape((3, 15))
    # P H^T (15, m)
    for i in range(15):
        for r in range(m):
            s = 0.0
            for c in range(6):
                s += P[i, cols[c]] * Hs[r, c]
            PHt[i, r] = s
    # S = H P H^T + R (lower triangle), Cholesky in place (LAPACK dpotrf's test: pivot > 0)
    for r in range(m):
        for s_ in range(r + 1):
            acc = 0.0
            for c in range(6):
                acc += Hs[r, c] * PHt[cols[c], s_]
            L[r, s_] = acc + (Rm[r, s_] if use_Rm else (r_px if r == s_ else 0.0))
    for j in range(m):
        d = L[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return np.nan
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, m):
            s = L[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    # X = S^-1 [H P | y] (m, 16): forward then backward substitution
    for r in range(m):
        for c in range(15):
            X[r, c] = PHt[c, r]
        X[r, 15] = y[r]
    for r in range(m):
        lrr = L[r, r]
        for k in range(r):
            lrk = L[r, k]
            for c in range(16):
                X[r, c] -= lrk * X[k, c]
        for c in range(16):
            X[r, c] /= lrr
    for r in range(m - 1, -1, -1):
        lrr = L[r, r]
        for k in range(r + 1, m):
            lkr = L[k, r]
            for c in range(16):
                X[r, c] -= lkr * X[k, c]
        for c in range(16):
            X[r, c] /= lrr
    nis = 0.0
    for r in range(m):
        nis += y[r] * X[r, 15]
    dd = 0.0
    for i in range(15):
        s = 0.0
        for r in range(m):
            s += PHt[i, r] * X[r, 15]
        dx[i] = s
        dd += s * s
    if not (math.isfinite(nis) and math.isfinite(dd)):
        return np.nan
    # Joseph form: M = P - K (H P);  P+ = M - (M H^T - K R) K^T, K^T = X[:, :15]
    for i in range(15):
        for j in range(15):
            s = P[i, j]
            for r in range(m):
                s -= X[r, i] * PHt[j, r]
            M[i, j] = s
    for i in range(15):
        for r in range(m):
            s = 0.0
            for c in range(6):
                s += M[i, cols[c]] * Hs[r, c]
            if use_Rm:
                for q in range(m):
                    s -= X[q, i] * Rm[q, r]
            else:
                s -= r_px * X[r, i]
            MHt[i, r] = s
    for i in range(15):
        for j in range(15):
            s = M[i, j]
            for r in range(m):
                s -= MHt[i, r] * X[r, j]
            Pn[i, j] = s
    _retract(kind, buf, dx)
    if cfg[C_RESET] != 0.0 and dx[6] * dx[6] + dx[7] * dx[7] + dx[8] * dx[8] > cfg[C_RESET_MIN2]:
        _reset(kind, Pn, dx, tmp)
    for i in range(15):
        for j in range(i, 15):
            v = 0.5 * (Pn[i, j] + Pn[j, i])
            P[i, j] = v
            P[j, i] = v
    return nis


# --------------------------------------------------------------------------- covariance views


@njit(**_JIT)
def pose_cov(kind, buf, out):
    """(6, 6) covariance of ``[dp_C, dtheta_C]`` (InertialFilter.pose_covariance) into ``out``:
    ``T P[pose] T^T`` with ``T = diag(R or I, R)`` for the rotated errors of the LIEKF / MEKF."""
    P = _mat(buf, B_PM)
    cols = (_HC0, _HC1, _HC2, _HC3, _HC4, _HC5)
    if kind == RIEKF:
        for a in range(6):
            for b in range(6):
                out[a, b] = P[cols[a], cols[b]]
        return
    R = _rot9(buf[B_Q], buf[B_Q + 1], buf[B_Q + 2], buf[B_Q + 3])
    rot_p = kind == LIEKF
    # W = T Pp (row blocks rotated), then out = W T^T (column blocks rotated)
    W = np.empty((6, 6))
    for a in range(6):
        rb = a // 3
        i = a - 3 * rb
        for b in range(6):
            if rb == 0 and not rot_p:
                W[a, b] = P[cols[a], cols[b]]
            else:
                s = 0.0
                for k in range(3):
                    s += R[3 * i + k] * P[cols[3 * rb + k], cols[b]]
                W[a, b] = s
    for a in range(6):
        for b in range(6):
            cb = b // 3
            j = b - 3 * cb
            if cb == 0 and not rot_p:
                out[a, b] = W[a, b]
            else:
                s = 0.0
                for k in range(3):
                    s += W[a, 3 * cb + k] * R[3 * j + k]
                out[a, b] = s


# --------------------------------------------------------------------------- warm-up


def warm_up() -> None:
    """Call every kernel of the product's path once on dummy data of the filters' argument types,
    so that they are compiled (first time on a machine) or loaded from the cache now rather than
    inside the first IMU sample or camera frame. The test-only kernels (``discretise``,
    ``pixel_model``) compile on their first use."""
    kind = RIEKF
    buf = np.zeros(N_BUF)
    buf[B_Q] = 1.0
    P = buf[B_PM:].reshape((15, 15))
    for i in range(15):
        P[i, i] = 1e-4
    A = np.zeros((15, 15))
    cfg = np.zeros(N_CFG)
    cfg[C_TOL], cfg[C_GAP], cfg[C_STEP], cfg[C_MIN_DEPTH], cfg[C_R] = 1e-7, 0.5, 0.005, 0.05, 0.25
    ws, wm = np.zeros(N_WS_PRED), np.zeros(N_MASK, dtype=np.bool_)
    w, a = np.zeros(3), np.array([0.0, -9.81, 0.0])
    propagate(kind, buf, A, cfg, ws, wm, w, a, 0.0, 0.0)  # holds
    propagate(kind, buf, A, cfg, ws, wm, w, a, 0.0, 0.004)
    integrate(kind, buf, A, cfg, ws, wm, w, a, w, a, 0.004)
    integrate_held(kind, buf, A, cfg, ws, wm, 0.004)
    cams = np.zeros((1, N_CAM))
    cams[0, 0] = cams[0, 4] = cams[0, 8] = 1.0
    cams[0, 11] = 1.0
    cams[0, 12] = cams[0, 13] = 500.0
    mB = np.array([[0.01, 0.0, 0.0], [0.0, 0.01, 0.0]])
    idx = np.arange(2)
    cap = 8
    Hs, y, uvh, depth = np.zeros((cap, 6)), np.zeros(cap), np.zeros((cap, 2)), np.zeros(cap)
    predict_markers(kind, buf, cams, 0, mB, idx, Hs, np.empty((2, 2)), np.zeros((2, 2, 15)), np.empty(2))
    innovation_cov(kind, buf, cfg, cams, 0, mB, idx, Hs, uvh, depth, np.empty((2, 2, 2)))
    check_idx(idx, 2)
    uv = np.zeros((2, 2))
    n = stack_pixels(kind, buf, cfg, cams, 0, mB, idx, uv, Hs, y, uvh, depth, 0)
    wsu = np.zeros(update_ws_size(cap))
    update(kind, buf, cfg, Hs, y, 2 * n, 0.25, np.zeros((0, 0)), False, wsu)
    update(kind, buf, cfg, Hs, y, 3, 0.0, np.eye(3) * 1e-6, True, wsu)
    retract(kind, buf, np.zeros(15))
    pose_cov(kind, buf, np.empty((6, 6)))
