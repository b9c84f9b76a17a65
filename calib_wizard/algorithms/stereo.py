"""Stereo extrinsics from simultaneous views of a planar target (Bouguet; thesis 3.3.1.1, 5.4.1.2).

Model (rig convention, thesis ``CLp = R_St Cp + t_St``)::

    x_Ci = R_Ci_C @ x_C + t_Ci_C_m          (C = cameras[0], the reference)

``cv2.stereoCalibrate(obj, img1, img2, K1, d1, K2, d2, ...)`` returns ``R, T``
that map points from the FIRST camera's frame to the SECOND's:
``x_2 = R x_1 + T``. We pass the reference camera first, so
``R_Ci_C = R`` and ``t_Ci_C_m = T`` (target coordinates in metres give T in
metres). Intrinsics are held fixed (``CALIB_FIX_INTRINSIC``): calibrate them
first with :func:`camera.calibrate_intrinsics`.

Each view pair is labelled independently in each camera (:func:`camera.label_view`
with that camera's intrinsics). Quality: the RMS reprojection error of the joint
fit, the RMS epipolar distance (pixels, symmetric, on undistorted points) and
the scatter of the per-view relative poses ``R_2 R_1^T`` (its standard error is
the reported rotation / translation uncertainty).

Lazy imports (deliberate, start time): OpenCV, scipy and allantools are imported by the function
that uses them (the console imports the wizards without calibrating).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from calib_wizard.algorithms._common import CalibrationError, clean, listify
from calib_wizard.algorithms.camera import label_views
from fusion import so3
from rig.model import Camera, Target


@dataclass(frozen=True)
class StereoCalibration:
    camera_index: int
    R_Ci_C: np.ndarray  # (3, 3)
    t_Ci_C_m: np.ndarray  # (3,)
    rms_px: float
    epipolar_rms_px: float
    rot_std_deg: float  # standard error from the per-view scatter (conservative: single-view PnP is noisier)
    trans_std_m: float
    n_views: int
    rejected: tuple[tuple[int, str], ...] = ()

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.t_Ci_C_m))

    def to_fields(self) -> dict:
        i = self.camera_index
        return {f"cameras[{i}].R_Ci_C": listify(self.R_Ci_C), f"cameras[{i}].t_Ci_C_m": listify(self.t_Ci_C_m)}

    def quality(self) -> dict:
        return clean({"rms_px": self.rms_px, "epipolar_rms_px": self.epipolar_rms_px, "rot_std_deg": self.rot_std_deg,
                "trans_std_m": self.trans_std_m, "baseline_m": self.baseline_m, "n_views": self.n_views,
                "n_rejected": len(self.rejected), "rejected": [f"view {j}: {r}" for j, r in self.rejected]})


def epipolar_rms_px(R: np.ndarray, t: np.ndarray, cam1: Camera, cam2: Camera,
                    uv1: np.ndarray, uv2: np.ndarray) -> float:
    """RMS symmetric point-to-epipolar-line distance (px) on undistorted pixels, ``x_2 = R x_1 + t``."""
    import cv2

    p1 = cv2.undistortPoints(uv1.reshape(-1, 1, 2), cam1.K, cam1.dist, P=cam1.K).reshape(-1, 2)
    p2 = cv2.undistortPoints(uv2.reshape(-1, 1, 2), cam2.K, cam2.dist, P=cam2.K).reshape(-1, 2)
    E = so3.skew(np.asarray(t, dtype=float).reshape(3)) @ R
    F = np.linalg.inv(cam2.K).T @ E @ np.linalg.inv(cam1.K)
    h1 = np.c_[p1, np.ones(len(p1))]
    h2 = np.c_[p2, np.ones(len(p2))]
    l2 = h1 @ F.T  # lines in image 2
    l1 = h2 @ F  # lines in image 1
    e = np.sum(h2 * l2, axis=1)
    d2 = e / np.linalg.norm(l2[:, :2], axis=1)
    d1 = e / np.linalg.norm(l1[:, :2], axis=1)
    return float(np.sqrt(np.mean(np.r_[d1, d2] ** 2)))


def calibrate_stereo(
    views_ref: Sequence,
    views_i: Sequence,
    target: Target,
    cam_ref: Camera,
    cam_i: Camera,
    *,
    camera_index: int = 1,
    labelled: bool = False,
    min_views: int = 10,
    facing: str = "either",
) -> StereoCalibration:
    """``R_Ci_C, t_Ci_C_m`` of camera ``camera_index`` from view pairs (same instant, both cameras).

    ``views_ref[k]`` and ``views_i[k]`` are the blobs (``(n, 2)`` or
    :class:`camera.StillView`) of the reference camera and of camera i for
    the same target pose. Refuses fewer than ``min_views`` pairs that both
    cameras could label (``facing`` as in :func:`camera.label_views`).
    """
    import cv2

    if len(views_ref) != len(views_i):
        raise CalibrationError(f"{len(views_ref)} reference views but {len(views_i)} views of camera {camera_index}")
    obj = np.asarray(target.markers_T_m, dtype=float)
    ok_a, rej_a = label_views(views_ref, target, cam_ref.K, cam_ref.dist, labelled, facing)
    ok_b, rej_b = label_views(views_i, target, cam_i.K, cam_i.dist, labelled, facing)
    by_b = {j: p for j, p, _ in ok_b}
    pairs = [(p, by_b[j]) for j, p, _ in ok_a if j in by_b]
    reasons = {j: f"camera 0: {r}" for j, r in rej_a}
    reasons.update({j: f"camera {camera_index}: {r}" for j, r in rej_b if j not in reasons})
    rejected = sorted(reasons.items())
    if len(pairs) < min_views:
        why = "; ".join(f"view {j}: {r}" for j, r in rejected[:3])
        raise CalibrationError(f"too few view pairs seen by both cameras: {len(pairs)} of {len(views_ref)}, need "
                               f"at least {min_views}" + (f" ({why})" if why else ""))
    objs = [obj.astype(np.float32).reshape(-1, 1, 3) for _ in pairs]
    im1 = [p[0].astype(np.float32).reshape(-1, 1, 2) for p in pairs]
    im2 = [p[1].astype(np.float32).reshape(-1, 1, 2) for p in pairs]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
        objs, im1, im2, cam_ref.K, cam_ref.dist, cam_i.K, cam_i.dist, (cam_ref.width, cam_ref.height),
        criteria=crit, flags=cv2.CALIB_FIX_INTRINSIC)
    R = np.asarray(R, dtype=float)
    T = np.asarray(T, dtype=float).reshape(3)
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    # per-view relative poses (independent PnP with fixed intrinsics) for the scatter
    rots, trans = [], []
    for p1, p2 in pairs:
        ok1, r1, t1 = cv2.solvePnP(obj, p1, cam_ref.K, cam_ref.dist, flags=cv2.SOLVEPNP_IPPE)
        ok2, r2, t2 = cv2.solvePnP(obj, p2, cam_i.K, cam_i.dist, flags=cv2.SOLVEPNP_IPPE)
        if not (ok1 and ok2):
            continue
        R1, R2 = cv2.Rodrigues(r1)[0], cv2.Rodrigues(r2)[0]
        Rk = R2 @ R1.T
        rots.append(so3.log(R.T @ Rk))
        trans.append(t2.reshape(3) - Rk @ t1.reshape(3))
    n = len(rots)
    if n:  # robust (MAD) scatter: a planar 4-point PnP occasionally flips to its mirror pose
        ang = np.linalg.norm(np.array(rots), axis=1)
        dt = np.linalg.norm(np.array(trans) - T, axis=1)
        rot_std = float(np.degrees(1.4826 * np.median(ang)) / np.sqrt(n))
        trans_std = float(1.4826 * np.median(dt) / np.sqrt(n))
    else:
        rot_std = trans_std = float("nan")
    uv1 = np.vstack([p[0] for p in pairs])
    uv2 = np.vstack([p[1] for p in pairs])
    return StereoCalibration(
        camera_index=camera_index, R_Ci_C=R, t_Ci_C_m=T, rms_px=float(rms),
        epipolar_rms_px=epipolar_rms_px(R, T, cam_ref, cam_i, uv1, uv2), rot_std_deg=rot_std,
        trans_std_m=trans_std, n_views=len(pairs), rejected=tuple(rejected),
    )
