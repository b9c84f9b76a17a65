"""Compiled kernels of the several-bodies path: the optical-only body filter's prediction, relative
poses and tool tips (the one implementation; :mod:`fusion.body_filter` and :mod:`fusion.relative`
call them and state the math).

Every IMU sample of a navigation rig predicts each optical-only body to that instant and composes
every body with the reference (``XToReference``) and its tip, with covariances: written with small
numpy arrays this cost about 1 ms per sample for three bodies (a dozen 3x3 and 6x6 products,
quaternion conversions, an eigenvalue), as much as the rest of the tracker; compiled, a few
microseconds. Scalar loops, no allocation beyond the results, ``cache=True`` (compiled once per
machine; :func:`fusion.tracker.warm_up` loads them). Conventions as :mod:`rotations.so3`
(Hamilton, ``wxyz``, ``w >= 0``) and :mod:`fusion.relative` (``[dp, dtheta]``, left perturbation).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import _kernels as _fk  # the camera model of the filters (one compiled implementation)
from fusion._layout import B_P, B_Q, N_BUF, N_CAM

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

#: ``sqrt(chi2_3(0.95))``: the 95 % radius factor of a 3-D Gaussian's largest semi-axis
R95_FACTOR = math.sqrt(7.814727903251178)


@njit(**_JIT)
def quat_to_rot(q):  # pragma: no cover - compiled
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@njit(**_JIT)
def rot_to_quat(R):  # pragma: no cover - compiled
    """Shepperd's method, unit, ``w >= 0`` (as :func:`rotations.so3.rot_to_quat`)."""
    q = np.empty(4)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > max(R[0, 0], max(R[1, 1], R[2, 2])):
        s = 2.0 * math.sqrt(1.0 + tr)
        q[0], q[1], q[2], q[3] = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0], q[1], q[2], q[3] = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q[0], q[1], q[2], q[3] = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q[0], q[1], q[2], q[3] = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sg = 1.0 if q[0] >= 0.0 else -1.0
    for i in range(4):
        q[i] = sg * q[i] / n
    return q


@njit(**_JIT)
def _skew_into(M, r0, c0, x, y, z, s):  # pragma: no cover - compiled
    """``M[r0:r0+3, c0:c0+3] += s [v]x``."""
    M[r0, c0 + 1] += -s * z
    M[r0, c0 + 2] += s * y
    M[r0 + 1, c0] += s * z
    M[r0 + 1, c0 + 2] += -s * x
    M[r0 + 2, c0] += -s * y
    M[r0 + 2, c0 + 1] += s * x


@njit(**_JIT)
def exp_so3(x, y, z):  # pragma: no cover - compiled
    """Rodrigues: rotation matrix of the rotation vector ``(x, y, z)``."""
    a2 = x * x + y * y + z * z
    if a2 < 1e-12:
        s, c = 1.0, 0.5
    else:
        a = math.sqrt(a2)
        s, c = math.sin(a) / a, (1.0 - math.cos(a)) / a2
    K = np.zeros((3, 3))
    _skew_into(K, 0, 0, x, y, z, 1.0)
    K2 = K @ K
    R = np.eye(3)
    for i in range(3):
        for j in range(3):
            R[i, j] += s * K[i, j] + c * K2[i, j]
    return R


@njit(**_JIT)
def cv_transition(w, dt, q_a, q_alpha):  # pragma: no cover - compiled
    """``(Phi, Qd)`` (12x12) of the constant-velocity body model over ``dt``, closed form
    (:func:`fusion.body_filter.transition` states it)."""
    Phi = np.eye(12)
    Qd = np.zeros((12, 12))
    if dt == 0.0:
        return Phi, Qd
    a = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    x = a * dt
    u = np.zeros(3)
    if a > 0.0:
        for i in range(3):
            u[i] = w[i] / a
    if x < 1e-3:  # series to O(x^4) relative
        c_sin = dt * (1 - x * x / 6)
        c_cos = a * dt * dt * (0.5 - x * x / 24)
        q_cos = dt * dt * (0.5 - x * x / 24)
        q_k = a * dt ** 3 * (1.0 / 6 - x * x / 120)
        q_tt = dt ** 3 * (1.0 / 3 - x * x / 60)
    else:
        sx, cx = math.sin(x), math.cos(x)
        c_sin, c_cos = sx / a, (1 - cx) / a
        q_cos, q_k, q_tt = (1 - cx) / a ** 2, (x - sx) / a ** 2, 2 * (x - sx) / a ** 3
    E = exp_so3(w[0] * dt, w[1] * dt, w[2] * dt)
    qa2, qw2 = q_a * q_a, q_alpha * q_alpha
    for i in range(3):
        Phi[i, 6 + i] = dt
        Qd[i, i] = qa2 * dt ** 3 / 3
        Qd[i, 6 + i] = Qd[6 + i, i] = qa2 * dt ** 2 / 2
        Qd[6 + i, 6 + i] = qa2 * dt
        Qd[9 + i, 9 + i] = qw2 * dt
        for j in range(3):
            uu = u[i] * u[j]
            pp = (1.0 if i == j else 0.0) - uu
            if a == 0.0:  # isotropic: the split does not matter at a = 0
                uu, pp = 0.0, (1.0 if i == j else 0.0)
            Phi[3 + i, 3 + j] = E[i, j]
            Phi[3 + i, 9 + j] = dt * uu + c_sin * pp
            Qd[3 + i, 3 + j] = qw2 * (dt ** 3 / 3 * uu + q_tt * pp)
            Qd[3 + i, 9 + j] = qw2 * (dt ** 2 / 2 * uu + q_cos * pp)
    # the [u]x terms of Phi_tw (c_cos K) and Qd_tw (q_k K)
    _skew_into(Phi, 3, 9, u[0], u[1], u[2], c_cos)
    _skew_into(Qd, 3, 9, u[0], u[1], u[2], qw2 * q_k)
    for i in range(3):
        for j in range(3):
            Qd[9 + j, 3 + i] = Qd[3 + i, 9 + j]
    return Phi, Qd


@njit(**_JIT)
def cv_predict(p, R, v, w, P, dt, q_a, q_alpha):  # pragma: no cover - compiled
    """The constant-velocity prediction over ``dt``: ``(p + v dt, Exp(w dt) R, Phi P Phi^T + Qd)``
    (``P`` 12x12, symmetrised)."""
    Phi, Qd = cv_transition(w, dt, q_a, q_alpha)
    E = exp_so3(w[0] * dt, w[1] * dt, w[2] * dt)
    p1 = np.empty(3)
    for i in range(3):
        p1[i] = p[i] + v[i] * dt
    R1 = E @ R
    Pn = Phi @ P @ Phi.T
    for i in range(12):
        for j in range(12):
            Pn[i, j] += Qd[i, j]
    for i in range(12):
        for j in range(i + 1, 12):
            m = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = m
            Pn[j, i] = m
    return p1, R1, Pn


@njit(**_JIT)
def relative(pX, RX, PX, pR, RR, PR, PXR, cross):  # pragma: no cover - compiled
    """``(p_R, R_XR, P_rel)`` of :func:`fusion.relative.relative_pose` (its docstring)."""
    Rt = RR.T.copy()
    R_XR = Rt @ RX
    d = np.empty(3)
    for i in range(3):
        d[i] = pX[i] - pR[i]
    p_rel = Rt @ d
    JX = np.zeros((6, 6))
    JR = np.zeros((6, 6))
    S = np.zeros((3, 3))
    _skew_into(S, 0, 0, d[0], d[1], d[2], 1.0)
    RtS = Rt @ S
    for i in range(3):
        for j in range(3):
            JX[i, j] = Rt[i, j]
            JX[3 + i, 3 + j] = Rt[i, j]
            JR[i, j] = -Rt[i, j]
            JR[i, 3 + j] = RtS[i, j]
            JR[3 + i, 3 + j] = -Rt[i, j]
    P = JX @ PX @ JX.T + JR @ PR @ JR.T
    if cross:
        C = JX @ PXR @ JR.T
        P += C + C.T
    for i in range(6):
        for j in range(i + 1, 6):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m
    return p_rel, R_XR, P


@njit(**_JIT)
def tip(p, R, P, t, Sig, has_sig):  # pragma: no cover - compiled
    """``(p_tip, P_tip, r95_m)`` of :func:`fusion.relative.tip` (its docstring)."""
    Rt = R @ t
    p_tip = np.empty(3)
    for i in range(3):
        p_tip[i] = p[i] + Rt[i]
    J = np.zeros((3, 6))
    for i in range(3):
        J[i, i] = 1.0
    _skew_into(J, 0, 3, Rt[0], Rt[1], Rt[2], -1.0)
    Pt = J @ P @ J.T
    if has_sig:
        Pt += R @ Sig @ R.T
    for i in range(3):
        for j in range(i + 1, 3):
            m = 0.5 * (Pt[i, j] + Pt[j, i])
            Pt[i, j] = m
            Pt[j, i] = m
    lam = 0.0
    ok = True
    for i in range(3):
        for j in range(3):
            if not math.isfinite(Pt[i, j]):
                ok = False
    if ok:
        lam = max(np.linalg.eigvalsh(Pt)[2], 0.0)
    else:
        lam = math.nan
    return p_tip, Pt, R95_FACTOR * math.sqrt(lam)


@njit(**_JIT)
def tip_q(p, q, P, t):  # pragma: no cover - compiled
    """:func:`tip` of a pose given by its quaternion, no tip covariance."""
    return tip(p, quat_to_rot(q), P, t, np.zeros((3, 3)), False)


@njit(**_JIT)
def cv_pose(p, R, v, w, P, dt, q_a, q_alpha, t, has_tip):  # pragma: no cover - compiled
    """The constant-velocity body predicted over ``dt`` as a tracker publishes it, in one call:
    ``(p_C, q_XC, P_pose (6x6), tip_C, P_tip, r95_m)`` (the tip NaN without ``has_tip``)."""
    p1, R1, Pn = cv_predict(p, R, v, w, P, dt, q_a, q_alpha)
    P6 = np.ascontiguousarray(Pn[:6, :6])
    if has_tip:
        tp, tP, r95 = tip(p1, R1, P6, t, np.zeros((3, 3)), False)
    else:
        tp, tP, r95 = np.full(3, np.nan), np.full((3, 3), np.nan), math.nan
    return p1, rot_to_quat(R1), P6, tp, tP, r95


@njit(**_JIT)
def relative_q(pX, qX, PX, pR, qR, PR, t, has_tip):  # pragma: no cover - compiled
    """:func:`relative` of two poses given by quaternions and the tip in the reference's frame, in one
    call: ``(p_R, q_XR, P_rel, tip_R, P_tip, r95_m)`` (the tip NaN without ``has_tip``)."""
    p, R, P = relative(pX, quat_to_rot(qX), PX, pR, quat_to_rot(qR), PR, np.zeros((6, 6)), False)
    if has_tip:
        tp, tP, r95 = tip(p, R, P, t, np.zeros((3, 3)), False)
    else:
        tp, tP, r95 = np.full(3, np.nan), np.full((3, 3), np.nan), math.nan
    return p, rot_to_quat(R), P, tp, tP, r95


@njit(**_JIT)
def residual_ss(uv, uv_pred, idx, depth, mm_per_px_per_m):  # pragma: no cover - compiled
    """``(sum |uv_i - uv_pred[idx_i]|^2 (px^2), the same with each term scaled by (depth * mm_per_px_per_m)^2
    (mm^2: the residual as a lateral distance at the marker), count)`` over the finite residuals."""
    ss = 0.0
    ss_mm = 0.0
    n = 0
    for i in range(len(idx)):
        j = idx[i]
        dx = uv[i, 0] - uv_pred[j, 0]
        dy = uv[i, 1] - uv_pred[j, 1]
        r2 = dx * dx + dy * dy
        if math.isfinite(r2):
            s = depth[j] * mm_per_px_per_m
            ss += r2
            ss_mm += r2 * s * s
            n += 1
    return ss, ss_mm, n


# ------------------------------------------------------------------------- body filter measurements


def camera_rows(cameras) -> np.ndarray:
    """The cameras as the kernels' ``cams`` array (``fusion._layout``: ``R_Ci_C`` row-major,
    ``t_Ci_C``, ``fx, fy, cx, cy``, ``dist``)."""
    rows = []
    for c in cameras:
        if c.K[0, 1] != 0.0:
            raise ValueError("camera skew is not supported (OpenCV model)")
        rows.append(list(np.asarray(c.R_Ci_C, float).ravel()) + list(np.asarray(c.t_Ci_C_m, float))
                    + [float(c.K[0, 0]), float(c.K[1, 1]), float(c.K[0, 2]), float(c.K[1, 2])]
                    + list(np.asarray(c.dist, float)))
    return np.array(rows, dtype=float).reshape(len(rows), N_CAM)


@njit(**_JIT)
def _pose_buf(p, R):  # pragma: no cover - compiled
    buf = np.zeros(N_BUF)
    q = rot_to_quat(R)
    for i in range(3):
        buf[B_P + i] = p[i]
    for i in range(4):
        buf[B_Q + i] = q[i]
    return buf


@njit(**_JIT)
def project_body(cams, cam, mX, idx, p, R):  # pragma: no cover - compiled
    """``(uv (k, 2), Hp (k, 2, 6), depth (k,))`` of markers ``mX[idx]`` of a body at ``(p_C, R_XC)`` in
    camera ``cam``: ``Hp = d uv / d[dp_C, dtheta_C]`` (left perturbation), the filters' pixel model
    (:func:`fusion._kernels.pixel_model` with the right-invariant form, whose ``H`` is exactly this)."""
    return _fk.pixel_model(_fk.RIEKF, _pose_buf(p, R), cams, cam, mX, idx)


@njit(**_JIT)
def body_gating(cams, cam, mX, p, R, P, sigma_px):  # pragma: no cover - compiled
    """``(uv (n, 2), S (n, 2, 2), depth (n,))`` of every marker: ``S = Hp P_pose Hp^T + sigma^2 I``."""
    n = mX.shape[0]
    idx = np.arange(n)
    uv, Hp, depth = project_body(cams, cam, mX, idx, p, R)
    S = np.empty((n, 2, 2))
    s2 = sigma_px * sigma_px
    for k in range(n):
        for r in range(2):
            for c in range(2):
                acc = 0.0
                for a in range(6):
                    t = 0.0
                    for b in range(6):
                        t += P[a, b] * Hp[k, c, b]
                    acc += Hp[k, r, a] * t
                S[k, r, c] = acc + (s2 if r == c else 0.0)
    return uv, S, depth


@njit(**_JIT)
def _stack(cams, mX, cam_of, idx, p, R, n_state):  # pragma: no cover - compiled
    """``h (2k,)``, ``H (2k, n_state)`` of the observations (camera ``cam_of[i]``, marker ``idx[i]``),
    one pixel-model call per camera."""
    k = len(idx)
    h = np.empty(2 * k)
    H = np.zeros((2 * k, n_state))
    buf = _pose_buf(p, R)
    done = np.zeros(k, np.bool_)
    for i0 in range(k):
        if done[i0]:
            continue
        c = cam_of[i0]
        rows = np.empty(k, np.int64)
        nr = 0
        for i in range(i0, k):
            if cam_of[i] == c:
                rows[nr] = i
                nr += 1
                done[i] = True
        sel = np.empty(nr, np.int64)
        for a in range(nr):
            sel[a] = idx[rows[a]]
        uv, Hp, _ = _fk.pixel_model(_fk.RIEKF, buf, cams, c, mX, sel)
        for a in range(nr):
            i = rows[a]
            h[2 * i] = uv[a, 0]
            h[2 * i + 1] = uv[a, 1]
            for r in range(2):
                for cc in range(6):
                    H[2 * i + r, cc] = Hp[a, r, cc]
    return h, H


@njit(**_JIT)
def _inject(p, R, v, w, dx, n_state):  # pragma: no cover - compiled
    p1 = np.empty(3)
    v1 = v.copy()
    w1 = w.copy()
    for i in range(3):
        p1[i] = p[i] + dx[i]
        if n_state == 12:
            v1[i] = v[i] + dx[6 + i]
            w1[i] = w[i] + dx[9 + i]
    R1 = exp_so3(dx[3], dx[4], dx[5]) @ R
    return p1, R1, v1, w1


@njit(**_JIT)
def body_update(cams, mX, p, R, v, w, P, cam_of, z, idx, sigma_px, iterations):  # pragma: no cover - compiled
    """One correction of :class:`fusion.body_filter.BodyFilter` (its docstring): the (iterated) EKF
    update on the stacked pixels ``z (2k,)`` of markers ``idx`` in cameras ``cam_of``, Joseph form,
    error injection and the first-order covariance reset. Returns ``(p, R, v, w, P, nis, rms_before,
    rms_after)``."""
    n = P.shape[0]
    m = len(z)
    Rm = sigma_px * sigma_px
    dx = np.zeros(n)
    pi, Ri, vi, wi = p, R, v, w
    K = np.zeros((n, m))
    H = np.zeros((m, n))
    y0 = np.zeros(m)
    H0 = np.zeros((m, n))
    for it in range(iterations):
        h, H = _stack(cams, mX, cam_of, idx, pi, Ri, n)
        y = z - h
        if it == 0:
            y0 = y.copy()
            H0 = H.copy()
        else:  # IEKF: the innovation about the iterate (x_i minus the prior, first order)
            y = y + H @ dx
        S = H @ P @ H.T
        for i in range(m):
            S[i, i] += Rm
        K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S symmetric)
        dx = K @ y
        pi, Ri, vi, wi = _inject(p, R, v, w, dx, n)
    S0 = H0 @ P @ H0.T
    for i in range(m):
        S0[i, i] += Rm
    nis = float(y0 @ np.linalg.solve(S0, y0))
    I_KH = np.eye(n) - K @ H
    Pn = I_KH @ P @ I_KH.T + Rm * (K @ K.T)  # Joseph form
    G = np.eye(n)
    _skew_into(G, 3, 3, dx[3], dx[4], dx[5], 0.5)
    Pn = G @ Pn @ G.T
    for i in range(n):
        for j in range(i + 1, n):
            a = 0.5 * (Pn[i, j] + Pn[j, i])
            Pn[i, j] = a
            Pn[j, i] = a
    h1, _ = _stack(cams, mX, cam_of, idx, pi, Ri, n)
    ss0 = 0.0
    ss1 = 0.0
    for i in range(m):
        ss0 += y0[i] * y0[i]
        ss1 += (z[i] - h1[i]) ** 2
    k = m // 2
    return pi, Ri, vi, wi, Pn, nis, math.sqrt(ss0 / k), math.sqrt(ss1 / k)


def warm_track() -> None:
    """Load (or compile) the kernels every track calls (group ``track`` of :mod:`fusion._jit`):
    residuals, tool tips."""
    P6, z3 = np.eye(6), np.zeros(3)
    q1 = np.array([1.0, 0, 0, 0])
    residual_ss(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1, np.int64), np.ones(1), 1.0)
    tip_q(z3, q1, P6, z3)


def warm_bodies() -> None:
    """Load (or compile) the kernels of several bodies (group ``bodies``): optical-only body
    filters, relative poses."""
    R = np.eye(3)
    P12, P6, z3 = np.eye(12), np.eye(6), np.zeros(3)
    quat_to_rot(np.array([1.0, 0, 0, 0]))
    rot_to_quat(R)
    cv_predict(z3, R, z3, np.array([0.1, 0.2, 0.3]), P12, 0.004, 0.3, 1.0)
    relative(z3, R, P6, z3, R, P6, P6, True)
    tip(z3, R, P6, z3, np.eye(3), True)
    q1 = np.array([1.0, 0, 0, 0])
    for has in (True, False):
        cv_pose(z3, R, z3, z3, P12, 0.004, 0.3, 1.0, z3, has)
        relative_q(z3, q1, P6, z3, q1, P6, z3, has)
    cams = np.zeros((1, N_CAM))
    cams[0, [0, 4, 8]] = 1.0
    cams[0, 12:16] = [500.0, 500.0, 320.0, 240.0]
    mX = np.array([[0.0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]])
    p1 = np.array([0.0, 0.0, 1.0])
    body_gating(cams, 0, mX, p1, R, P6, 0.5)
    for Pn in (P12, P6):
        body_update(cams, mX, p1, R, z3, z3, Pn * 1e-6, np.zeros(3, np.int64), np.full(6, 300.0), np.arange(3),
                    0.5, 1)


def warm_up() -> None:
    """Load (or compile) every kernel here."""
    warm_track()
    warm_bodies()


__all__ = ["quat_to_rot", "rot_to_quat", "exp_so3", "cv_transition", "cv_predict", "relative", "tip", "warm_up", "warm_track", "warm_bodies",
           "R95_FACTOR", "tip_q", "cv_pose", "relative_q", "camera_rows", "project_body", "body_gating", "body_update"]
