"""Rotations: Hamilton unit quaternions (scalar first, ``wxyz``) and SO(3).

Conventions (the default everywhere in oitrack):

- A quaternion ``q_BC`` (array ``[w, x, y, z]``) maps body vectors to camera
  vectors: ``v_C = R(q_BC) @ v_B`` = ``q_BC * v_B * q_BC^-1`` (thesis 2.2.2).
- Composition reads like a chain: ``q_AC = q_BC * q_AB``, ``R_AC = R_BC @ R_AB``.
- ``exp``/``log`` map rotation vectors (axis * angle, rad) to and from SO(3).
  A *left* perturbation ``R = Exp(dtheta) @ R_hat`` is the right-invariant
  error of the RIEKF (dtheta expressed in C); a *right* perturbation
  ``R = R_hat @ Exp(dtheta)`` is the left-invariant one (dtheta in B).
- scipy uses ``xyzw``: convert only through :func:`to_scipy` / :func:`from_scipy`.

Pure numpy; every function accepts a single quaternion/vector. Batched helpers
are suffixed ``_batch`` and take a leading axis.
"""
from __future__ import annotations

import numpy as np

_EPS = 1e-12


def skew(v: np.ndarray) -> np.ndarray:
    """``[v]x`` such that ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_mul(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Hamilton product ``q * p`` (thesis 2.2.2)."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = p
    return np.array([
        w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1,
        w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
        w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1,
        w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1,
    ])


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate, the inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative scalar part (a canonical sign)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < _EPS:
        raise ValueError("quaternion has zero or non-finite norm")
    q = q / n
    return q if q[0] >= 0.0 else -q


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``R(q)`` of a unit quaternion ``wxyz``."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_to_rot_batch(q: np.ndarray) -> np.ndarray:
    """``(N, 4) -> (N, 3, 3)``."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``wxyz`` (``w >= 0``) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > max(R[0, 0], R[1, 1], R[2, 2]):
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    return quat_normalize(q)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(q) @ v`` = ``q * v * q^-1``."""
    return quat_to_rot(q) @ v


def quat_exp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``phi`` (rad): ``[cos(|phi|/2), sin(|phi|/2) phi/|phi|]``."""
    phi = np.asarray(phi, dtype=float)
    a = float(np.sqrt(phi @ phi))
    h = 0.5 * a
    if a < 1e-8:
        # Taylor series: sin(h)/a ~ 1/2 - a^2/48
        return np.array([1.0 - h * h / 2.0, *(phi * (0.5 - a * a / 48.0))])
    return np.array([np.cos(h), *(phi * (np.sin(h) / a))])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (rad) of a unit quaternion, angle in ``[0, pi]``."""
    q = quat_normalize(q)
    v = q[1:]
    s = float(np.sqrt(v @ v))
    if s < 1e-8:
        return 2.0 * v / max(q[0], _EPS)
    return v * (2.0 * np.arctan2(s, q[0]) / s)


def exp(phi: np.ndarray) -> np.ndarray:
    """SO(3) exponential (Rodrigues): rotation matrix of the rotation vector ``phi``."""
    phi = np.asarray(phi, dtype=float)
    a2 = float(phi @ phi)
    K = skew(phi)
    if a2 < 1e-12:
        return np.eye(3) + K + 0.5 * (K @ K)
    a = np.sqrt(a2)
    return np.eye(3) + (np.sin(a) / a) * K + ((1.0 - np.cos(a)) / a2) * (K @ K)


def left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian of SO(3): ``Exp(phi + d) = Exp(J_l(phi) d) Exp(phi)`` to first order in ``d``;
    ``J_l = I + (1 - cos a)/a^2 K + (a - sin a)/a^3 K^2`` with ``K = [phi]x``, ``a = |phi|``. The
    right Jacobian is ``J_r(phi) = J_l(-phi)`` (``Exp(phi + d) = Exp(phi) Exp(J_r(phi) d)``)."""
    phi = np.asarray(phi, dtype=float)
    a2 = float(phi @ phi)
    K = skew(phi)
    if a2 < 1e-12:
        return np.eye(3) + 0.5 * K + (K @ K) / 6.0
    a = np.sqrt(a2)
    return np.eye(3) + ((1.0 - np.cos(a)) / a2) * K + ((a - np.sin(a)) / (a2 * a)) * (K @ K)


def log(R: np.ndarray) -> np.ndarray:
    """SO(3) logarithm: rotation vector of ``R`` (via the quaternion, robust near pi)."""
    return quat_log(rot_to_quat(R))


def angle_between(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle (rad) of the rotation ``q_a^-1 * q_b``, in ``[0, pi]``.

    ``2 atan2(|vec(d)|, |w(d)|)`` of ``d = conj(q_a) * q_b``: accurate to rounding at every angle
    (``2 arccos(q_a . q_b)`` cannot resolve angles below ~4e-8 rad: arccos is flat at 1)."""
    a = np.asarray(q_a, dtype=float)
    b = np.asarray(q_b, dtype=float)
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    w = abs(float(a @ b))
    v = np.array([a[0] * b[1] - a[1] * b[0] - a[2] * b[3] + a[3] * b[2],
                  a[0] * b[2] + a[1] * b[3] - a[2] * b[0] - a[3] * b[1],
                  a[0] * b[3] - a[1] * b[2] + a[2] * b[1] - a[3] * b[0]])
    return 2.0 * float(np.arctan2(np.linalg.norm(v), w))


def is_rotation(R: np.ndarray, tol: float = 1e-6) -> bool:
    """True when ``R`` is 3x3, orthonormal within ``tol`` and has determinant +1."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        return False
    return bool(np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1.0) < tol)


def to_scipy(q_wxyz: np.ndarray) -> np.ndarray:
    """``wxyz`` -> ``xyzw`` (scipy's order); works on ``(..., 4)``."""
    q = np.asarray(q_wxyz, dtype=float)
    return q[..., [1, 2, 3, 0]]


def from_scipy(q_xyzw: np.ndarray) -> np.ndarray:
    """``xyzw`` -> ``wxyz``; works on ``(..., 4)``."""
    q = np.asarray(q_xyzw, dtype=float)
    return q[..., [3, 0, 1, 2]]
