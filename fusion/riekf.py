"""Direct right-invariant EKF (thesis 4.3.4.3, continuous-discrete form 4.3.6.1).

Invariant w.r.t. the right action (thesis 4.28) ``q -> q * q0``, ``a_b -> q0^-1 a_b q0``,
``w_b -> q0^-1 w_b q0`` (inputs and ``m_B`` rotated the same way): every error is in ``C``.

Error (``x = x_hat (+) xi``, tangent order ``[dp, dv, dtheta, dba, dbw]``)::

    p   = p_hat + xi_p
    v   = v_hat + xi_v
    R   = Exp(xi_th) R_hat                  (left perturbation, xi_th in C)
    a_b = a_b_hat + R_hat^T xi_a            (bias errors expressed in C)
    w_b = w_b_hat + R_hat^T xi_w

The thesis writes the bias errors with the *true* attitude, ``e_a = q (a_b_hat - a_b) q^-1``;
with the estimate's attitude the error is equal to first order and its dynamics are exactly
linear (``d/dt (R_hat db) = [w_C]x R_hat db`` for a constant ``db``). The thesis also takes
``e_p = p_hat - p`` (estimate minus truth) with ``e_q = q_hat q^-1`` whose vector part is
``-xi_th / 2``: hence its factors 2 and 0.5 and its signs in 4.43-4.48; after that change of
variables its A (4.43) and C (4.45-4.46) are the ones below.

Error dynamics (linearised, noise-free part), ``f_C = R_hat (a_m - a_b_hat)``,
``w_C = R_hat (w_m - w_b_hat)`` (thesis 4.43-4.44)::

    d xi_p  = xi_v
    d xi_v  = -[f_C]x xi_th - xi_a               - R nu_a
    d xi_th =                       - xi_w       - R nu_w
    d xi_a  = [w_C]x xi_a                        + R nu_ab
    d xi_w  = [w_C]x xi_w                        + R nu_wb

i.e. ``A = [[0, I, 0, 0, 0], [0, 0, -[f_C]x, -I, 0], [0, 0, 0, 0, -I], [0, 0, 0, [w_C]x, 0],
[0, 0, 0, 0, [w_C]x]]``, and the noise enters through rotations, so with isotropic densities
``G Qc G^T = diag(0, xi_a^2 I, xi_w^2 I, xi_ab^2 I, xi_wb^2 I)`` (thesis 4.3.4.3). The
multiplicative terms ``-[R nu_w]x xi_a`` (thesis 4.40, 4.42) are second order and dropped.

Measurement: marker ``i`` at ``m_C = p + R m_B = m_C_hat + xi_p - [R_hat m_B]x xi_th`` to first
order, so ``H_i = J_i [I, 0, -[R_hat m_B,i]x, 0, 0]`` with ``J_i = d uv / d m_C`` of the
camera (OpenCV model with distortion, :func:`fusion.camera.project_with_jacobian`); this
replaces the thesis's pinhole ``C_i`` (4.45-4.46) whose ``x`` is the optical axis.

Update ``dx = K (y - y_hat)``: ``p += dx_p``, ``v += dx_v``, ``q <- Exp(dx_th) * q``,
``a_b += R_hat^T dx_a``, ``w_b += R_hat^T dx_w`` with the prior ``R_hat`` (thesis 4.3.6.1:
``q^-1 * K e * q``; its quaternion update ``q + K_q e * q`` then renormalised is the first-order
version of ``Exp(dx_th) q``, with ``K_q`` giving half angles). Reset (second order, applied when ``covariance_reset``): the posterior
error around the moved estimate is ``xi_th+ = J_l(dx_th) (xi_th - dx_th)`` and, because the
bias errors are expressed with ``R_hat`` that the update rotated,
``xi_a+ = Exp(dx_th) (xi_a - dx_a)``, same for ``xi_w``.
"""
from __future__ import annotations

import numpy as np

from fusion import so3
from fusion._layout import A_I, A_NEG_I, A_NEG_SKEW_F_C, A_SKEW_W_C, BLK_BA, BLK_BW, BLK_P, BLK_TH, BLK_V
from fusion.filter_base import ErrorFrames, InertialFilter
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, N_ERR, NavState


def neg_skew_batch(r: np.ndarray) -> np.ndarray:
    """``-[r_i]x`` for ``r (k, 3)`` -> ``(k, 3, 3)``."""
    return -np.stack([so3.skew(v) for v in np.asarray(r, dtype=float).reshape(-1, 3)])


class RIEKF(InertialFilter):
    """Direct right-invariant EKF on pixel measurements (the product's filter)."""

    name = "riekf"
    ERROR = ErrorFrames(bias_camera=True)  # p, v additive in C; left attitude error; bias errors in C
    A_BLOCKS = ((BLK_P, BLK_V, A_I), (BLK_V, BLK_TH, A_NEG_SKEW_F_C), (BLK_V, BLK_BA, A_NEG_I),
                (BLK_TH, BLK_BW, A_NEG_I), (BLK_BA, BLK_BA, A_SKEW_W_C), (BLK_BW, BLK_BW, A_SKEW_W_C))

    # the specification (numpy), compared with the kernels by the tests

    def _H_pixels(self, J, r_C, m_B, R):
        return np.concatenate((J, J @ neg_skew_batch(r_C)), axis=2)  # [J, -J [R m_B]x]

    def boxplus(self, x: NavState, xi: np.ndarray) -> NavState:
        xi = np.asarray(xi, dtype=float)
        R = so3.quat_to_rot(x.q_BC)
        q = so3.quat_normalize(so3.quat_mul(so3.quat_exp(xi[IDX_TH]), x.q_BC))
        return NavState(x.p_C + xi[IDX_P], x.v_C + xi[IDX_V], q, x.a_b_B_m_s2 + R.T @ xi[IDX_BA],
                        x.w_b_B_rad_s + R.T @ xi[IDX_BW])

    def boxminus(self, x_true: NavState, x_hat: NavState) -> np.ndarray:
        R = so3.quat_to_rot(x_hat.q_BC)
        th = so3.quat_log(so3.quat_mul(x_true.q_BC, so3.quat_conj(x_hat.q_BC)))
        return np.concatenate((x_true.p_C - x_hat.p_C, x_true.v_C - x_hat.v_C, th,
                               R @ (x_true.a_b_B_m_s2 - x_hat.a_b_B_m_s2), R @ (x_true.w_b_B_rad_s - x_hat.w_b_B_rad_s)))

    def _T_common(self, R: np.ndarray) -> np.ndarray:
        T = np.eye(N_ERR)
        T[IDX_BA, IDX_BA] = R.T
        T[IDX_BW, IDX_BW] = R.T
        return T

    def _reset_jacobian(self, dx: np.ndarray) -> np.ndarray:
        th = np.asarray(dx, dtype=float)[IDX_TH]
        E = so3.exp(th)
        J = np.eye(N_ERR)
        J[IDX_TH, IDX_TH] = so3.left_jacobian(th)
        J[IDX_BA, IDX_BA] = E
        J[IDX_BW, IDX_BW] = E
        return J
