"""Pivot calibration of a tool tip: the tool turns about its tip held in a divot.

Model: pose ``i`` of the body ``X`` in a frame ``F`` (the cameras' ``C``, or a reference body's
frame when the divot moves with it) is ``(p_i, R_i)``; the tip ``t`` (in ``X``) stays at the
pivot point ``c`` (in ``F``)::

    R_i t + p_i = c     for every i      ->    [R_i  -I] [t; c] = -p_i

**Algebraic one step** (Yaniv 2015, "Which pivot calibration?", SPIE 9415, section 2.1.2): the
stacked ``3N x 6`` system solved by least squares (SVD). Residual of pose ``i``:
``r_i = R_i t + p_i - c``; the **RMS residual** reported is the 3-D one,
``sqrt(mean_i |r_i|^2)`` (scikit-surgerycalibration reports the per-coordinate RMS, which is
this divided by sqrt(3)). The tip's covariance is ``s^2 (A^T A)^-1`` (its tip block), ``s^2``
the residual variance per coordinate (``SSR / (3N - 6)``).

**RANSAC**: minimal samples of 3 poses (seeded: the same data, the same answer). Without a
threshold (``inlier_mm=None``, the default) each sample is scored by the median of ``|r_i|``
(least median of squares, Rousseeuw 1984), which needs no noise figure; the noise is then
estimated from the best median, ``sigma = median / 1.538`` (the median of the norm of a 3-D
Gaussian of ``sigma`` per coordinate), and the inliers are ``|r_i| < 4.03 sigma``
(``sqrt(chi2_3(0.999))``). With ``inlier_mm`` the classic consensus count is used instead.
The inliers are refitted by least squares (twice: refit, re-select); refused when fewer than
``min_inlier_fraction`` of the poses agree. Poses with a mislabelled marker (a few mm to cm
off) then do not pull the tip, and clean data loses about 0.1 % of its poses.

**How much rotation is enough.** Eliminating ``c`` (``c = mean(R_i) t + mean(p_i)``) leaves
``(R_i - Rbar) t = -(p_i - pbar)``: the tip is determined by how much the rotations differ. The
``spread`` is the smallest singular value of the stacked ``R_i - Rbar`` divided by ``sqrt(N)``,
in degrees: for small rotations ``dtheta_i`` about the mean it is
``min_u sqrt(mean_i |dtheta_i x u|^2)``, the RMS rotation about the least-excited direction.
Turning about one axis only (a hinge) leaves the tip along that axis undetermined and the
spread near 0. Refused below ``min_spread_deg`` (5 deg): then the tip error along the weak
direction is ``sigma_r / (spread sqrt(N))`` -- with the optical pose noise of about 0.3 mm,
0.15 mm at 500 poses but 0.5 mm at 50, and it grows without bound as the spread falls.
The largest angle of a pose from the mean orientation (``max_angle_deg``) is reported too.

A result whose RMS residual exceeds ``max_rms_mm`` (5 mm: several times what the optical pose
noise gives at a 17 cm lever) is refused: the tip was not held still.

Pure numpy; returns :class:`PivotResult` (``to_fields()``, ``quality()``) or raises
:class:`CalibrationError`.

Lazy imports (deliberate, start time): OpenCV, scipy and allantools are imported by the function
that uses them (the console imports the wizards without calibrating).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calib_wizard.algorithms._common import CalibrationError, as_array
from fusion import so3
from fusion.so3 import quat_to_rot_batch

MIN_POSES = 10
MIN_SPREAD_DEG = 5.0
MEDIAN_CHI3 = 1.5382  # median of |n| for n ~ N(0, I_3): sqrt(chi2_3.ppf(0.5))
LMEDS_GATE = 4.0331  # sqrt(chi2_3.ppf(0.999))
METHODS = ("lsq", "ransac")


@dataclass(frozen=True)
class PivotResult:
    """A pivot calibration: the tip in the body frame and the pivot point in the tracking frame."""

    tip_X_m: np.ndarray  # (3,)
    pivot_F_m: np.ndarray  # (3,)
    rms_m: float  # 3-D RMS residual over the poses used
    residuals_m: np.ndarray  # (N,) |r_i| of every pose (also the outliers)
    inliers: np.ndarray  # (N,) bool, the poses used
    spread_deg: float
    max_angle_deg: float
    tip_cov_m2: np.ndarray  # (3, 3)
    method: str
    tip_field: str = ""  # the rig field (e.g. "tools[1].tip_T_m"); set by the caller
    body: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def n_poses(self) -> int:
        return int(len(self.residuals_m))

    @property
    def n_used(self) -> int:
        return int(np.count_nonzero(self.inliers))

    @property
    def rms_mm(self) -> float:
        return 1e3 * self.rms_m

    def to_fields(self) -> dict:
        if not self.tip_field:
            raise CalibrationError("the pivot result names no rig field (no body given)")
        return {self.tip_field: [float(v) for v in self.tip_X_m]}

    def quality(self) -> dict:
        from fusion.relative import R95_FACTOR

        lam = float(max(np.linalg.eigvalsh(self.tip_cov_m2)[-1], 0.0))
        return {"body": self.body, "method": self.method, "n_poses": self.n_poses, "n_used": self.n_used,
                "rms_residual_mm": self.rms_mm, "max_residual_mm": 1e3 * float(self.residuals_m[self.inliers].max()),
                "spread_deg": self.spread_deg, "max_angle_deg": self.max_angle_deg,
                "tip_sigma_mm": (1e3 * np.sqrt(np.clip(np.diag(self.tip_cov_m2), 0, None))).tolist(),
                "tip_r95_mm": 1e3 * R95_FACTOR * float(np.sqrt(lam)),
                "pivot_F_m": self.pivot_F_m.tolist(), **self.extra}


def _rotations(R_or_q) -> np.ndarray:
    a = np.asarray(R_or_q, dtype=float)
    if a.ndim == 2 and a.shape[1] == 4:
        n = np.linalg.norm(a, axis=1, keepdims=True)
        if np.any(n < 1e-9):
            raise CalibrationError("a pose has a zero quaternion")
        return quat_to_rot_batch(a / n)
    return as_array(a, (3, 3), "rotations")


def spread(R: np.ndarray) -> tuple[float, float]:
    """``(spread_deg, max_angle_deg)`` of rotations ``R (N, 3, 3)`` (module docstring)."""
    Rbar = R.mean(axis=0)
    s = np.linalg.svd((R - Rbar).reshape(-1, 3), compute_uv=False)
    U, _, Vt = np.linalg.svd(Rbar)
    Rm = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt  # the mean rotation (chordal)
    ang = [float(np.linalg.norm(so3.log(Rm.T @ Ri))) for Ri in R]
    return float(np.degrees(s[-1] / np.sqrt(len(R)))), float(np.degrees(max(ang)))


def _lsq(p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(x = [t; c], A, b)`` of the algebraic one-step system."""
    n = len(p)
    A = np.zeros((3 * n, 6))
    A[:, :3] = R.reshape(-1, 3)
    A[:, 3:] = np.tile(-np.eye(3), (n, 1))
    b = -p.reshape(-1)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    return x, A, b


def _residuals(p, R, t, c) -> np.ndarray:
    return np.linalg.norm(np.einsum("nij,j->ni", R, t) + p - c, axis=1)


def pivot_calibration(p_F_m, R_or_q, *, method: str = "lsq", min_spread_deg: float = MIN_SPREAD_DEG,
                      min_poses: int = MIN_POSES, inlier_mm: float | None = None, iterations: int = 300,
                      min_inlier_fraction: float = 0.5, seed: int = 0, max_rms_mm: float = 5.0,
                      tip_field: str = "", body: str = "") -> PivotResult:
    """Tip and pivot point from poses ``p_F_m (N, 3)`` and rotations (``(N, 3, 3)`` or ``(N, 4)`` wxyz
    quaternions) of the body in a frame ``F`` (module docstring); ``method`` ``"lsq"`` or ``"ransac"``."""
    if method not in METHODS:
        raise CalibrationError(f"unknown pivot method {method!r}; choose one of {', '.join(METHODS)}")
    p = as_array(p_F_m, (3,), "positions")
    R = _rotations(R_or_q)
    if len(R) != len(p):
        raise CalibrationError(f"{len(p)} positions but {len(R)} rotations")
    if len(p) < min_poses:
        raise CalibrationError(f"only {len(p)} poses of the tool, need at least {min_poses}: keep its markers in "
                               "view of both cameras while pivoting")
    sp, mx = spread(R)
    if sp < min_spread_deg:
        raise CalibrationError(f"the tool turned too little about its tip: rotation spread {sp:.1f} deg (RMS "
                               f"about the least-turned axis; the largest tilt {mx:.1f} deg), need at least "
                               f"{min_spread_deg:g} deg: pivot it in a cone, about two axes, 20-30 deg each way")
    inl = np.ones(len(p), bool)
    extra: dict = {}
    if method == "ransac":
        rng = np.random.default_rng(seed)
        best = None
        for _ in range(max(1, int(iterations))):
            k = rng.choice(len(p), 3, replace=False)
            x, A, _ = _lsq(p[k], R[k])
            if np.linalg.matrix_rank(A, tol=1e-3) < 6:
                continue  # three nearly equal rotations: no model
            r = _residuals(p, R, x[:3], x[3:])
            score = -np.count_nonzero(r < inlier_mm * 1e-3) if inlier_mm is not None else float(np.median(r))
            if best is None or score < best[0]:
                best = (score, r)
        if best is None:
            raise CalibrationError("no three poses differ enough in rotation to define a tip")
        r = best[1]
        for _ in range(2):
            thr = inlier_mm * 1e-3 if inlier_mm is not None else LMEDS_GATE * float(np.median(r)) / MEDIAN_CHI3
            inl = r < thr
            if inl.sum() < max(min_poses, min_inlier_fraction * len(p)):
                raise CalibrationError(f"only {int(inl.sum())} of {len(p)} poses agree on one tip within "
                                       f"{thr * 1e3:.2f} mm (need {100 * min_inlier_fraction:.0f} %): did the tip "
                                       "slip out of the divot?")
            x, _, _ = _lsq(p[inl], R[inl])
            r = _residuals(p, R, x[:3], x[3:])
        inl = r < thr
        extra = {"inlier_mm": thr * 1e3, "iterations": int(iterations), "seed": int(seed),
                 "threshold": "given" if inlier_mm is not None else "least median (4.03 sigma)"}
        sp, mx = spread(R[inl])
        if sp < min_spread_deg:
            raise CalibrationError(f"the poses that agree turned too little about the tip: spread {sp:.1f} deg, "
                                   f"need {min_spread_deg:g} deg")
    x, A, b = _lsq(p[inl], R[inl])
    t, c = x[:3], x[3:]
    r_all = _residuals(p, R, t, c)
    ssr = float(np.sum((A @ x - b) ** 2))
    dof = max(A.shape[0] - 6, 1)
    cov = np.linalg.inv(A.T @ A) * (ssr / dof)
    rms = float(np.sqrt(np.mean(r_all[inl] ** 2)))
    if rms * 1e3 > max_rms_mm:
        raise CalibrationError(f"the tip did not stay in one place: RMS residual {rms * 1e3:.1f} mm > {max_rms_mm:g} mm "
                               "(hold the tip in the divot while pivoting)")
    return PivotResult(t, c, rms, r_all, inl, sp, mx, cov[:3, :3], method, tip_field, body, extra)


__all__ = ["PivotResult", "pivot_calibration", "spread", "MIN_SPREAD_DEG", "MIN_POSES", "METHODS"]
