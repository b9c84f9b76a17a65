"""Shared pieces of the calibration algorithms: the error type, input checks, small geometry.

Every algorithm in this package is a pure function of numpy arrays that returns a
frozen dataclass with ``to_fields()`` (the rig fields it determines, under their
rig names, JSON-ready) and ``quality()`` (metrics for the wizard: RMS residuals,
uncertainties, counts). Data that cannot determine the parameters is refused
with :class:`CalibrationError` whose ``reason`` says why, in one sentence a
technician can act on.
"""
from __future__ import annotations

from typing import Any

import numpy as np


class CalibrationError(ValueError):
    """The data cannot determine the parameters; ``reason`` says why (one sentence)."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


def as_array(x: Any, tail: tuple[int, ...], name: str, *, min_rows: int = 0) -> np.ndarray:
    """``x`` as a float array of shape ``(N, *tail)`` (finite), else :class:`CalibrationError`."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f"{name} must be a numeric array of shape (N, {', '.join(map(str, tail))})") from None
    if a.ndim != 1 + len(tail) or a.shape[1:] != tail:
        want = "(N, " + ", ".join(map(str, tail)) + ")" if tail else "(N,)"
        raise CalibrationError(f"{name} has shape {a.shape}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f"{name} contains a non-finite value")
    if a.shape[0] < min_rows:
        raise CalibrationError(f"{name} has {a.shape[0]} rows, need at least {min_rows}")
    return a


def as_vector(x: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise CalibrationError(f"{name} must be {n} finite numbers")
    return a


def listify(x: Any) -> Any:
    """numpy -> nested Python lists/floats (JSON-ready rig field values)."""
    return np.asarray(x, dtype=float).tolist()


def kabsch(P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Rotation ``R`` minimising ``sum w_i |R p_i - q_i|^2`` (Wahba's problem, SVD solution)."""
    P = np.asarray(P, dtype=float)
    Q = np.asarray(Q, dtype=float)
    w = np.ones(len(P)) if w is None else np.asarray(w, dtype=float)
    H = (Q * w[:, None]).T @ P  # sum w q p^T
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def polar(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polar decomposition ``A = R @ S`` with ``R`` a rotation and ``S`` symmetric positive definite."""
    U, s, Vt = np.linalg.svd(np.asarray(A, dtype=float))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        raise CalibrationError("the accelerometer matrix has a negative determinant (axes mirrored)")
    S = Vt.T @ np.diag(s) @ Vt
    return R, 0.5 * (S + S.T)


def unit_rows(X: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(X, axis=1, keepdims=True)
    if np.any(n < 1e-12):
        raise CalibrationError("a vector with zero norm where a direction is needed")
    return X / n


def direction_spread(U: np.ndarray) -> tuple[float, np.ndarray]:
    """Smallest eigenvalue of the covariance of unit directions ``U`` (and all eigenvalues).

    1/3 for directions all over the sphere (or the six faces of a cube), 1/12 for a
    hemisphere, ~0 when the directions lie in a plane or a narrow cone.
    """
    C = np.cov(U.T, bias=True) if len(U) > 1 else np.zeros((3, 3))
    ev = np.linalg.eigvalsh(C)
    return float(ev[0]), ev


def count_distinct_directions(U: np.ndarray, min_angle_deg: float) -> int:
    """Greedy count of directions at least ``min_angle_deg`` apart from all those counted."""
    cos_t = np.cos(np.radians(min_angle_deg))
    reps: list[np.ndarray] = []
    for u in U:
        if all(float(u @ r) < cos_t for r in reps):
            reps.append(u)
    return len(reps)


def clean(value: Any) -> Any:
    """Plain JSON data for ``quality()``: numpy to Python, non-finite numbers to ``None``
    (storage refuses NaN and infinity)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    return value
