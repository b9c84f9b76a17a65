"""Test helpers for the simulator tests: an independent strapdown integrator and FD derivatives.

Written from first principles (thesis 2.2.5), not with the simulator's code:
RK4 on position, velocity (gravity ``g_C`` in the reference frame) and the
quaternion kinematics ``q' = 1/2 q * omega_B``.
"""
from __future__ import annotations

import numpy as np

from fusion import so3


def _deriv(q, v, omega_B, f_B, g):
    """Thesis 2.2.5: p' = v, v' = R(q) f_B + g_C, q' = 1/2 q * (0, omega_B)."""
    return v, so3.quat_to_rot(q / np.linalg.norm(q)) @ f_B + g, 0.5 * so3.quat_mul(q, np.r_[0.0, omega_B])


def strapdown(t_s, omega_B, f_B, p0, v0, q0, g_C):
    """Classical RK4 on ``(p, v, q)`` with step ``h = 2 dt``, the middle sample as the midpoint
    input (4th order; the trapezoid rule drifts by ~1 mm in 2 s on the 7 Hz oscillation).
    Returns ``(idx, p, v, q)`` at the even sample indices ``idx`` (0, 2, 4, ...)."""
    g = np.asarray(g_C, dtype=float)
    idx = np.arange(0, len(t_s), 2)
    p, v, q = np.zeros((len(idx), 3)), np.zeros((len(idx), 3)), np.zeros((len(idx), 4))
    p[0], v[0], q[0] = p0, v0, q0
    for j in range(len(idx) - 1):
        k = idx[j]
        h = t_s[k + 2] - t_s[k]
        x = (p[j], v[j], q[j])
        u0, um, u1 = (omega_B[k], f_B[k]), (omega_B[k + 1], f_B[k + 1]), (omega_B[k + 2], f_B[k + 2])
        k1 = _deriv(x[2], x[1], *u0, g)
        x2 = [a + 0.5 * h * d for a, d in zip(x, k1)]
        k2 = _deriv(x2[2], x2[1], *um, g)
        x3 = [a + 0.5 * h * d for a, d in zip(x, k2)]
        k3 = _deriv(x3[2], x3[1], *um, g)
        x4 = [a + h * d for a, d in zip(x, k3)]
        k4 = _deriv(x4[2], x4[1], *u1, g)
        p[j + 1], v[j + 1], qn = (a + h / 6.0 * (d1 + 2 * d2 + 2 * d3 + d4) for a, d1, d2, d3, d4 in zip(x, k1, k2, k3, k4))
        q[j + 1] = qn / np.linalg.norm(qn)
    return idx, p, v, q


def omega_from_quats(q_prev, q_next, dt2):
    """Body rate at the middle of two attitudes ``dt2`` apart: ``Log(q_prev^-1 q_next) / dt2``."""
    return np.array([so3.quat_log(so3.quat_mul(so3.quat_conj(a), b)) for a, b in zip(q_prev, q_next)]) / dt2


def attitude_error_rad(q_a, q_b):
    return np.array([so3.angle_between(a, b) for a, b in zip(q_a, q_b)])
