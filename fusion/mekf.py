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
from fusion.filter_base import InertialFilter, _exp_jl, _qexp, _qmul, block_flat_index, skew_flat_index, skew_values
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, N_ERR, NavState

_I3 = np.eye(3)


class MEKF(InertialFilter):
    """Direct multiplicative EKF on pixel measurements (thesis 4.3.3)."""

    name = "mekf"
    _KIND = 2  # fusion._kernels.MEKF
    _H_BODY_P = False
    _H_BODY_TH = True
    _POSE_ROTATED = (False, True)

    def _fill_A_constant(self, A: np.ndarray) -> None:
        A[IDX_P, IDX_V] = _I3
        A[IDX_TH, IDX_BW] = -_I3

    # varying entries of A: -R [a]x at (v, theta), -R at (v, a), -[w]x at (theta, theta)
    _A_IDX = np.array(block_flat_index(3, 6) + block_flat_index(3, 9) + skew_flat_index(6, 6))

    def _fill_A(self, A, R0, R1, om0, om1, ah0, ah1, f0, f1) -> None:
        # -R [a]x averaged over the step: row i of R [a]x is (R_i1 az - R_i2 ay, R_i2 ax - R_i0 az,
        # R_i0 ay - R_i1 ax)
        vals = []
        for i in (0, 3, 6):
            vals += [-0.5 * (R0[i + 1] * ah0[2] - R0[i + 2] * ah0[1] + R1[i + 1] * ah1[2] - R1[i + 2] * ah1[1]),
                     -0.5 * (R0[i + 2] * ah0[0] - R0[i] * ah0[2] + R1[i + 2] * ah1[0] - R1[i] * ah1[2]),
                     -0.5 * (R0[i] * ah0[1] - R0[i + 1] * ah0[0] + R1[i] * ah1[1] - R1[i + 1] * ah1[0])]
        vals += [-0.5 * (R0[i] + R1[i]) for i in range(9)]
        vals += skew_values(-0.5 * (om0[0] + om1[0]), -0.5 * (om0[1] + om1[1]), -0.5 * (om0[2] + om1[2]))
        A.flat[self._A_IDX] = vals

    def _H_pixels(self, J, r_C, mS, R):
        return np.concatenate((J, (J @ R) @ mS), axis=2)  # [J, -J R [m_B]x]

    def _retract_py(self, dx: np.ndarray) -> None:
        d = dx.tolist()
        p, v, ba, bw = self._p, self._v, self._ba, self._bw
        self._p = [p[0] + d[0], p[1] + d[1], p[2] + d[2]]
        self._v = [v[0] + d[3], v[1] + d[4], v[2] + d[5]]
        self._q = _qmul(self._q, _qexp(d[6], d[7], d[8]))
        self._ba = [ba[0] + d[9], ba[1] + d[10], ba[2] + d[11]]
        self._bw = [bw[0] + d[12], bw[1] + d[13], bw[2] + d[14]]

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
        _, Jr = _exp_jl(*(-dx[IDX_TH]).tolist())  # J_r(dth) = J_l(-dth)
        J = np.eye(N_ERR)
        J[IDX_TH, IDX_TH] = Jr
        return J
