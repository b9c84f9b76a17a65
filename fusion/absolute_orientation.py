"""Absolute orientation: the rigid motion between two corresponded 3D point sets (thesis 3.1.2.2).

Problem (weighted least squares, thesis notation ``C m_i = MC t + MC R M m_i``)::

    min_{R in SO(3), t, s}  sum_i w_i || dst_i - (s R src_i + t) ||^2

Three closed forms, which agree to rounding on the same data (tested):

- :func:`umeyama` -- Arun's SVD of the cross-covariance with Umeyama's
  reflection fix ``S = diag(1, 1, det(V U^T))`` (Umeyama 1991; thesis
  "Umeyama's strict solution"); optional scale (Umeyama's eq. 42).
- :func:`horn` -- Horn 1987: the rotation is the unit quaternion that is the
  eigenvector of the largest eigenvalue of the symmetric 4x4 matrix ``N``
  built from ``S_uv = sum w_i src'_u dst'_v`` (thesis step 3).
- :func:`walker` -- Walker, Shao & Volz 1991, dual-number quaternions,
  positional data only (the thesis's choice, section 3.1.2.2); rotation and
  translation come out of one eigenproblem.

The thesis compares the three on synthetic data and finds Horn's position
slightly worse (Table 3.3). That is an artefact of how its scale was handled
(Horn's step 5 estimates a scale; with ``s`` fixed to 1 all three minimise the
same cost and have the same minimiser) -- here, with scale off, they agree to
1e-12, which the tests check.

Every function rejects bad input first with a ``ValueError`` that says what is
wrong: shape mismatch, fewer than 3 points (with positive weight), non-finite
values, negative weights, and degenerate (coincident or collinear) point sets,
for which the rotation about the line is undetermined.

Pure numpy, no I/O.
"""
from __future__ import annotations

import numpy as np

from fusion import so3

#: Second/first singular value of a centred point set below which it is called collinear.
COLLINEAR_TOL = 1e-6


def _check(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None,
           collinear_tol: float = COLLINEAR_TOL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate, and return ``(src, dst, w)`` with ``w`` normalised to sum 1."""
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.ndim != 2 or src.shape[1] != 3 or dst.shape != src.shape:
        raise ValueError(f"src and dst must both be (n, 3); got {src.shape} and {dst.shape}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise ValueError("src/dst contain non-finite values")
    n = src.shape[0]
    if weights is None:
        w = np.ones(n)
    else:
        w = np.asarray(weights, dtype=float).reshape(-1)
        if w.shape[0] != n:
            raise ValueError(f"weights must have length {n}; got {w.shape[0]}")
        if not np.all(np.isfinite(w)) or np.any(w < 0.0):
            raise ValueError("weights must be finite and non-negative")
    if int(np.count_nonzero(w > 0.0)) < 3:
        raise ValueError(f"absolute orientation needs at least 3 points with positive weight; got "
                         f"{int(np.count_nonzero(w > 0.0))}")
    w = w / w.sum()
    for name, P in (("src", src), ("dst", dst)):
        c = w @ P
        sv = np.linalg.svd(np.sqrt(w)[:, None] * (P - c), compute_uv=False)
        if sv[0] <= 1e-15 * max(1.0, float(np.abs(P).max())):
            raise ValueError(f"{name} points are all coincident: the rotation is undetermined")
        if sv[1] < collinear_tol * sv[0]:
            raise ValueError(f"{name} points are collinear (singular values {sv[0]:.3g}, {sv[1]:.3g}): "
                             "the rotation about their line is undetermined")
    return src, dst, w


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False,
            weights: np.ndarray | None = None):
    """``dst ~ s R src + t``: returns ``(R, t)``, or ``(R, t, s)`` when ``with_scale``.

    Umeyama 1991: ``Sigma = sum w_i dst'_i src'_i^T = U D V^T``,
    ``R = U S V^T`` with ``S = diag(1, 1, det(U) det(V))`` (never a reflection),
    ``s = tr(D S) / sigma_src^2``, ``t = mu_dst - s R mu_src``.
    """
    src, dst, w = _check(src, dst, weights)
    mu_s = w @ src
    mu_d = w @ dst
    A = src - mu_s
    B = dst - mu_d
    Sigma = (B * w[:, None]).T @ A  # sum w dst' src'^T (3x3)
    U, D, Vt = np.linalg.svd(Sigma)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2] = -1.0
    R = (U * S) @ Vt
    if with_scale:
        var_s = float(np.sum(w * np.sum(A * A, axis=1)))
        s = float(np.sum(D * S) / var_s)
        t = mu_d - s * R @ mu_s
        return R, t, s
    t = mu_d - R @ mu_s
    return R, t


def horn(src: np.ndarray, dst: np.ndarray, with_scale: bool = False,
         weights: np.ndarray | None = None):
    """Horn 1987 unit-quaternion closed form: ``(R, t)`` or ``(R, t, s)``.

    ``S_uv = sum w_i src'_{i,u} dst'_{i,v}`` and ``N`` as in the thesis (step 3);
    ``q`` = eigenvector of the largest eigenvalue of ``N`` (wxyz, Hamilton,
    ``dst' ~ q src' q*``). The scale, when asked for, is the least-squares one
    with ``R`` fixed (Horn's asymmetric form, the thesis's step 5), which is
    the same as Umeyama's.
    """
    src, dst, w = _check(src, dst, weights)
    mu_s = w @ src
    mu_d = w @ dst
    A = src - mu_s
    B = dst - mu_d
    M = (A * w[:, None]).T @ B  # M[u, v] = S_uv
    Sxx, Sxy, Sxz = M[0]
    Syx, Syy, Syz = M[1]
    Szx, Szy, Szz = M[2]
    N = np.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
    ])
    evals, evecs = np.linalg.eigh(N)
    q = so3.quat_normalize(evecs[:, int(np.argmax(evals))])
    R = so3.quat_to_rot(q)
    if with_scale:
        var_s = float(np.sum(w * np.sum(A * A, axis=1)))
        s = float(np.sum(w * np.sum(B * (A @ R.T), axis=1)) / var_s)
        return R, mu_d - s * R @ mu_s, s
    return R, mu_d - R @ mu_s


def _Q(v: np.ndarray) -> np.ndarray:
    """Left-multiplication matrix of a quaternion in Walker's ``[x, y, z, w]`` order: ``Q(a) b = a * b``."""
    x, y, z, w = v
    return np.array([[w, -z, y, x], [z, w, -x, y], [-y, x, w, z], [-x, -y, -z, w]])


def _W(v: np.ndarray) -> np.ndarray:
    """Right-multiplication matrix (``[x, y, z, w]``): ``W(a) b = b * a``."""
    x, y, z, w = v
    return np.array([[w, z, -y, x], [-z, w, x, y], [y, -x, w, z], [-x, -y, -z, w]])


def walker(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None):
    """Walker, Shao & Volz 1991 dual-quaternion method (positional data): ``(R, t)``.

    With position quaternions ``m~ = [m / 2, 0]`` (xyzw) and weights ``w_i``
    (normalised to sum 1 here; the thesis writes them unweighted)::

        C1 = -2 sum w_i Q(dst~_i)^T W(src~_i)
        C2 = (sum w_i) I
        C3 =  2 sum w_i (W(src~_i) - Q(dst~_i))
        A  = 1/2 (C3^T (C2 + C2^T)^-1 C3 - C1 - C1^T)
        r  = eigenvector of the largest eigenvalue of A     (real part: rotation)
        s  = -(C2 + C2^T)^-1 C3 r                           (dual part)
        t  = 2 vec(W(r)^T s)

    The thesis prints ``C2 = m * I_m`` (a typo for ``(sum of weights) I_4``).
    """
    src, dst, w = _check(src, dst, weights)
    ps = np.c_[0.5 * src, np.zeros(len(src))]
    pd = np.c_[0.5 * dst, np.zeros(len(dst))]
    C1 = np.zeros((4, 4))
    C3 = np.zeros((4, 4))
    for wi, a, b in zip(w, pd, ps):
        Qa = _Q(a)
        Wb = _W(b)
        C1 -= 2.0 * wi * Qa.T @ Wb
        C3 += 2.0 * wi * (Wb - Qa)
    C2 = float(w.sum()) * np.eye(4)
    inv = np.linalg.inv(C2 + C2.T)
    A = 0.5 * (C3.T @ inv @ C3 - C1 - C1.T)
    evals, evecs = np.linalg.eigh(A)
    r = evecs[:, int(np.argmax(evals))]
    s = -inv @ C3 @ r
    tq = _W(r).T @ s
    q_wxyz = so3.quat_normalize(np.r_[r[3], r[:3]])
    R = so3.quat_to_rot(q_wxyz)
    t = 2.0 * tq[:3]  # invariant to the sign of the eigenvector (s flips with r)
    return R, t


def rms_residual(R: np.ndarray, t: np.ndarray, src: np.ndarray, dst: np.ndarray, s: float = 1.0) -> float:
    """RMS of ``|dst - (s R src + t)|`` (metres when the points are)."""
    r = np.asarray(dst, float) - (s * np.asarray(src, float) @ np.asarray(R).T + t)
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


METHODS = {"umeyama": umeyama, "horn": horn, "walker": walker}


def solve(method: str, src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None):
    """``(R, t)`` by name: ``"umeyama"`` | ``"horn"`` | ``"walker"`` (no scale)."""
    try:
        fn = METHODS[method]
    except KeyError:
        raise ValueError(f"unknown absolute-orientation method {method!r}; choose one of {sorted(METHODS)}") from None
    return fn(src, dst, weights=weights)
