"""Analytic rigid-body kinematics for the simulator: pose and its exact derivatives.

A trajectory is a function of time ``t`` (s, array) returning :class:`Kinematics`:
position ``p_C`` of the body origin in ``C``, velocity ``v_C = dp/dt``,
acceleration ``a_C = d2p/dt2``, attitude ``q_BC`` (Hamilton ``wxyz``,
``v_C = R(q_BC) v_B``) and body angular rate ``omega_B`` defined by the
attitude kinematics of thesis 2.2.5 (``dq/dt = 1/2 q * omega_B``, i.e.
``dR/dt = R [omega_B]x``). Everything is closed form; nothing is differentiated
numerically, so the simulated IMU is exact up to the noise we add.

Attitude as a chain of exponentials (all factors on the right, body side)::

    R(t) = R_ref Exp(phi_1(t)) Exp(phi_2(t)) ... Exp(phi_n(t))
    omega_B = sum_i P_i^T J_r(phi_i) phidot_i,   P_i = Exp(phi_{i+1}) ... Exp(phi_n)

with the right Jacobian of SO(3) (closed form, e.g. Sola et al. 2018, eq. 143)::

    J_r(phi) = I - (1 - cos a) / a^2 [phi]x + (a - sin a) / a^3 [phi]x^2,   a = |phi|

because ``d/dt Exp(phi) = Exp(phi) [J_r(phi) phidot]x``. One factor is the
recommended ``q_ref * Exp(phi(t))``; two fixed-axis factors give an unbounded
tumble (a single ``Exp(phi)`` cannot rotate on for ever).

Building blocks (vectorised over ``t``): multi-sines, ``sin^2`` acceleration
bumps (rail moves with continuous acceleration), a C2 quintic smooth step, a
time warp (smoothly stopping or starting any trajectory: ``p(tau(t))`` with
``v = v(tau) tau'`` and ``a = a(tau) tau'^2 + v(tau) tau''``) and a rest-to-rest
move between two poses. Pure numpy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fusion import so3

# ---------------------------------------------------------------- batched SO(3) helpers


def quat_mul_batch(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Hamilton product row by row, ``(N, 4) x (N, 4) -> (N, 4)`` (either may be ``(4,)``)."""
    q = np.asarray(q, dtype=float)
    p = np.asarray(p, dtype=float)
    w0, x0, y0, z0 = np.moveaxis(q, -1, 0)
    w1, x1, y1, z1 = np.moveaxis(p, -1, 0)
    return np.stack([
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    ], axis=-1)


def quat_exp_batch(phi: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rotation vectors -> ``(N, 4)`` unit quaternions (as :func:`fusion.so3.quat_exp`)."""
    phi = np.asarray(phi, dtype=float)
    a = np.linalg.norm(phi, axis=-1)
    small = a < 1e-6
    a_safe = np.where(small, 1.0, a)
    k = np.where(small, 0.5 - a * a / 48.0, np.sin(0.5 * a) / a_safe)
    w = np.where(small, 1.0 - a * a / 8.0, np.cos(0.5 * a))
    return np.concatenate([w[..., None], phi * k[..., None]], axis=-1)


def right_jacobian_apply(phi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J_r(phi) @ v`` row by row (closed form above, Taylor series near 0)."""
    phi = np.asarray(phi, dtype=float)
    v = np.asarray(v, dtype=float)
    a2 = np.sum(phi * phi, axis=-1)
    a = np.sqrt(a2)
    small = a < 1e-4
    a_s = np.where(small, 1.0, a)
    c1 = np.where(small, 0.5 - a2 / 24.0, (1.0 - np.cos(a_s)) / (a_s * a_s))
    c2 = np.where(small, 1.0 / 6.0 - a2 / 120.0, (a_s - np.sin(a_s)) / (a_s ** 3))
    pxv = np.cross(phi, v)
    return v - c1[..., None] * pxv + c2[..., None] * np.cross(phi, pxv)


def rotate_batch(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q_k) @ v_k`` row by row."""
    return np.einsum("nij,nj->ni", so3.quat_to_rot_batch(np.atleast_2d(q)), np.atleast_2d(v))


def rotate_inv_batch(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q_k)^T @ v_k`` row by row."""
    return np.einsum("nji,nj->ni", so3.quat_to_rot_batch(np.atleast_2d(q)), np.atleast_2d(v))


# ---------------------------------------------------------------- kinematics


@dataclass(frozen=True)
class Kinematics:
    """Pose and derivatives at ``N`` instants (all arrays have leading length ``N``)."""

    p_C: np.ndarray  # (N, 3) m
    v_C: np.ndarray  # (N, 3) m/s
    a_C: np.ndarray  # (N, 3) m/s^2, d2p/dt2 (gravity not included)
    q_BC: np.ndarray  # (N, 4) wxyz
    omega_B: np.ndarray  # (N, 3) rad/s, body axes

    def __len__(self) -> int:
        return int(self.p_C.shape[0])

    def take(self, idx) -> "Kinematics":
        return Kinematics(self.p_C[idx], self.v_C[idx], self.a_C[idx], self.q_BC[idx], self.omega_B[idx])

    @staticmethod
    def concat(parts: Sequence["Kinematics"]) -> "Kinematics":
        return Kinematics(*(np.concatenate([getattr(k, f) for k in parts]) for f in
                            ("p_C", "v_C", "a_C", "q_BC", "omega_B")))

    @staticmethod
    def empty() -> "Kinematics":
        z = np.zeros((0, 3))
        return Kinematics(z, z, z, np.zeros((0, 4)), z)


TrajectoryFn = Callable[[np.ndarray], Kinematics]
PositionFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]  # t -> (p, v, a)
FactorFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # t -> (phi, phidot)


def _unit(q) -> np.ndarray:
    """Normalised, sign kept (``so3.quat_normalize`` picks ``w >= 0``, which would make a
    quaternion track jump sign)."""
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError("quaternion has zero or non-finite norm")
    return q / n


def _t(t) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=float))


class Trajectory:
    """Position function plus attitude ``q_ref * Exp(phi_1(t)) * ... * Exp(phi_n(t))``.

    Callable: ``traj(t) -> Kinematics`` for ``t`` in seconds from the trajectory's start.
    """

    def __init__(self, name: str, position: PositionFn, q_ref_BC: np.ndarray,
                 factors: Sequence[FactorFn] = (), description: str = ""):
        self.name = name
        self.description = description
        self._position = position
        self._q_ref = _unit(q_ref_BC)
        self._factors = tuple(factors)

    def __call__(self, t) -> Kinematics:
        t = _t(t)
        p, v, a = self._position(t)
        q, w = chain_attitude(self._q_ref, [f(t) for f in self._factors], len(t))
        return Kinematics(p, v, a, q, w)


def chain_attitude(q_ref: np.ndarray, factors: Sequence[tuple[np.ndarray, np.ndarray]], n: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(q_BC, omega_B)`` of ``q_ref * Exp(phi_1) * ... * Exp(phi_n)`` (module docstring)."""
    omega = np.zeros((n, 3))
    q_tail = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))  # P_i as a quaternion, built from the right
    for phi, phidot in reversed(list(factors)):
        w_i = right_jacobian_apply(phi, phidot)
        omega += rotate_inv_batch(q_tail, w_i)
        q_tail = quat_mul_batch(quat_exp_batch(phi), q_tail)
    q = quat_mul_batch(np.broadcast_to(q_ref, (n, 4)), q_tail)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return q, omega


# ---------------------------------------------------------------- scalar profiles


def smoothstep5(x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smooth step ``S(x) = 10x^3 - 15x^4 + 6x^5`` clamped to [0, 1]: ``(S, S', S'')``
    (C2: value, slope and curvature continuous at both ends)."""
    x = np.asarray(x, dtype=float)
    inside = (x > 0.0) & (x < 1.0)
    xc = np.clip(x, 0.0, 1.0)
    s = xc ** 3 * (10.0 + xc * (-15.0 + 6.0 * xc))
    ds = np.where(inside, 30.0 * xc ** 2 * (1.0 - xc) ** 2, 0.0)
    dds = np.where(inside, 60.0 * xc * (1.0 - xc) * (1.0 - 2.0 * xc), 0.0)
    return s, ds, dds


def smoothstep5_integral(x) -> np.ndarray:
    """``int_0^x S`` for the clamped quintic step: ``x^6 - 3x^5 + 5/2 x^4`` on [0, 1],
    ``1/2 + (x - 1)`` beyond, 0 before."""
    x = np.asarray(x, dtype=float)
    xc = np.clip(x, 0.0, 1.0)
    h = xc ** 4 * (2.5 + xc * (-3.0 + xc))
    return h + np.maximum(x - 1.0, 0.0)


def multisine(t: np.ndarray, amp: np.ndarray, freq_hz: np.ndarray, phase: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sum of sines per axis: ``x(t) = sum_k amp[k] sin(2 pi f_k t + phase[k])`` with its first and
    second derivatives. ``amp``, ``phase``: ``(K, D)``; ``freq_hz``: ``(K,)``. Returns ``(N, D)`` x3."""
    w = 2.0 * np.pi * np.asarray(freq_hz, dtype=float)  # (K,)
    arg = t[:, None, None] * w[None, :, None] + phase[None]  # (N, K, D)
    s, c = np.sin(arg), np.cos(arg)
    x = np.sum(amp * s, axis=1)
    dx = np.sum(amp * w[:, None] * c, axis=1)
    ddx = -np.sum(amp * (w ** 2)[:, None] * s, axis=1)
    return x, dx, ddx


def accel_bumps(t: np.ndarray, starts: np.ndarray, durations: np.ndarray, peaks: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1-D motion driven by ``sin^2`` acceleration bumps (continuous acceleration, as a
    jerk-limited rail profile): bump ``i`` has ``a = A_i sin^2(pi (t - t_i) / T_i)`` on
    ``[t_i, t_i + T_i]``. Returns ``(s, s', s'')`` from rest at ``s = 0``, each ``(N,)``."""
    tau = t[:, None] - np.asarray(starts, dtype=float)[None, :]
    T = np.asarray(durations, dtype=float)[None, :]
    A = np.asarray(peaks, dtype=float)[None, :]
    tc = np.clip(tau, 0.0, T)
    k = 2.0 * np.pi / T
    acc = np.where((tau > 0) & (tau < T), 0.5 * A * (1.0 - np.cos(k * tc)), 0.0)
    vel = 0.5 * A * (tc - np.sin(k * tc) / k)
    pos = 0.5 * A * (0.5 * tc ** 2 - (1.0 - np.cos(k * tc)) / k ** 2) + 0.5 * A * T * np.maximum(tau - T, 0.0)
    return pos.sum(axis=1), vel.sum(axis=1), acc.sum(axis=1)


# ---------------------------------------------------------------- composition


def constant_position(p_C) -> PositionFn:
    p = np.asarray(p_C, dtype=float)

    def f(t):
        n = len(t)
        return np.tile(p, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))
    return f


def constant_factor(phi) -> FactorFn:
    phi = np.asarray(phi, dtype=float)

    def f(t):
        n = len(t)
        return np.tile(phi, (n, 1)), np.zeros((n, 3))
    return f


def time_warped(traj: TrajectoryFn, tau_fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
                ) -> TrajectoryFn:
    """``traj`` run on warped time ``tau(t)`` (chain rule, exact)."""
    def f(t):
        t = _t(t)
        tau, d1, d2 = tau_fn(t)
        k = traj(tau)
        return Kinematics(k.p_C, k.v_C * d1[:, None], k.a_C * (d1 ** 2)[:, None] + k.v_C * d2[:, None],
                          k.q_BC, k.omega_B * d1[:, None])
    return f


def sign_flipped(traj: TrajectoryFn) -> TrajectoryFn:
    """The same motion with ``-q`` (the same rotation), to keep a quaternion track continuous."""
    def f(t):
        k = traj(t)
        return Kinematics(k.p_C, k.v_C, k.a_C, -k.q_BC, k.omega_B)
    return f


def stop_warp(t0: float, tau0: float, T: float):
    """Warp that runs at rate 1 at ``t0`` and smoothly stops: ``tau' = 1 - S((t - t0)/T)``.
    The warped time ends at ``tau0 + T/2``."""
    def w(t):
        x = (t - t0) / T
        s, ds, _ = smoothstep5(x)
        xc = np.clip(x, 0.0, 1.0)
        tau = tau0 + T * (xc - smoothstep5_integral(xc))
        return tau, 1.0 - s, -ds / T
    return w


def start_warp(t0: float, T: float):
    """Warp that starts at rest at ``t0`` (``tau = 0``) and reaches rate 1 after ``T``
    (``tau = T/2`` then), running on at rate 1."""
    def w(t):
        x = (t - t0) / T
        s, ds, _ = smoothstep5(x)
        return T * smoothstep5_integral(x), s, ds / T
    return w


def rest_to_rest(p_a, q_a, p_b, q_b, t0: float, T: float) -> TrajectoryFn:
    """Move from pose A (at rest) to pose B (at rest) over ``[t0, t0 + T]``:
    ``p = p_a + S (p_b - p_a)``, ``q = q_a Exp(S delta)``, ``delta = Log(q_a^-1 q_b)`` constant."""
    p_a = np.asarray(p_a, dtype=float)
    dp = np.asarray(p_b, dtype=float) - p_a
    q_a = _unit(q_a)
    delta = so3.quat_log(so3.quat_mul(so3.quat_conj(q_a), _unit(q_b)))

    def f(t):
        t = _t(t)
        s, ds, dds = smoothstep5((t - t0) / T)
        p = p_a + s[:, None] * dp
        v = (ds / T)[:, None] * dp
        a = (dds / T ** 2)[:, None] * dp
        q, w = chain_attitude(q_a, [(s[:, None] * delta, (ds / T)[:, None] * delta)], len(t))
        return Kinematics(p, v, a, q, w)
    return f


def move_duration(p_a, q_a, p_b, q_b, v_max_m_s: float = 0.15, w_max_rad_s: float = 0.8,
                  t_min_s: float = 0.5) -> float:
    """A comfortable duration for :func:`rest_to_rest` (peak rate of ``S`` is 15/8 per unit)."""
    d = float(np.linalg.norm(np.asarray(p_b, dtype=float) - np.asarray(p_a, dtype=float)))
    ang = so3.angle_between(so3.quat_normalize(q_a), so3.quat_normalize(q_b))
    return max(t_min_s, 1.875 * d / v_max_m_s, 1.875 * ang / w_max_rad_s)


class PoseSequence:
    """Hold each pose ``(p_k, q_k)`` for ``hold_s``, then move rest-to-rest to the next
    (:func:`rest_to_rest`, duration :func:`move_duration`), cycling for ever.

    ``holds`` lists ``(tau_start, tau_end, p_C, q)`` of one cycle; ``period`` its length.
    Quaternion signs are aligned along the sequence (and flipped per cycle when the
    cycle closes on ``-q_0``), so the track is continuous.
    """

    def __init__(self, name: str, poses_p: np.ndarray, poses_q: np.ndarray, hold_s: float,
                 v_max_m_s: float = 0.3, w_max_rad_s: float = 1.0, description: str = ""):
        self.name = name
        self.description = description
        P = np.asarray(poses_p, dtype=float)
        Q = np.array([_unit(q) for q in poses_q])
        for k in range(1, len(Q)):
            if np.dot(Q[k - 1], Q[k]) < 0:
                Q[k] = -Q[k]
        self._P, self._Q = P, Q
        n = len(P)
        nxt = [(k + 1) % n for k in range(n)]
        self._move_T = np.array([move_duration(P[k], Q[k], P[j], Q[j], v_max_m_s, w_max_rad_s)
                                 for k, j in enumerate(nxt)])
        self._moves = [rest_to_rest(P[k], Q[k], P[j], Q[j], 0.0, self._move_T[k]) for k, j in enumerate(nxt)]
        self._hold = float(hold_s)
        self._start = np.concatenate([[0.0], np.cumsum(self._hold + self._move_T)])
        self.period = float(self._start[-1])
        q_end = self._moves[-1](np.array([self._move_T[-1]])).q_BC[0]
        self._cycle_flip = bool(np.dot(q_end, Q[0]) < 0)
        self.holds = [(float(self._start[k]), float(self._start[k] + self._hold), P[k].copy(), Q[k].copy())
                      for k in range(n)]

    def __call__(self, t) -> Kinematics:
        t = _t(t)
        cyc = np.floor(t / self.period)
        tc = t - cyc * self.period
        k = np.clip(np.searchsorted(self._start, tc, side="right") - 1, 0, len(self._P) - 1)
        n = len(t)
        p, v, a = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        q, w = np.zeros((n, 4)), np.zeros((n, 3))
        tm = tc - self._start[k] - self._hold  # time into the move (< 0: holding)
        hold = tm < 0
        p[hold], q[hold] = self._P[k[hold]], self._Q[k[hold]]
        for j in np.unique(k[~hold]):
            sel = np.nonzero(~hold & (k == j))[0]
            m = self._moves[j](tm[sel])
            p[sel], v[sel], a[sel], q[sel], w[sel] = m.p_C, m.v_C, m.a_C, m.q_BC, m.omega_B
        if self._cycle_flip:
            q *= np.where(np.mod(cyc, 2) == 1, -1.0, 1.0)[:, None]
        return Kinematics(p, v, a, q, w)


__all__ = ["Kinematics", "PoseSequence", "Trajectory", "TrajectoryFn", "chain_attitude", "quat_mul_batch", "quat_exp_batch",
           "right_jacobian_apply", "rotate_batch", "rotate_inv_batch", "smoothstep5", "smoothstep5_integral",
           "multisine", "accel_bumps", "constant_position", "constant_factor", "time_warped", "sign_flipped", "stop_warp",
           "start_warp", "rest_to_rest", "move_duration"]
