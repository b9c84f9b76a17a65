"""Direct left-invariant EKF (thesis 4.3.4.4): every error in body axes ``B``.

Invariant w.r.t. the left action (thesis 4.29) ``p -> R0 p``, ``v -> R0 v``, ``q -> q0 * q``
with the camera frame rotated along (camera axes ``E_j -> R0 E_j``: extrinsics
``R_Ci_C -> R_Ci_C R0^T``, gravity ``g_C -> R0 g_C``); biases and inputs unchanged.

Error (``x = x_hat (+) xi``, tangent order ``[dp, dv, dtheta, dba, dbw]``)::

    p   = p_hat + R_hat xi_p
    v   = v_hat + R_hat xi_v
    R   = R_hat Exp(xi_th)                  (right perturbation, xi_th in B)
    a_b = a_b_hat + xi_a
    w_b = w_b_hat + xi_w

The thesis defines ``e_p = q^-1 (p_hat - p) q`` with the *true* attitude and the opposite
sign; with ``R_hat`` the ``xi_p``, ``xi_v`` dynamics carry no multiplicative gyro noise
(thesis ``-(w_m - w_b_hat - nu_w) x e_p``), equal to first order otherwise.

Error dynamics with the body quantities ``w = w_m - w_b_hat``, ``a = a_m - a_b_hat``
(``d/dt R_hat^T = -[w]x R_hat^T``; gravity cancels)::

    d xi_p  = -[w]x xi_p + xi_v
    d xi_v  =            - [w]x xi_v - [a]x xi_th - xi_a          - nu_a
    d xi_th =                        - [w]x xi_th        - xi_w   - nu_w
    d xi_a  = nu_ab,     d xi_w = nu_wb

This is thesis 4.54 after ``e_p = -xi_p, e_v = -xi_v, e_q = xi_th / 2, e_a = -xi_a,
e_w = -xi_w`` (its ``2 [a]x`` and ``0.5 I``). ``A`` depends on the inputs and the biases only.
Noise: ``G Qc G^T = diag(0, xi_a^2 I, xi_w^2 I, xi_ab^2 I, xi_wb^2 I)``.

Measurement: ``m_C = p + R m_B = m_C_hat + R_hat xi_p - R_hat [m_B]x xi_th`` so
``H_i = J_i [R_hat, 0, -R_hat [m_B,i]x, 0, 0]`` (thesis 4.55-4.56 up to the change of
variables above).

Update: ``p += R_hat dx_p``, ``v += R_hat dx_v``, ``q <- q * Exp(dx_th)``, ``a_b += dx_a``,
``w_b += dx_w`` (prior ``R_hat``; thesis 4.49-4.53 in discrete form). Reset: the errors are
re-expressed at ``R_hat+ = R_hat Exp(dx_th)``: ``xi_p+ = Exp(-dx_th) (xi_p - dx_p)``, same for
``v``, and ``xi_th+ = J_r(dx_th) (xi_th - dx_th)``.
"""
from __future__ import annotations

import numpy as np

from fusion import so3
from fusion.filter_base import InertialFilter, _exp_jl, _mv, _qexp, _qmul, _rot, skew_flat_index, skew_values
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, N_ERR, NavState

_I3 = np.eye(3)


class LIEKF(InertialFilter):
    """Direct left-invariant EKF on pixel measurements (thesis 4.3.4.4)."""

    name = "liekf"
    _KIND = 1  # fusion._kernels.LIEKF
    _H_BODY_P = True
    _H_BODY_TH = True
    _POSE_ROTATED = (True, True)

    def _fill_A_constant(self, A: np.ndarray) -> None:
        A[IDX_P, IDX_V] = _I3
        A[IDX_V, IDX_BA] = -_I3
        A[IDX_TH, IDX_BW] = -_I3

    # varying entries of A: -[w]x at (p, p), (v, v), (theta, theta); -[a]x at (v, theta)
    _A_IDX = np.array(skew_flat_index(0, 0) + skew_flat_index(3, 3) + skew_flat_index(6, 6) + skew_flat_index(3, 6))

    def _fill_A(self, A, R0, R1, om0, om1, ah0, ah1, f0, f1) -> None:
        mW = skew_values(-0.5 * (om0[0] + om1[0]), -0.5 * (om0[1] + om1[1]), -0.5 * (om0[2] + om1[2]))
        A.flat[self._A_IDX] = mW + mW + mW + skew_values(-0.5 * (ah0[0] + ah1[0]), -0.5 * (ah0[1] + ah1[1]),
                                                         -0.5 * (ah0[2] + ah1[2]))

    def _H_pixels(self, J, r_C, mS, R):
        JR = J @ R
        return np.concatenate((JR, JR @ mS), axis=2)  # [J R, -J R [m_B]x]

    def _retract_py(self, dx: np.ndarray) -> None:
        d = dx.tolist()
        R = _rot(self._q)  # prior attitude, as in boxplus
        p, v, ba, bw = self._p, self._v, self._ba, self._bw
        dp = _mv(R, d[0], d[1], d[2])
        dv = _mv(R, d[3], d[4], d[5])
        self._p = [p[0] + dp[0], p[1] + dp[1], p[2] + dp[2]]
        self._v = [v[0] + dv[0], v[1] + dv[1], v[2] + dv[2]]
        self._q = _qmul(self._q, _qexp(d[6], d[7], d[8]))
        self._ba = [ba[0] + d[9], ba[1] + d[10], ba[2] + d[11]]
        self._bw = [bw[0] + d[12], bw[1] + d[13], bw[2] + d[14]]

    def boxplus(self, x: NavState, xi: np.ndarray) -> NavState:
        xi = np.asarray(xi, dtype=float)
        R = so3.quat_to_rot(x.q_BC)
        q = so3.quat_normalize(so3.quat_mul(x.q_BC, so3.quat_exp(xi[IDX_TH])))
        return NavState(x.p_C + R @ xi[IDX_P], x.v_C + R @ xi[IDX_V], q, x.a_b_B_m_s2 + xi[IDX_BA],
                        x.w_b_B_rad_s + xi[IDX_BW])

    def boxminus(self, x_true: NavState, x_hat: NavState) -> np.ndarray:
        R = so3.quat_to_rot(x_hat.q_BC)
        th = so3.quat_log(so3.quat_mul(so3.quat_conj(x_hat.q_BC), x_true.q_BC))
        return np.concatenate((R.T @ (x_true.p_C - x_hat.p_C), R.T @ (x_true.v_C - x_hat.v_C), th,
                               x_true.a_b_B_m_s2 - x_hat.a_b_B_m_s2, x_true.w_b_B_rad_s - x_hat.w_b_B_rad_s))

    def _T_common(self, R: np.ndarray) -> np.ndarray:
        T = np.eye(N_ERR)
        T[IDX_P, IDX_P] = R
        T[IDX_V, IDX_V] = R
        T[IDX_TH, IDX_TH] = R
        return T

    def _reset_jacobian(self, dx: np.ndarray) -> np.ndarray:
        Et, Jr = _exp_jl(*(-dx[IDX_TH]).tolist())  # Exp(-dth), J_r(dth) = J_l(-dth)
        J = np.eye(N_ERR)
        J[IDX_P, IDX_P] = Et
        J[IDX_V, IDX_V] = Et
        J[IDX_TH, IDX_TH] = Jr
        return J
