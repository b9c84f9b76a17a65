"""Purely optical tracking of one Sensor Unit: stereo, labelling, absolute orientation (thesis 3.1.2).

Pipeline for one exposure (the camera frames with one ``t_s``):

1. stereo matching of the unlabelled blobs of the two cameras that see the
   most (:func:`fusion.stereo.pair_hypotheses`: every maximum matching within
   the epipolar gate, since markers on one epipolar line are ambiguous);
2. triangulation of each hypothesis (:func:`fusion.stereo.triangulate`);
3. model correspondence (:func:`label_points`): the labelling of the 3D
   points by the marker model ``markers_M_m``, searched over assignments
   pruned by pairwise-distance consistency, robust to missing markers and
   spurious points, scored by the absolute-orientation RMS;
4. absolute orientation (thesis 3.1.2.2; ``method`` = ``"umeyama"`` |
   ``"horn"`` | ``"walker"``) gives the *marker* frame ``C m = R_MC m_M + t_MC``,
   converted to the body (IMU) pose through the marker-body transform
   ``m_B = R_MB m_M + d_B`` (thesis 5.4.4)::

       R_BC = R_MC R_MB^T,     p_C = t_MC - R_BC d_B

5. re-association of the blobs of *every* camera with the markers projected
   at that pose (fixed pixel gate), which also picks up markers that only one
   camera sees, and (``refine=True``, the default) a joint Gauss-Newton
   refinement of the body pose on the reprojection error of all labelled
   blobs (:func:`refine_pose`). Triangulate-then-align weights all 3D
   coordinates equally although depth is ~5x less precise than the lateral
   coordinates on this rig; the joint refinement is the maximum-likelihood
   pose under isotropic pixel noise (the thesis stops at step 4);
6. the 6x6 pose covariance ``[dp_C, dtheta_C]`` (left perturbation
   ``R = Exp(dtheta) R_hat``, ``fusion.types``) is the inverse Gauss-Newton
   normal matrix ``(J^T J)^-1 sigma_px^2`` of the pixel residuals
   ``r = uv - pi_i(p_C + R_BC m_B)``, with
   ``d r / d[dp, dtheta] = -J_uv_XC [I, -[R_BC m_B]x]``.

Pure numpy/scipy/OpenCV, no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fusion import absolute_orientation as ao
from fusion import association, so3, stereo
from fusion import camera as cam_model
from fusion.types import CameraObservation, Estimate, TrackStatus
from rig.model import Camera, Rig, SensorUnit


# ----------------------------------------------------------------------------------------------
# model correspondence


@dataclass(frozen=True)
class Labelling:
    """Which 3D point is which marker, and the marker-frame pose that fits them."""

    ok: bool
    reason: str
    point_idx: np.ndarray  # (k,) into the points
    marker_idx: np.ndarray  # (k,) into the model
    R: np.ndarray | None  # model -> C: points ~ R model + t
    t: np.ndarray | None
    rms_m: float  # absolute-orientation RMS of the chosen labelling (nan if none)
    second_rms_m: float = float("nan")  # best other labelling with as many markers (ambiguity margin)
    n_candidates: int = 0

    @property
    def n_markers(self) -> int:
        return int(len(self.marker_idx))


def _pairwise(P: np.ndarray) -> np.ndarray:
    d = P[:, None, :] - P[None, :, :]
    return np.sqrt(np.sum(d * d, axis=2))


def candidate_labellings(points: np.ndarray, model: np.ndarray, *, dist_tol_m: float = 0.01,
                         max_missing: int = 1, limit: int = 5000) -> list[tuple[int, ...]]:
    """Assignments ``a[j]`` = point index of marker ``j`` (``-1`` = missing) consistent in distances.

    Depth-first over the markers; a point is tried for marker ``j`` only if
    its distances to the points already assigned match the model's within
    ``dist_tol_m``. Labellings have at least ``max(3, n - max_missing)`` markers.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    M = np.asarray(model, dtype=float).reshape(-1, 3)
    k, n = len(P), len(M)
    Dp, Dm = _pairwise(P), _pairwise(M)
    min_count = max(3, n - max(0, int(max_missing)))
    out: list[tuple[int, ...]] = []
    a = [-1] * n

    def rec(j: int, used: int, missing: int) -> None:
        if len(out) >= limit:
            return
        if j == n:
            if n - missing >= min_count:
                out.append(tuple(a))
            return
        for p in range(k):
            if used >> p & 1:
                continue
            good = True
            for jj in range(j):
                q = a[jj]
                if q >= 0 and abs(Dp[p, q] - Dm[j, jj]) > dist_tol_m:
                    good = False
                    break
            if good:
                a[j] = p
                rec(j + 1, used | (1 << p), missing)
                a[j] = -1
        if n - (missing + 1) >= min_count:
            rec(j + 1, used, missing + 1)

    rec(0, 0, 0)
    return out


def label_points(points: np.ndarray, model: np.ndarray, *, dist_tol_m: float = 0.01, max_missing: int = 1,
                 rms_max_m: float = 0.004, method: str = "umeyama",
                 ambiguity_margin_m: float = 0.0005, symmetry_margin_m: float = 0.0025,
                 prior_R: np.ndarray | None = None, prior_max_angle_rad: float = 0.35) -> Labelling:
    """Label unlabelled 3D points ``(k, 3)`` (in ``C``) by the marker ``model (n, 3)``.

    Among the distance-consistent labellings (:func:`candidate_labellings`),
    those whose absolute-orientation RMS is at most ``rms_max_m`` are ranked
    by the number of markers, then by RMS; the best is returned. It is
    rejected (``ok=False``, reason says why) when no labelling fits, or when
    another labelling with as many markers fits within ``ambiguity_margin_m``
    of it, or when the model itself nearly fits the other labelling of the
    same points (self-fit RMS below ``symmetry_margin_m``: then the measured
    RMS tells them apart only by the luck of the noise; guessing would flip
    the tool). With a
    ``prior_R`` (the model-to-C rotation expected, e.g. from the previous
    frame) such a tie is resolved when exactly one of the tied labellings is
    within ``prior_max_angle_rad`` of it and the others beyond twice that.
    On the thesis tool the tie happens when marker 2 (index 1) is hidden:
    markers 1, 3, 4 form a nearly isosceles triangle (154.5 and 153.0 mm; the
    swapped labelling fits the model to 1.0 mm RMS, about the triangulation
    noise at 1 m). The next closest self-fit of the thesis model is 5.6 mm.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    M = np.asarray(model, dtype=float).reshape(-1, 3)
    fail = dict(point_idx=np.zeros(0, int), marker_idx=np.zeros(0, int), R=None, t=None)
    if len(M) < 3:
        raise ValueError("the marker model needs at least 3 markers")
    if len(P) < 3:
        return Labelling(False, f"only {len(P)} 3D points (need 3)", rms_m=float("nan"), **fail)
    cands = candidate_labellings(P, M, dist_tol_m=dist_tol_m, max_missing=max_missing)
    scored = []
    for a in cands:
        j = np.array([jj for jj in range(len(M)) if a[jj] >= 0])
        p = np.array([a[jj] for jj in j])
        try:
            R, t = ao.solve(method, M[j], P[p])
        except ValueError:
            continue
        scored.append((len(j), ao.rms_residual(R, t, M[j], P[p]), p, j, R, t))
    if not scored:
        return Labelling(False, f"no labelling of {len(P)} points is consistent with the model distances "
                         f"(tolerance {dist_tol_m * 1e3:.1f} mm)", rms_m=float("nan"), **fail)
    fits = [s for s in scored if s[1] <= rms_max_m]
    if not fits:
        best = min(scored, key=lambda s: s[1])
        return Labelling(False, f"best labelling residual {best[1] * 1e3:.2f} mm > {rms_max_m * 1e3:.2f} mm",
                         rms_m=best[1], n_candidates=len(scored), **fail)
    fits.sort(key=lambda s: (-s[0], s[1]))
    nb, rms, p, j, R, t = fits[0]
    others = [s for s in scored if s[0] == nb and not (np.array_equal(s[2], p) and np.array_equal(s[3], j))]
    second = min(s[1] for s in others) if others else float("nan")
    ties = [s for s in others if s[1] - rms < ambiguity_margin_m
            or _self_fit_rms(M, p, j, s[2], s[3], method) < symmetry_margin_m]
    if ties:
        ties = [fits[0]] + ties
        if prior_R is not None:
            ang = [float(np.linalg.norm(so3.log(s[4] @ np.asarray(prior_R).T))) for s in ties]
            k = int(np.argmin(ang))
            if ang[k] <= prior_max_angle_rad and all(a > 2.0 * prior_max_angle_rad for i, a in enumerate(ang) if i != k):
                _, rms_k, p, j, R, t = ties[k]
                return Labelling(True, "", p, j, R, t, rms_k, min(s[1] for i, s in enumerate(ties) if i != k),
                                 len(scored))
        return Labelling(False, f"ambiguous labelling: two labellings fit ({rms * 1e3:.2f} and "
                         f"{second * 1e3:.2f} mm)", rms_m=rms, second_rms_m=second,
                         n_candidates=len(scored), **fail)
    return Labelling(True, "", p, j, R, t, rms, second, len(scored))


def _self_fit_rms(M: np.ndarray, p1: np.ndarray, j1: np.ndarray, p2: np.ndarray, j2: np.ndarray,
                  method: str) -> float:
    """RMS of the model fitted to itself under two labellings of the points they share
    (inf when they share fewer than 3 points or label them alike)."""
    m1 = dict(zip(p1.tolist(), j1.tolist()))
    m2 = dict(zip(p2.tolist(), j2.tolist()))
    common = [q for q in m1 if q in m2]
    if len(common) < 3 or all(m1[q] == m2[q] for q in common):
        return float("inf")  # not a relabelling of the same points
    A = M[[m1[q] for q in common]]
    B = M[[m2[q] for q in common]]
    try:
        R, t = ao.solve(method, A, B)
    except ValueError:
        return float("inf")
    return ao.rms_residual(R, t, A, B)


# ----------------------------------------------------------------------------------------------
# pose from labelled blobs


def marker_to_body(unit: SensorUnit, R_MC: np.ndarray, t_MC: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Marker-frame pose ``C m = R_MC m_M + t_MC`` -> body pose ``(p_C, R_BC)`` (thesis 5.4.4)."""
    R_BC = R_MC @ unit.R_MB.T
    return t_MC - R_BC @ unit.d_B_m, R_BC


def reprojection_jacobian(cam: Camera, markers_B: np.ndarray, p_C: np.ndarray, R_BC: np.ndarray):
    """``(uv (k, 2), J (k, 2, 6), depth (k,))``: ``J = d uv / d[dp_C, dtheta_C]`` (left perturbation)."""
    m_C = markers_B @ R_BC.T  # R_BC m_B
    uv, Jx, z = cam_model.project_with_jacobian(cam, m_C + p_C)
    k = len(m_C)
    G = np.zeros((k, 3, 6))
    G[:, :, :3] = np.eye(3)
    # d (Exp(dth) R m) / d dth = -[R m]x
    x, y, zc = m_C[:, 0], m_C[:, 1], m_C[:, 2]
    G[:, 0, 4], G[:, 0, 5] = zc, -y
    G[:, 1, 3], G[:, 1, 5] = -zc, x
    G[:, 2, 3], G[:, 2, 4] = y, -x
    return uv, Jx @ G, z


@dataclass(frozen=True)
class PoseFit:
    p_C: np.ndarray
    R_BC: np.ndarray
    H: np.ndarray  # (6, 6) sum J^T J (px^-2 units removed: multiply the inverse by sigma^2)
    rms_px: float
    n_obs: int  # labelled blobs used


def refine_pose(cams: Sequence[Camera], uv: Sequence[np.ndarray], marker_idx: Sequence[np.ndarray],
                markers_B: np.ndarray, p_C: np.ndarray, R_BC: np.ndarray, steps: int = 3) -> PoseFit:
    """Gauss-Newton on the reprojection error of labelled blobs in all cameras.

    ``uv[i]`` ``(k_i, 2)`` are blobs of ``cams[i]`` labelled ``marker_idx[i]``.
    Update ``p <- p + dp``, ``R <- Exp(dtheta) R`` (left, C frame).
    Returns the pose after ``steps`` steps with the normal matrix at it.
    """
    p = np.asarray(p_C, dtype=float).copy()
    R = np.asarray(R_BC, dtype=float).copy()
    for it in range(max(0, int(steps)) + 1):
        H = np.zeros((6, 6))
        g = np.zeros(6)
        sq = 0.0
        n_obs = 0
        for cam, u, j in zip(cams, uv, marker_idx):
            if len(j) == 0:
                continue
            uh, J, _ = reprojection_jacobian(cam, markers_B[j], p, R)
            r = np.asarray(u, float) - uh
            H += np.einsum("kai,kaj->ij", J, J)
            g += np.einsum("kai,ka->i", J, r)
            sq += float(np.sum(r * r))
            n_obs += len(j)
        if it == steps or n_obs < 3:
            break
        try:
            d = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            break
        p = p + d[:3]
        R = so3.exp(d[3:]) @ R
    rms = float(np.sqrt(sq / max(n_obs, 1)))
    return PoseFit(p, R, H, rms, n_obs)


# ----------------------------------------------------------------------------------------------
# the tracker


@dataclass(frozen=True)
class OpticalPose:
    """Body pose from one exposure, or the reason why there is none."""

    ok: bool
    reason: str
    t_s: float
    p_C: np.ndarray | None = None
    q_BC: np.ndarray | None = None  # wxyz
    P_pose: np.ndarray | None = None  # (6, 6) [dp_C, dtheta_C]
    residual_px: float = float("nan")  # RMS over labelled blobs of |uv - projection| (2D norm, px)
    n_markers: int = 0  # distinct markers labelled in at least one camera
    n_blobs: int = 0  # labelled blobs used in the pose
    labels: tuple = ()  # per camera index: (blob_idx (k,), marker_idx (k,))
    model_rms_m: float = float("nan")  # absolute-orientation RMS of the triangulated markers
    extra: dict = field(default_factory=dict)

    @property
    def R_BC(self) -> np.ndarray | None:
        return None if self.q_BC is None else so3.quat_to_rot(self.q_BC)


def group_exposures(observations: Sequence[CameraObservation], tol_s: float = 0.002) -> list[list[CameraObservation]]:
    """Group camera observations into exposures: sorted by ``t_s``, frames within ``tol_s`` together."""
    obs = sorted(observations, key=lambda o: (o.t_s, o.camera))
    groups: list[list[CameraObservation]] = []
    for o in obs:
        if groups and abs(o.t_s - groups[-1][0].t_s) <= tol_s and all(g.camera != o.camera for g in groups[-1]):
            groups[-1].append(o)
        else:
            groups.append([o])
    return groups


class OpticalTracker:
    """Frame-by-frame optical pose of one Sensor Unit (no filtering, no memory but a velocity difference).

    ``sigma_px`` is the blob noise used for the covariance (0.3 px noise plus
    rounding to whole pixels is about 0.42 px; 0.5 px by default).
    With ``use_prior`` the last good pose (at most ``prior_max_age_s`` old)
    only breaks labelling ties of a near-symmetric marker subset
    (:func:`label_points`); every pose is otherwise computed from its own
    exposure alone. :meth:`reset` forgets it.
    """

    def __init__(self, rig: Rig, unit_index: int = 0, *, method: str = "umeyama", refine: bool = True,
                 refine_steps: int = 3, sigma_px: float = 0.5, epipolar_gate_px: float = 4.0,
                 reproj_gate_px: float = 6.0, dist_tol_m: float = 0.01, model_rms_max_m: float = 0.004,
                 max_residual_px: float = 3.0, max_missing: int = 1, max_hypotheses: int = 32,
                 use_prior: bool = True, prior_max_age_s: float = 0.1):
        if method not in ao.METHODS:
            raise ValueError(f"unknown absolute-orientation method {method!r}; choose one of {sorted(ao.METHODS)}")
        if len(rig.cameras) < 2:
            raise ValueError("the optical tracker needs at least two cameras")
        self.rig = rig
        self.unit = rig.sensor_units[unit_index]
        self.markers_B = self.unit.markers_B_m
        self.method = method
        self.refine = refine
        self.refine_steps = refine_steps
        self.sigma_px = float(sigma_px)
        self.epipolar_gate_px = epipolar_gate_px
        self.reproj_gate_px = reproj_gate_px
        self.dist_tol_m = dist_tol_m
        self.model_rms_max_m = model_rms_max_m
        self.max_residual_px = max_residual_px
        self.max_missing = min(max_missing, self.unit.n_markers - 3)
        self.max_hypotheses = max_hypotheses
        self.use_prior = use_prior
        self.prior_max_age_s = prior_max_age_s
        self._last: OpticalPose | None = None

    # -- one exposure ----------------------------------------------------------------------
    def process(self, observations: Sequence[CameraObservation]) -> OpticalPose:
        """Body pose from the frames of one exposure (one per camera; missing cameras see nothing)."""
        cams = self.rig.cameras
        m = len(cams)
        if not observations:
            return OpticalPose(False, "no camera frames", float("nan"))
        t_s = float(np.median([o.t_s for o in observations]))
        uvs = [np.zeros((0, 2)) for _ in range(m)]
        for o in observations:
            if not 0 <= o.camera < m:
                return OpticalPose(False, f"camera index {o.camera} not in the rig ({m} cameras)", t_s)
            uvs[o.camera] = np.asarray(o.uv_px, dtype=float).reshape(-1, 2)
        counts = [len(u) for u in uvs]
        # the pair of cameras that sees the most (reference first on ties)
        pairs = [(min(counts[a], counts[b]), -a, -b, a, b) for a in range(m) for b in range(a + 1, m)]
        _, _, _, a, b = max(pairs)
        if min(counts[a], counts[b]) < 3:
            return OpticalPose(False, f"fewer than 3 blobs in two cameras (blobs per camera: {counts})", t_s,
                               extra={"blobs": counts})
        hyps = stereo.pair_hypotheses(cams[a], cams[b], uvs[a], uvs[b], gate_px=self.epipolar_gate_px,
                                      max_hypotheses=self.max_hypotheses)
        best: tuple | None = None
        reasons: list[str] = []  # failure of each hypothesis, best (lowest epipolar cost) first
        M = self.unit.markers_M_m
        prior = self._prior(t_s)
        prior_R_MC = None if prior is None else prior.R_BC @ self.unit.R_MB
        for h in hyps:
            if len(h) < 3:
                reasons.append(f"only {len(h)} stereo pairs within the epipolar gate ({self.epipolar_gate_px} px)")
                continue
            tri = stereo.triangulate([cams[a], cams[b]], [uvs[a][h.idx_a], uvs[b][h.idx_b]], refine_steps=2)
            good = tri.in_front & (tri.rms_px <= self.epipolar_gate_px)
            if np.count_nonzero(good) < 3:
                reasons.append("fewer than 3 triangulated points in front of both cameras")
                continue
            gi = np.nonzero(good)[0]
            lab = label_points(tri.X_C[gi], M, dist_tol_m=self.dist_tol_m, max_missing=self.max_missing,
                               rms_max_m=self.model_rms_max_m, method=self.method, prior_R=prior_R_MC)
            if not lab.ok:
                reasons.append(lab.reason)
                continue
            # score in pixels (the 3D RMS weights the poorly known depth like the lateral axes: a
            # spurious blob near a marker on its epipolar line can fit the model better in 3D)
            p0, R0 = marker_to_body(self.unit, lab.R, lab.t)
            ia = h.idx_a[gi[lab.point_idx]]
            ib = h.idx_b[gi[lab.point_idx]]
            fit = refine_pose([cams[a], cams[b]], [uvs[a][ia], uvs[b][ib]], [lab.marker_idx, lab.marker_idx],
                              self.markers_B, p0, R0, steps=2)
            key = (-lab.n_markers, fit.rms_px)
            if best is None or key < best[0]:
                best = (key, lab, fit)
        if best is None:
            reason = reasons[0] if reasons else "no stereo pairs within the epipolar gate"
            return OpticalPose(False, reason, t_s, extra={"blobs": counts, "hypotheses": len(hyps)})
        _, lab, fit0 = best
        if self.refine:
            p_C, R_BC = fit0.p_C, fit0.R_BC
        else:
            p_C, R_BC = marker_to_body(self.unit, lab.R, lab.t)
        # re-associate every camera's blobs with the projected markers
        labels, uv_l, mk_l = self._associate_all(uvs, p_C, R_BC)
        if self.refine:
            fit = refine_pose(cams, uv_l, mk_l, self.markers_B, p_C, R_BC, steps=self.refine_steps)
            p_C, R_BC = fit.p_C, fit.R_BC
            # blobs may come in or drop out of the gate at the refined pose: once more, then the final fit
            labels, uv_l, mk_l = self._associate_all(uvs, p_C, R_BC)
            fit = refine_pose(cams, uv_l, mk_l, self.markers_B, p_C, R_BC, steps=1)
            p_C, R_BC = fit.p_C, fit.R_BC
        else:
            fit = refine_pose(cams, uv_l, mk_l, self.markers_B, p_C, R_BC, steps=0)
        n_markers = len(set(np.concatenate([mk for mk in mk_l]).tolist())) if mk_l else 0
        extra = {"blobs": counts, "hypotheses": len(hyps), "pair": (a, b), "method": self.method,
                 "refined": self.refine}
        common = dict(residual_px=fit.rms_px, n_markers=n_markers, n_blobs=fit.n_obs, labels=tuple(labels),
                      model_rms_m=lab.rms_m, extra=extra)
        if fit.n_obs < 3 or n_markers < 3:
            return OpticalPose(False, f"only {n_markers} markers labelled", t_s, **common)
        try:
            P = np.linalg.inv(fit.H) * self.sigma_px ** 2
        except np.linalg.LinAlgError:
            return OpticalPose(False, "singular pose normal matrix (degenerate marker view)", t_s, **common)
        P = 0.5 * (P + P.T)
        q = so3.rot_to_quat(R_BC)
        if not fit.rms_px <= self.max_residual_px:
            return OpticalPose(False, f"reprojection residual {fit.rms_px:.2f} px > {self.max_residual_px} px",
                               t_s, p_C, q, P, **common)
        res = OpticalPose(True, "", t_s, p_C, q, P, **common)
        self._last = res
        return res

    def _prior(self, t_s: float) -> OpticalPose | None:
        """The last good pose if recent enough to resolve a labelling tie (``use_prior``)."""
        last = self._last
        if not self.use_prior or last is None or not np.isfinite(t_s):
            return None
        return last if 0.0 < t_s - last.t_s <= self.prior_max_age_s else None

    def reset(self) -> None:
        """Forget the previous pose (no prior for the next exposure)."""
        self._last = None

    def _associate_all(self, uvs, p_C, R_BC):
        labels, uv_l, mk_l = [], [], []
        for cam, u in zip(self.rig.cameras, uvs):
            if len(u) == 0:
                bi = mj = np.zeros(0, int)
            else:
                uh, z = self._predict(cam, p_C, R_BC)
                bi, mj, _, _ = association.associate_px(u, uh, gate_px=self.reproj_gate_px, valid=z > 0)
            labels.append((bi, mj))
            uv_l.append(u[bi])
            mk_l.append(mj)
        return labels, uv_l, mk_l

    def _predict(self, cam: Camera, p_C: np.ndarray, R_BC: np.ndarray):
        X = self.markers_B @ R_BC.T + p_C
        z = cam_model.to_camera(cam, X)[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = cam_model.project(cam, X)
        return uv, z

    # -- streams -----------------------------------------------------------------------------
    def process_stream(self, observations: Sequence[CameraObservation], tol_s: float = 0.002) -> list[OpticalPose]:
        """:meth:`process` on every exposure of a stream of observations (in time order)."""
        return [self.process(g) for g in group_exposures(observations, tol_s)]

    def to_estimate(self, pose: OpticalPose, previous: OpticalPose | None = None,
                    max_gap_s: float = 0.1) -> Estimate:
        """An :class:`fusion.types.Estimate` of an optical pose (velocity by a finite difference with
        ``previous`` when it is at most ``max_gap_s`` older; biases zero: optics cannot see them)."""
        if not pose.ok:
            nan3 = np.full(3, np.nan)
            return Estimate(pose.t_s, nan3, np.full(4, np.nan), nan3, np.zeros(3), np.zeros(3),
                            np.full((6, 6), np.nan), TrackStatus.LOST, extra={"reason": pose.reason})
        v = np.zeros(3)
        if previous is not None and previous.ok and 0.0 < pose.t_s - previous.t_s <= max_gap_s:
            v = (pose.p_C - previous.p_C) / (pose.t_s - previous.t_s)
        return Estimate(pose.t_s, pose.p_C, pose.q_BC, v, np.zeros(3), np.zeros(3), pose.P_pose,
                        TrackStatus.TRACKING, markers_used=tuple(len(l[1]) for l in pose.labels),
                        extra={"residual_px": pose.residual_px})
