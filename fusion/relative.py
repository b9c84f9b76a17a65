"""Relative poses (``XToReference``) and tool tips, with first-order covariances.

Convention (``fusion.types``): a pose covariance is 6x6 over ``[dp, dtheta]`` with a *left*
attitude error, ``p = p_hat + dp``, ``R = Exp(dtheta) R_hat``, both expressed in the frame the
pose is given in: ``C`` for tracker poses, the reference body's frame ``R`` for relative ones.

Relative pose of body ``X`` in the reference body ``R`` (both given in ``C``)::

    R_XR = R_RC^T R_XC                      (q_XR: maps X vectors to R vectors)
    p_R  = R_RC^T (p_X - p_Ref)             (origin of X in the reference frame)

First order, with ``Delta = p_X - p_Ref`` (in ``C``) and the errors of ``X`` ``(d, c)`` and of the
reference ``(b, a)`` (each ``[dp_C, dtheta_C]``): from ``R_RC^T = R_hat^T Exp(-a)`` and
``Exp(-a) Exp(c) ~ Exp(c - a)``::

    dtheta_R = R_RC^T (c - a)
    dp_R     = R_RC^T (d - b + [Delta]x a)          (-a x Delta = [Delta]x a)

so ``J_X = blockdiag(R_RC^T, R_RC^T)``, ``J_Ref = [[-R_RC^T, R_RC^T [Delta]x], [0, -R_RC^T]]`` and
``P_rel = J_X P_X J_X^T + J_Ref P_Ref J_Ref^T (+ J_X P_XRef J_Ref^T + transpose)``. The two
bodies' estimates are independent when they come from separate filters (the cross term
``P_XRef`` is zero then; a joint filter passes it). Both share the camera calibration, whose
error is not in either covariance: relative poses cancel most of it (a camera moved by ``T``
moves both bodies by ``T``), which is why navigation reports them.

Tip ``t_X`` (in ``X``, from a pivot calibration with covariance ``Sigma_t``) in the frame ``F`` of a
pose ``(p, R)`` given in ``F``::

    p_tip = p + R t_X,    d p_tip = dp - [R t_X]x dtheta + R d t_X
    P_tip = J P_pose J^T + R Sigma_t R^T,    J = [I, -[R t_X]x]

The **95 % radius** reported (``tip_r95_mm``) is the largest semi-axis of the 3-D 95 %
ellipsoid, ``sqrt(chi2_3(0.95) lambda_max(P_tip)) = 2.796 sqrt(lambda_max)``: the sphere of that
radius contains the ellipsoid, so the tip is inside it with at least 95 % probability (checked
by Monte Carlo). The ellipsoid itself (``P_tip``) is returned too.

The arithmetic is compiled (:mod:`fusion._nav_kernels`: a navigation rig composes every body
with the reference at every IMU sample); these functions check their input and call it.
Pure, no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion import _nav_kernels as _k
from fusion import so3
from fusion.types import NAN3, NAN4, NAN66, STATUS_RANK, BodyState, RelativeState, Tip, TrackStatus

CHI2_3_95 = 7.814727903251178  # scipy.stats.chi2.ppf(0.95, 3)
R95_FACTOR = float(np.sqrt(CHI2_3_95))  # 2.7955
_Z6 = np.zeros((6, 6))
_Z3 = np.zeros((3, 3))
_Z3V = np.zeros(3)


@dataclass(frozen=True)
class RelativePose:
    """Pose of body ``X`` in the reference body's frame ``R`` (``XToReference``)."""

    p_R: np.ndarray  # (3,) origin of X in R, m
    q_XR: np.ndarray  # (4,) wxyz, v_R = R(q_XR) v_X
    P_pose: np.ndarray  # (6, 6) [dp_R, dtheta_R], left perturbation in R

    @property
    def R_XR(self) -> np.ndarray:
        return so3.quat_to_rot(self.q_XR)


def _check_pose(p, q, P, what: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=float).reshape(3)
    q = np.asarray(q, dtype=float).reshape(4)
    P = np.ascontiguousarray(P, dtype=float)
    if P.shape != (6, 6):
        raise ValueError(f"{what}: the pose covariance must be 6x6 [dp, dtheta], got {P.shape}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and np.all(np.isfinite(P))):
        raise ValueError(f"{what}: pose or covariance is not finite")
    return p, so3.quat_to_rot(so3.quat_normalize(q)), P


def relative_jacobians(p_X_C, R_XC, p_Ref_C, R_RC) -> tuple[np.ndarray, np.ndarray]:
    """``(J_X, J_Ref)``: ``d[dp_R, dtheta_R] / d[dp_C, dtheta_C]`` of X and of the reference."""
    Rt = np.asarray(R_RC, dtype=float).T
    delta = np.asarray(p_X_C, dtype=float) - np.asarray(p_Ref_C, dtype=float)
    J_X = np.zeros((6, 6))
    J_X[:3, :3] = Rt
    J_X[3:, 3:] = Rt
    J_R = np.zeros((6, 6))
    J_R[:3, :3] = -Rt
    J_R[:3, 3:] = Rt @ so3.skew(delta)
    J_R[3:, 3:] = -Rt
    return J_X, J_R


def relative_pose(p_X_C, q_XC, P_X, p_Ref_C, q_RC, P_Ref, P_X_Ref=None) -> RelativePose:
    """Pose of ``X`` in the reference body's frame with its first-order covariance (module docstring).

    ``P_X``, ``P_Ref``: 6x6 ``[dp_C, dtheta_C]``; ``P_X_Ref`` the cross-covariance ``E[e_X e_Ref^T]``
    (default 0: separate filters)."""
    p_X, R_X, P_X = _check_pose(p_X_C, q_XC, P_X, "body")
    p_R, R_R, P_R = _check_pose(p_Ref_C, q_RC, P_Ref, "reference")
    cross = P_X_Ref is not None
    C = np.ascontiguousarray(P_X_Ref, dtype=float).reshape(6, 6) if cross else _Z6
    p_rel, R_XR, P = _k.relative(p_X, R_X, P_X, p_R, R_R, P_R, C, cross)
    return RelativePose(p_rel, _k.rot_to_quat(R_XR), P)


def tip(p_F, q_XF, P_pose, tip_X_m, Sigma_tip=None) -> Tip:
    """Tip position in the frame ``F`` of a pose ``(p_F, q_XF)`` (``C`` or the reference's), its
    covariance and 95 % radius (module docstring). ``Sigma_tip``: 3x3 covariance of the tip in ``X``."""
    p, R, P = _check_pose(p_F, q_XF, P_pose, "pose")
    t = np.asarray(tip_X_m, dtype=float).reshape(3)
    has = Sigma_tip is not None
    Sig = np.ascontiguousarray(Sigma_tip, dtype=float).reshape(3, 3) if has else _Z3
    p_tip, Pt, r95 = _k.tip(p, R, P, t, Sig, has)
    return Tip(p_tip, Pt, float(r95))


def tip_in_reference(p_X_C, q_XC, P_X, p_Ref_C, q_RC, P_Ref, tip_X_m, Sigma_tip=None, P_X_Ref=None) -> Tip:
    """The tip of ``X`` in the reference body's frame: :func:`relative_pose` then :func:`tip`."""
    rel = relative_pose(p_X_C, q_XC, P_X, p_Ref_C, q_RC, P_Ref, P_X_Ref)
    return tip(rel.p_R, rel.q_XR, rel.P_pose, tip_X_m, Sigma_tip)


# ----------------------------------------------------------------------------------- tracked bodies

_HAS_POSE = (TrackStatus.TRACKING, TrackStatus.COASTING)


def body_tip(p_C: np.ndarray, R_XC: np.ndarray, P_pose: np.ndarray, tip_X_m: np.ndarray,
             Sigma_tip: np.ndarray | None = None) -> Tip:
    """:func:`tip` without the input checks, for a tracker's own (finite, well-formed) poses."""
    has = Sigma_tip is not None
    p, P, r95 = _k.tip(p_C, R_XC, P_pose, tip_X_m, Sigma_tip if has else _Z3, has)
    return Tip(p, P, float(r95))


def relative_state(body: BodyState, ref: BodyState, tip_X_m: np.ndarray | None = None) -> RelativeState:
    """``body`` in the frame of ``ref`` (:func:`relative_pose`, separate filters: no cross term) with
    the tip in that frame. The status is the worse of the two (``fusion.types.STATUS_RANK``): a
    coasting reference makes the relative pose coasting, a lost or missing one makes it lost with a
    NaN pose (a pose in a frame nobody tracks is no pose), and ``reason`` says which body it was."""
    sb, sr = body.status, ref.status
    status = sb if STATUS_RANK[sb] >= STATUS_RANK[sr] else sr
    if status == TrackStatus.TRACKING:
        reason = ""
    elif STATUS_RANK[sr] >= STATUS_RANK[sb]:
        reason = f"reference {ref.name} {sr.value}"
    else:
        reason = f"{body.name} {sb.value}"
    if sb not in _HAS_POSE or sr not in _HAS_POSE:
        return RelativeState(body.name, ref.name, body.t_s, NAN3, NAN4, NAN66,
                             TrackStatus.LOST if status != TrackStatus.INITIALISING else status, reason)
    has = tip_X_m is not None
    p, q, P, tp, tP, r95 = _k.relative_q(body.p_C, body.q_XC, body.P_pose, ref.p_C, ref.q_XC, ref.P_pose,
                                         tip_X_m if has else _Z3V, has)
    t = Tip(tp, tP, float(r95)) if has else None
    return RelativeState(body.name, ref.name, body.t_s, p, q, P, status, reason, t)


def tip_jacobian(R_XF, tip_X_m) -> np.ndarray:
    """6x6 Jacobian of the *tip frame's* pose error (same axes as ``X``, origin at the tip: PLUS's
    ``StylusTip``) w.r.t. the body's ``[dp, dtheta]``: ``[[I, -[R t_X]x], [0, I]]``."""
    J = np.eye(6)
    J[:3, 3:] = -so3.skew(np.asarray(R_XF, dtype=float) @ np.asarray(tip_X_m, dtype=float).reshape(3))
    return J


def tip_pose(p_F, R_XF, tip_X_m, P_pose=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Pose of the tip frame in ``F`` as ``(p_tip_F, P_tip)`` (rotation: the body's ``R_XF``); ``P_tip`` the
    6x6 ``[dp, dtheta]`` covariance (None without ``P_pose``) -- the attitude rows that :func:`tip`'s
    3x3 position covariance leaves out, for a transform ``XTipToF`` with its full covariance."""
    R = np.asarray(R_XF, dtype=float)
    t = np.asarray(tip_X_m, dtype=float).reshape(3)
    p_tip = np.asarray(p_F, dtype=float).reshape(3) + R @ t
    if P_pose is None:
        return p_tip, None
    J = tip_jacobian(R, t)
    P = J @ np.asarray(P_pose, dtype=float).reshape(6, 6) @ J.T
    return p_tip, 0.5 * (P + P.T)


__all__ = ["RelativePose", "relative_state", "body_tip", "Tip", "relative_pose", "relative_jacobians", "tip",
           "tip_in_reference", "tip_pose", "tip_jacobian", "CHI2_3_95",
           "R95_FACTOR"]
