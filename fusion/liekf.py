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
from fusion._layout import A_I, A_NEG_I, A_NEG_SKEW_A_B, A_NEG_SKEW_W_B, BLK_BA, BLK_BW, BLK_P, BLK_TH, BLK_V
from fusion.filter_base import ErrorFrames, InertialFilter
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, N_ERR, NavState


class LIEKF(InertialFilter):
    """Direct left-invariant EKF on pixel measurements (thesis 4.3.4.4)."""

    name = "liekf"
    ERROR = ErrorFrames(p_body=True, v_body=True, theta_right=True)  # every error in B
    A_BLOCKS = ((BLK_P, BLK_P, A_NEG_SKEW_W_B), (BLK_P, BLK_V, A_I), (BLK_V, BLK_V, A_NEG_SKEW_W_B),
                (BLK_V, BLK_TH, A_NEG_SKEW_A_B), (BLK_V, BLK_BA, A_NEG_I), (BLK_TH, BLK_TH, A_NEG_SKEW_W_B),
                (BLK_TH, BLK_BW, A_NEG_I))

    # the specification (numpy), compared with the kernels by the tests

    def _H_pixels(self, J, r_C, m_B, R):
        JR = J @ R
        mS = -np.stack([so3.skew(m) for m in m_B])
        return np.concatenate((JR, JR @ mS), axis=2)  # [J R, -J R [m_B]x]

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
        th = np.asarray(dx, dtype=float)[IDX_TH]
        Et = so3.exp(-th)
        J = np.eye(N_ERR)
        J[IDX_P, IDX_P] = Et
        J[IDX_V, IDX_V] = Et
        J[IDX_TH, IDX_TH] = so3.left_jacobian(-th)  # J_r(dth) = J_l(-dth)
        return J
