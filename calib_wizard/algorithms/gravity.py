"""Gravity in the reference camera frame from static intervals (thesis 5.4.1.1).

Model: at rest the calibrated accelerometer measures the specific force
``f_B = R_BC^T (0 - g_C)`` (thesis 2.2.5), so every static interval ``i`` with
the optical orientation ``q_BC,i`` gives ``g_C,i = -R(q_BC,i) f_B,i``.

The thesis aligns the marker plane with the vertical by hand and composes
``q_WC = q_BC * q_MB * q_WM``; here any static orientations do, and we average
them robustly: the median direction, rejection of intervals more than
``outlier_k`` robust standard deviations (and more than ``min_outlier_deg``)
away from it, then the mean of the rest. The spread of the kept directions
is the quality figure: it grows with motion during a step, an uncalibrated
accelerometer or a wrong marker-body rotation (``q_BC = q_MC * q_MB^-1`` from
the optical tracker inherits it). Averaging over different orientations
cancels part of those errors; :func:`marker_body.rotation_from_static_poses`
estimates gravity and the marker-body rotation jointly and removes them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_wizard.algorithms._common import CalibrationError, clean, as_array, listify
from fusion import so3


@dataclass(frozen=True)
class GravityCalibration:
    g_C_m_s2: np.ndarray  # (3,)
    spread_deg: float  # RMS angle of the kept intervals about the mean direction
    std_direction_deg: float  # standard error of the mean direction
    angle_from_initial_deg: float | None
    n_used: int
    n_rejected: int
    orientation_spread_deg: float  # RMS angle of the body orientations about their mean

    @property
    def norm_m_s2(self) -> float:
        return float(np.linalg.norm(self.g_C_m_s2))

    def to_fields(self) -> dict:
        return {"gravity_C_m_s2": listify(self.g_C_m_s2)}

    def quality(self) -> dict:
        return clean({
            "spread_deg": self.spread_deg,
            "std_direction_deg": self.std_direction_deg,
            "angle_from_initial_deg": self.angle_from_initial_deg,
            "norm_m_s2": self.norm_m_s2,
            "n_used": self.n_used,
            "n_rejected": self.n_rejected,
            "orientation_spread_deg": self.orientation_spread_deg,
        })


def _angle_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1)))


def estimate_gravity(
    q_BC_wxyz: np.ndarray,
    f_B_m_s2: np.ndarray,
    *,
    g_C_initial: np.ndarray | None = None,
    min_intervals: int = 2,
    max_spread_deg: float = 1.0,
    outlier_k: float = 4.0,
    min_outlier_deg: float = 0.5,
) -> GravityCalibration:
    """``g_C`` from per-interval optical orientations ``(N, 4)`` and calibrated accel means ``(N, 3)``."""
    q = as_array(q_BC_wxyz, (4,), "q_BC_wxyz")
    f = as_array(f_B_m_s2, (3,), "f_B_m_s2")
    if len(q) != len(f):
        raise CalibrationError(f"{len(q)} orientations but {len(f)} accelerometer means")
    if len(q) < min_intervals:
        raise CalibrationError(f"too few static intervals for gravity: {len(q)}, need at least {min_intervals}")
    if np.any(np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3):
        raise CalibrationError("q_BC_wxyz must be unit quaternions")
    R = so3.quat_to_rot_batch(q / np.linalg.norm(q, axis=1, keepdims=True))
    g_i = -np.einsum("nij,nj->ni", R, f)
    if np.any(np.linalg.norm(g_i, axis=1) < 1.0):
        raise CalibrationError("an accelerometer mean is far below 1 g: not static or not calibrated")
    med = np.median(g_i / np.linalg.norm(g_i, axis=1, keepdims=True), axis=0)
    ang = _angle_deg(g_i, med[None])
    mad = 1.4826 * float(np.median(ang))
    keep = ang <= max(outlier_k * mad, min_outlier_deg)
    if keep.sum() < min_intervals:
        raise CalibrationError("static intervals disagree on the gravity direction (too many outliers)")
    g = g_i[keep].mean(axis=0)
    dev = _angle_deg(g_i[keep], g[None])
    spread = float(np.sqrt(np.mean(dev ** 2)))
    if spread > max_spread_deg:
        raise CalibrationError(
            f"static intervals disagree on the gravity direction: spread {spread:.2f} deg > {max_spread_deg:g} deg "
            "(motion during a step, uncalibrated accelerometer, or a wrong marker-body rotation)")
    n_used = int(keep.sum())
    q_mean = so3.quat_normalize(np.linalg.eigh((q.T @ q))[1][:, -1])
    orient = np.degrees([so3.angle_between(q_mean, qi) for qi in q])
    ang0 = None if g_C_initial is None else float(_angle_deg(g[None], np.asarray(g_C_initial, float)[None])[0])
    return GravityCalibration(
        g_C_m_s2=g, spread_deg=spread, std_direction_deg=spread / np.sqrt(max(n_used - 1, 1)),
        angle_from_initial_deg=ang0, n_used=n_used, n_rejected=int((~keep).sum()),
        orientation_spread_deg=float(np.sqrt(np.mean(orient ** 2))),
    )
