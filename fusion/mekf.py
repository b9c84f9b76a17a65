"""Direct multiplicative EKF (thesis 4.3.3): additive errors except a body-frame attitude error.

Error (``x = x_hat (+) xi``, tangent order ``[dp, dv, dtheta, dba, dbw]``)::

    p   = p_hat + xi_p                      (C)
    v   = v_hat + xi_v                      (C)
    R   = R_hat Exp(xi_th)                  (right perturbation, xi_th in B)
    a_b = a_b_hat + xi_a                    (B)
    w_b = w_b_hat + xi_w                    (B)

Error dynamics with ``w = w_m - w_b_hat``, ``a = a_m - a_b_hat`` (body axes)::

    d xi_p  = xi_v
    d xi_v  = -R_hat [a]x xi_th - R_hat xi_a          - R nu_a
    d xi_th = -[w]x xi_th                   - xi_w    - nu_w
    d xi_a  = nu_ab,     d xi_w = nu_wb

(the thesis gives the nonlinear error system of 4.3.3 but not its ``A``; this is its
linearisation with ``e_q = xi_th / 2`` and opposite signs of the additive errors). Unlike the
invariant filters, ``A`` depends on the estimated attitude. Noise:
``G Qc G^T = diag(0, xi_a^2 I, xi_w^2 I, xi_ab^2 I, xi_wb^2 I)``.

Measurement: ``H_i = J_i [I, 0, -R_hat [m_B,i]x, 0, 0]`` (thesis 4.22-4.23 up to the change of
variables).

Update: ``p += dx_p``, ``v += dx_v``, ``q <- q * Exp(dx_th)``, biases additive. Reset:
``xi_th+ = J_r(dx_th) (xi_th - dx_th)``, everything else is additive.
"""
from __future__ import annotations

import numpy as np

from fusion import so3
from fusion._layout import A_I, A_NEG_I, A_NEG_R, A_NEG_R_SKEW_A_B, A_NEG_SKEW_W_B, BLK_BA, BLK_BW, BLK_P, BLK_TH
from fusion._layout import BLK_V
from fusion.filter_base import ErrorFrames, InertialFilter
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, N_ERR, NavState


class MEKF(InertialFilter):
    """Direct multiplicative EKF on pixel measurements (thesis 4.3.3)."""

    name = "mekf"
    ERROR = ErrorFrames(theta_right=True)  # additive p, v (C) and biases (B); attitude error in B
    A_BLOCKS = ((BLK_P, BLK_V, A_I), (BLK_V, BLK_TH, A_NEG_R_SKEW_A_B), (BLK_V, BLK_BA, A_NEG_R),
                (BLK_TH, BLK_TH, A_NEG_SKEW_W_B), (BLK_TH, BLK_BW, A_NEG_I))

    # the specification (numpy), compared with the kernels by the tests

    def _H_pixels(self, J, r_C, m_B, R):
        mS = -np.stack([so3.skew(m) for m in m_B])
        return np.concatenate((J, (J @ R) @ mS), axis=2)  # [J, -J R [m_B]x]

    def boxplus(self, x: NavState, xi: np.ndarray) -> NavState:
        xi = np.asarray(xi, dtype=float)
        q = so3.quat_normalize(so3.quat_mul(x.q_BC, so3.quat_exp(xi[IDX_TH])))
        return NavState(x.p_C + xi[IDX_P], x.v_C + xi[IDX_V], q, x.a_b_B_m_s2 + xi[IDX_BA],
                        x.w_b_B_rad_s + xi[IDX_BW])

    def boxminus(self, x_true: NavState, x_hat: NavState) -> np.ndarray:
        th = so3.quat_log(so3.quat_mul(so3.quat_conj(x_hat.q_BC), x_true.q_BC))
        return np.concatenate((x_true.p_C - x_hat.p_C, x_true.v_C - x_hat.v_C, th,
                               x_true.a_b_B_m_s2 - x_hat.a_b_B_m_s2, x_true.w_b_B_rad_s - x_hat.w_b_B_rad_s))

    def _T_common(self, R: np.ndarray) -> np.ndarray:
        T = np.eye(N_ERR)
        T[IDX_TH, IDX_TH] = R
        return T

    def _reset_jacobian(self, dx: np.ndarray) -> np.ndarray:
        J = np.eye(N_ERR)
        J[IDX_TH, IDX_TH] = so3.left_jacobian(-np.asarray(dx, dtype=float)[IDX_TH])  # J_r(dth) = J_l(-dth)
        return J
