"""Relative poses and tool tips with their covariances (for ``XToReference`` / ``XTipToReference``).

A pose of body ``X`` in a frame ``A`` is ``(p_X_A, R_XA)``: ``v_A = R_XA @ v_X + p_X_A``
(``p_X_A`` the origin of ``X`` in ``A``; as ``p_C`` / ``q_BC`` of the tracker). Its 6x6
covariance is that of the error ``e = [dp_A, dtheta_A]`` with

    p_true = p_hat + dp_A,      R_true = Exp(dtheta_A) @ R_hat        (left perturbation, in A)

the convention every pose covariance has when it leaves ``fusion/`` (``fusion/types.py``).

Relative pose of ``X`` in the frame of a reference body ``R`` (both seen in ``C``)::

    R_XR = R_RC^T R_XC,      p_X_R = R_RC^T (p_X_C - p_R_C)

To first order, with ``d = p_X_C - p_R_C`` (derivation: ``Exp(-a) Exp(b) ~ Exp(b - a)`` and
``R^T Exp(u) = Exp(R^T u) R^T``)::

    dtheta_R = R_RC^T (dtheta_X - dtheta_R)
    dp_R     = R_RC^T (dp_X - dp_R + [d]x dtheta_R)

so ``J_X = blockdiag(R_RC^T, R_RC^T)`` and ``J_R = [[-R_RC^T, R_RC^T [d]x], [0, -R_RC^T]]``.
The two bodies' errors are taken as independent unless their cross-covariance is given: for
bodies tracked from the same camera frames they are not exactly (a shared camera
calibration error moves both), which is why navigation uses the relative pose -- the
common part cancels in the mean; here it is simply not modelled in the covariance.

A tool tip ``t_X`` (in ``X``) defines the tip frame ``XTip``: same axes as ``X``, origin at the
tip (PLUS's ``StylusTip``): ``p_tip = p + R t_X``, ``R_tip = R``, and
``dp_tip = dp - [R t_X]x dtheta``, ``dtheta_tip = dtheta``.

The thesis (Claasen 2012) tracks one body in the camera frame only; this module is the
navigation layer's addition. Pure numpy, tested against finite differences and Monte Carlo.
"""
from __future__ import annotations

import numpy as np

from fusion import so3


def _pose_inputs(p, R, name: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=float).reshape(-1)
    R = np.asarray(R, dtype=float)
    if p.shape != (3,) or R.shape != (3, 3):
        raise ValueError(f"{name}: position must be (3,) and rotation (3, 3), got {p.shape} and {R.shape}")
    return p, R


def relative_jacobians(p_X_C, R_XC, p_R_C, R_RC) -> tuple[np.ndarray, np.ndarray]:
    """``(J_XR_X, J_XR_R)``: 6x6 Jacobians of the relative-pose error w.r.t. the errors of ``X`` and ``R``."""
    p_X_C, R_XC = _pose_inputs(p_X_C, R_XC, "body")
    p_R_C, R_RC = _pose_inputs(p_R_C, R_RC, "reference")
    Rt = R_RC.T
    J_X = np.zeros((6, 6))
    J_X[:3, :3] = Rt
    J_X[3:, 3:] = Rt
    J_R = np.zeros((6, 6))
    J_R[:3, :3] = -Rt
    J_R[:3, 3:] = Rt @ so3.skew(p_X_C - p_R_C)
    J_R[3:, 3:] = -Rt
    return J_X, J_R


def relative_pose(p_X_C, R_XC, p_R_C, R_RC, P_X=None, P_R=None, P_XR_cross=None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Pose of ``X`` in the frame of ``R``: ``(p_X_R, R_XR, P_rel)`` (module doc).

    ``P_X``, ``P_R``: 6x6 ``[dp_C, dtheta_C]`` covariances (``P_rel`` is ``None`` when either is
    missing); ``P_XR_cross``: optional ``E[e_X e_R^T]`` (default zero: independent).
    """
    p_X_C, R_XC = _pose_inputs(p_X_C, R_XC, "body")
    p_R_C, R_RC = _pose_inputs(p_R_C, R_RC, "reference")
    R_XR = R_RC.T @ R_XC
    p_X_R = R_RC.T @ (p_X_C - p_R_C)
    if P_X is None or P_R is None:
        return p_X_R, R_XR, None
    P_X = np.asarray(P_X, dtype=float)
    P_R = np.asarray(P_R, dtype=float)
    if P_X.shape != (6, 6) or P_R.shape != (6, 6):
        raise ValueError(f"pose covariances must be 6x6, got {P_X.shape} and {P_R.shape}")
    J_X, J_R = relative_jacobians(p_X_C, R_XC, p_R_C, R_RC)
    P = J_X @ P_X @ J_X.T + J_R @ P_R @ J_R.T
    if P_XR_cross is not None:
        C = J_X @ np.asarray(P_XR_cross, dtype=float) @ J_R.T
        P = P + C + C.T
    return p_X_R, R_XR, 0.5 * (P + P.T)


def tip_jacobian(R_XA, tip_X_m) -> np.ndarray:
    """6x6 Jacobian of the tip-frame error w.r.t. the body's error (module doc)."""
    R_XA = np.asarray(R_XA, dtype=float)
    t = np.asarray(tip_X_m, dtype=float).reshape(3)
    J = np.eye(6)
    J[:3, 3:] = -so3.skew(R_XA @ t)
    return J


def tip_pose(p_X_A, R_XA, tip_X_m, P=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Pose of the tip frame of ``X`` in ``A``: ``(p_tip_A, R_XA, P_tip)`` (``P_tip`` None without ``P``)."""
    p_X_A, R_XA = _pose_inputs(p_X_A, R_XA, "body")
    t = np.asarray(tip_X_m, dtype=float).reshape(-1)
    if t.shape != (3,):
        raise ValueError(f"tip must be (3,), got {t.shape}")
    p_tip = p_X_A + R_XA @ t
    if P is None:
        return p_tip, R_XA, None
    P = np.asarray(P, dtype=float)
    if P.shape != (6, 6):
        raise ValueError(f"pose covariance must be 6x6, got {P.shape}")
    J = tip_jacobian(R_XA, t)
    P_tip = J @ P @ J.T
    return p_tip, R_XA, 0.5 * (P_tip + P_tip.T)


def pose_error(p_true, R_true, p_hat, R_hat) -> np.ndarray:
    """``[dp, dtheta]`` with ``p_true = p_hat + dp``, ``R_true = Exp(dtheta) R_hat`` (the convention above)."""
    return np.concatenate([np.asarray(p_true, float) - np.asarray(p_hat, float),
                           so3.log(np.asarray(R_true, float) @ np.asarray(R_hat, float).T)])


def perturb(p, R, e) -> tuple[np.ndarray, np.ndarray]:
    """Apply an error ``e = [dp, dtheta]`` to a pose (inverse of :func:`pose_error`)."""
    e = np.asarray(e, dtype=float)
    return np.asarray(p, float) + e[:3], so3.exp(e[3:]) @ np.asarray(R, float)


__all__ = ["relative_pose", "relative_jacobians", "tip_pose", "tip_jacobian", "pose_error", "perturb"]
