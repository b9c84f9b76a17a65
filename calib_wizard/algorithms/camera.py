"""Camera intrinsics from views of a planar LED target (Zhang 2000 via OpenCV; thesis 3.3.1, 5.4.1.1).

Pipeline (the wizard drives it):

1. :func:`average_still_views` -- segments a blob stream into periods where the
   target is held still and averages each into one view (less pixel noise and
   rounding than a single frame).
2. :func:`label_view` -- matches a view's unlabelled blobs to the target's
   markers (rule below) and gives a pose with the initial ``K0``.
3. :class:`ViewSelector` -- refuses views that add nothing (nearly the same
   pose as one already taken) with a reason, and reports coverage (image grid,
   tilt histogram) for the wizard.
4. :func:`calibrate_intrinsics` -- ``cv2.calibrateCameraExtended`` with
   ``CALIB_USE_INTRINSIC_GUESS`` from ``K0`` (the rig's), distortion per flags;
   RMS reprojection error and the standard deviations of ``fx, fy, cx, cy``.

Target frame ``T`` (``rig.model.Target``): markers at ``z = 0``. Which side the
LEDs face is not in the target file, and conventions differ (OpenCV's
chessboard: ``z_T`` points away from the camera, "-z"; our simulator: ``z_T``
towards the cameras, "+z"). ``facing`` says which: ``"-z"``, ``"+z"`` or
``"either"`` (default for a single view). A physical LED target is always
seen from the side its LEDs face, so :func:`calibrate_intrinsics` labels all
views with ``"either"``, takes the side most views agree on (at least
``facing_quorum`` of them) and relabels every view with that side.

Labelling rule (4 markers: a homography maps ANY labelling onto any 4 blobs,
so the label must come from what a homography does not fix):

a. cyclic order: a convex target quadrilateral in front of a camera projects
   to a convex quadrilateral with the same cyclic order of its corners
   (perspective maps preserve convexity away from the vanishing line); a
   non-convex blob quadrilateral is refused (a blob is a reflection or
   noise). This leaves 8 of 24 labellings (4 rotations x 2 directions).
b. orientation sign: when ``z_T`` points away from the camera the signed area
   of the image quadrilateral (u, v) has the sign of the target's (x, y); when
   it points towards the camera the sign flips. A known ``facing`` leaves the
   4 cyclic shifts of one direction; ``"either"`` keeps all 8.
c. plausible focal length: the homography of a labelling, with ``K0``'s
   principal point and aspect, fixes ``f`` by the two orthonormality
   constraints of Zhang's method; a labelling whose ``f`` comes out imaginary
   or outside ``f_range * f0`` is rejected (only applied when the view is
   tilted enough for ``f`` to be determined: the perspective terms must be
   20 % of the affine ones; a single noisy 4-point view then still gives ``f``
   within about 0.75-1.3 ``f0``, whereas wrong labellings land outside
   0.4-2.5 or have no real solution).
d. rigid pose: for each remaining labelling the planar PnP (IPPE, both of
   its solutions) with ``K0`` must put every marker in front of the camera
   (on the ``facing`` side); the labelling with the smallest
   reprojection RMS wins if that RMS is below ``max_rms_px`` and the runner-up
   is at least ``ambiguity_ratio`` times worse. For the asymmetric built-in
   target the wrong cyclic shifts miss by tens of pixels.

Other targets (not 4 markers, or not convex) fall back to d. over all
permutations (up to 6 markers).

Lazy imports (deliberate, start time): OpenCV, scipy and allantools are imported by the function
that uses them (the console imports the wizards without calibrating).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from calib_wizard.algorithms._common import CalibrationError, clean, as_array, listify
from rig.model import Target


# ----------------------------------------------------------------------------------------------
# labelling


@dataclass(frozen=True)
class LabelledView:
    """A view's blobs in target-marker order and the target pose with ``K0``: ``x_cam = R x_T + t``."""

    points_px: np.ndarray  # (n, 2), row j = marker j of the target
    rvec: np.ndarray  # (3,)
    tvec_m: np.ndarray  # (3,)
    rms_px: float  # rigid-pose reprojection RMS with K0
    runner_up_rms_px: float  # best wrong labelling (inf when none was valid)
    tilt_deg: float  # angle between the target normal and the line of sight
    facing: str = "-z"  # side of the target seen: "-z" (z_T away from the camera) or "+z"

    @property
    def R(self) -> np.ndarray:
        import cv2

        return cv2.Rodrigues(self.rvec)[0]


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _convex_order(xy: np.ndarray) -> np.ndarray | None:
    """Indices of the points in cyclic order with positive signed area, or None if not convex."""
    c = xy.mean(axis=0)
    order = np.argsort(np.arctan2(xy[:, 1] - c[1], xy[:, 0] - c[0]))
    p = xy[order]
    e = np.roll(p, -1, axis=0) - p  # edges
    f = np.roll(e, -1, axis=0)
    cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    if not (all(cz > 0 for cz in cross) or all(cz < 0 for cz in cross)):
        return None
    if _signed_area(p) < 0:
        order = order[::-1]
    return order


def _candidates(uv: np.ndarray, txy: np.ndarray, facing: str) -> list[np.ndarray]:
    """Labellings ``perm`` (``perm[j]`` = blob of marker ``j``) allowed by rules a and b."""
    n = len(txy)
    t_order = _convex_order(txy) if n == 4 else None
    if t_order is None:
        if n > 6:
            raise CalibrationError(f"cannot label a view of a {n}-marker target without a prior")
        return [np.array(p) for p in itertools.permutations(range(n))]
    i_order = _convex_order(uv)
    if i_order is None:
        raise CalibrationError("the blobs do not form a convex quadrilateral (a reflection or a spurious blob?)")
    out = []
    for direction in {"-z": [1], "+z": [-1], "either": [1, -1]}[facing]:
        io = i_order if direction == 1 else i_order[::-1]
        for s in range(4):
            perm = np.empty(4, dtype=int)
            perm[t_order] = np.roll(io, -s)
            out.append(perm)
    return out


def _focal_from_homography(txy: np.ndarray, uv_und: np.ndarray, K0: np.ndarray) -> float | None:
    """Focal length (px, along x) that makes this labelling's homography a rigid view (Zhang's two
    constraints, principal point and aspect from ``K0``); None when the view is too frontal to say,
    NaN when no real focal length fits."""
    import cv2

    H, _ = cv2.findHomography(txy, uv_und, 0)
    if H is None:
        return float("nan")
    fx0, fy0, cx, cy = K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2]
    Hn = np.diag([1.0, fx0 / fy0, 1.0]) @ np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]]) @ H
    h1, h2 = Hn[:, 0], Hn[:, 1]
    a = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    b = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    scale = h1[0] ** 2 + h1[1] ** 2 + h2[0] ** 2 + h2[1] ** 2
    if np.linalg.norm(b) * fx0 * fx0 < 0.2 * scale:
        return None  # perspective too weak: f not determined by this view
    f2 = -float(a @ b) / float(b @ b)
    return float(np.sqrt(f2)) if f2 > 0 else float("nan")


def label_view(
    blobs_px: np.ndarray,
    target: Target,
    K0: np.ndarray,
    dist0: np.ndarray | None = None,
    *,
    facing: str = "either",
    max_rms_px: float = 4.0,
    ambiguity_ratio: float = 3.0,
    f_range: tuple[float, float] = (0.4, 2.5),
) -> LabelledView:
    """Label one view's unlabelled blobs ``(n, 2)`` (module docstring, rules a-d)."""
    import cv2

    uv = as_array(blobs_px, (2,), "blobs_px")
    if facing not in ("-z", "+z", "either"):
        raise CalibrationError(f"facing must be '-z', '+z' or 'either', got {facing!r}")
    obj = np.asarray(target.markers_T_m, dtype=float)
    n = len(obj)
    if len(uv) != n:
        raise CalibrationError(f"the view has {len(uv)} blobs but the target has {n} markers")
    K0 = np.asarray(K0, dtype=float)
    dist0 = np.zeros(5) if dist0 is None else np.asarray(dist0, dtype=float)
    uv_und = cv2.undistortPoints(uv.reshape(-1, 1, 2), K0, dist0, P=K0).reshape(-1, 2)
    txy = obj[:, :2]
    scored: list[tuple] = []
    for perm in _candidates(uv, txy, facing):
        if n == 4:
            f = _focal_from_homography(txy, uv_und[perm], K0)
            if f is not None and not (f_range[0] * K0[0, 0] <= f <= f_range[1] * K0[0, 0]):
                continue  # rule c
        img = uv[perm]
        flag = cv2.SOLVEPNP_IPPE if n >= 4 else cv2.SOLVEPNP_SQPNP
        ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K0, dist0, flags=flag)
        best = None
        for rv, tv in zip(rvecs if ok else [], tvecs if ok else []):
            R = cv2.Rodrigues(rv)[0]
            t = tv.reshape(3)
            X = obj @ R.T + t
            if np.any(X[:, 2] <= 0):
                continue
            away = float(R[:, 2] @ X.mean(axis=0)) > 0
            if (facing == "-z" and not away) or (facing == "+z" and away):
                continue
            proj, _ = cv2.projectPoints(obj, rv, tv, K0, dist0)
            rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
            if best is None or rms < best[0]:
                best = (rms, perm, rv.reshape(3), t, "-z" if away else "+z")
        if best is not None:
            scored.append(best)
    if not scored:
        raise CalibrationError("no labelling of the blobs gives a physically valid pose (check K0, the target, "
                               f"or the side it faces: facing={facing!r})")
    scored.sort(key=lambda s: s[0])
    rms, perm, rv, tv, side = scored[0]
    runner = scored[1][0] if len(scored) > 1 else float("inf")
    if rms > max_rms_px:
        raise CalibrationError(f"the best labelling reprojects with {rms:.1f} px RMS > {max_rms_px:g} px "
                               "(K0 far off, strong distortion, or not this target)")
    if runner < ambiguity_ratio * max(rms, 0.3):
        raise CalibrationError(f"ambiguous labelling: two labellings fit ({rms:.2f} px and {runner:.2f} px); "
                               "tilt the target more or move it")
    R = cv2.Rodrigues(rv)[0]
    centre = R @ obj.mean(axis=0) + tv
    cos_tilt = abs(float(R[:, 2] @ centre)) / float(np.linalg.norm(centre))
    return LabelledView(points_px=uv[perm], rvec=rv, tvec_m=tv, rms_px=rms, runner_up_rms_px=runner,
                        tilt_deg=float(np.degrees(np.arccos(min(1.0, cos_tilt)))), facing=side)


# ----------------------------------------------------------------------------------------------
# still periods


@dataclass(frozen=True)
class StillView:
    """One still period of a blob stream, averaged (points in the order of the period's first frame)."""

    points_px: np.ndarray  # (n, 2)
    t_start_s: float
    t_end_s: float
    n_frames: int
    jitter_px: float  # RMS distance of the frames' blobs from their mean


def average_still_views(
    t_s: Sequence[float],
    blobs_per_frame: Sequence[np.ndarray],
    *,
    n_markers: int = 4,
    still_px: float = 2.5,
    min_still_s: float = 0.5,
    max_gap_s: float = 0.1,
) -> list[StillView]:
    """Segment frames where the same ``n_markers`` blobs stay within ``still_px`` of their running mean
    for at least ``min_still_s`` (frames with another blob count or a time gap end a period)."""
    from scipy.optimize import linear_sum_assignment

    t = np.asarray(t_s, dtype=float)
    if len(t) != len(blobs_per_frame):
        raise CalibrationError(f"{len(t)} times but {len(blobs_per_frame)} frames")
    views: list[StillView] = []
    seg: list[np.ndarray] = []
    seg_t: list[float] = []

    def close():
        if seg and seg_t[-1] - seg_t[0] >= min_still_s:
            P = np.array(seg)
            m = P.mean(axis=0)
            jit = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=2))))
            views.append(StillView(m, seg_t[0], seg_t[-1], len(seg), jit))
        seg.clear()
        seg_t.clear()

    for ti, b in zip(t, blobs_per_frame):
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        if len(b) != n_markers:
            close()
            continue
        if seg:
            mean = np.mean(seg, axis=0)
            D = np.linalg.norm(mean[:, None, :] - b[None, :, :], axis=2)
            r, c = linear_sum_assignment(D)
            b = b[c]
            if ti - seg_t[-1] > max_gap_s or D[r, c].max() > still_px:
                close()
        seg.append(b)
        seg_t.append(float(ti))
    close()
    return views


# ----------------------------------------------------------------------------------------------
# view selection and coverage


@dataclass(frozen=True)
class ViewDecision:
    accepted: bool
    reason: str
    view: LabelledView | None = None


@dataclass(frozen=True)
class Coverage:
    """For the wizard: where the blobs fell and how the target was tilted."""

    grid_counts: np.ndarray  # (rows, cols) blobs per image cell
    fraction_cells_covered: float
    tilt_bins_deg: np.ndarray  # (k+1,) bin edges
    tilt_hist: np.ndarray  # (k,) views per tilt bin
    n_views: int

    def to_dict(self) -> dict:
        return {"grid_counts": self.grid_counts.tolist(), "fraction_cells_covered": self.fraction_cells_covered,
                "tilt_bins_deg": self.tilt_bins_deg.tolist(), "tilt_hist": self.tilt_hist.tolist(),
                "n_views": self.n_views}


def _rot_angle_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


class ViewSelector:
    """Accepts views that add information; refuses the others with a reason.

    A view is a near duplicate of an accepted one when its target orientation
    differs by less than ``min_rotation_deg`` AND its blobs moved less than
    ``min_shift_px`` on average.
    """

    def __init__(self, target: Target, image_size: tuple[int, int], K0: np.ndarray,
                 dist0: np.ndarray | None = None, *, min_rotation_deg: float = 5.0, min_shift_px: float = 40.0,
                 grid: tuple[int, int] = (3, 4), tilt_bins_deg: Sequence[float] = (0, 10, 20, 30, 40, 50, 60, 90),
                 **label_kw):
        self.target = target
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.K0 = np.asarray(K0, dtype=float)
        self.dist0 = None if dist0 is None else np.asarray(dist0, dtype=float)
        self.min_rotation_deg = min_rotation_deg
        self.min_shift_px = min_shift_px
        self.grid = grid
        self.tilt_bins_deg = np.asarray(tilt_bins_deg, dtype=float)
        self.label_kw = label_kw
        self._views: list[LabelledView] = []

    @property
    def views(self) -> list[LabelledView]:
        return list(self._views)

    def consider(self, blobs_px: np.ndarray) -> ViewDecision:
        try:
            v = label_view(blobs_px, self.target, self.K0, self.dist0, **self.label_kw)
        except CalibrationError as e:
            return ViewDecision(False, f"cannot label the view: {e.reason}")
        R = v.R
        for j, w in enumerate(self._views):
            rot = _rot_angle_deg(R, w.R)
            shift = float(np.mean(np.linalg.norm(v.points_px - w.points_px, axis=1)))
            if rot < self.min_rotation_deg and shift < self.min_shift_px:
                return ViewDecision(False, f"nearly the same pose as view {j} (rotation {rot:.1f} deg, shift "
                                           f"{shift:.0f} px): move or tilt the target", v)
        self._views.append(v)
        return ViewDecision(True, "accepted", v)

    def coverage(self) -> Coverage:
        rows, cols = self.grid
        counts = np.zeros((rows, cols), dtype=int)
        w, h = self.image_size
        for v in self._views:
            for u, vv in v.points_px:
                c = int(np.clip(u / w * cols, 0, cols - 1))
                r = int(np.clip(vv / h * rows, 0, rows - 1))
                counts[r, c] += 1
        tilts = np.array([v.tilt_deg for v in self._views])
        hist, _ = np.histogram(tilts, bins=self.tilt_bins_deg)
        return Coverage(counts, float(np.mean(counts > 0)), self.tilt_bins_deg, hist, len(self._views))


# ----------------------------------------------------------------------------------------------
# calibration


@dataclass(frozen=True)
class CameraFlags:
    """Which intrinsics OpenCV may change (distortion ``[k1, k2, p1, p2, k3]``)."""

    fix_k3: bool = True
    fix_tangential: bool = False
    no_distortion: bool = False
    fix_aspect_ratio: bool = False
    fix_principal_point: bool = False

    def cv(self) -> int:
        import cv2

        f = cv2.CALIB_USE_INTRINSIC_GUESS
        if self.no_distortion:
            f |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
        if self.fix_k3:
            f |= cv2.CALIB_FIX_K3
        if self.fix_tangential:
            f |= cv2.CALIB_ZERO_TANGENT_DIST
        if self.fix_aspect_ratio:
            f |= cv2.CALIB_FIX_ASPECT_RATIO
        if self.fix_principal_point:
            f |= cv2.CALIB_FIX_PRINCIPAL_POINT
        return f


@dataclass(frozen=True)
class IntrinsicsCalibration:
    camera_index: int
    K: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,)
    image_size: tuple[int, int]
    rms_px: float
    std_fx_px: float
    std_fy_px: float
    std_cx_px: float
    std_cy_px: float
    std_dist: np.ndarray  # (5,)
    n_views: int
    n_points: int
    per_view_rms_px: np.ndarray
    rvecs: np.ndarray  # (n_views, 3) target poses
    tvecs_m: np.ndarray  # (n_views, 3)
    rejected: tuple[tuple[int, str], ...] = field(default=())

    def to_fields(self) -> dict:
        i = self.camera_index
        return {f"cameras[{i}].K": listify(self.K), f"cameras[{i}].dist": listify(self.dist)}

    def quality(self) -> dict:
        return clean({
            "rms_px": self.rms_px,
            "std_fx_px": self.std_fx_px, "std_fy_px": self.std_fy_px,
            "std_cx_px": self.std_cx_px, "std_cy_px": self.std_cy_px,
            "std_dist": listify(self.std_dist),
            "max_view_rms_px": float(self.per_view_rms_px.max()),
            "n_views": self.n_views, "n_points": self.n_points, "n_rejected": len(self.rejected),
            "rejected": [f"view {j}: {r}" for j, r in self.rejected],
        })


def _points_of(v) -> np.ndarray:
    return np.asarray(v.points_px if hasattr(v, "points_px") else v, dtype=float)


def default_K0(image_size: tuple[int, int]) -> np.ndarray:
    """A generic first guess: principal point at the centre, focal length = image width."""
    w, h = image_size
    return np.array([[float(w), 0.0, (w - 1) / 2.0], [0.0, float(w), (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def label_views(views: Sequence, target: Target, K0: np.ndarray, dist0: np.ndarray | None, labelled: bool,
                facing: str = "either", facing_quorum: float = 0.8,
                ) -> tuple[list[tuple[int, np.ndarray, LabelledView | None]], list[tuple[int, str]]]:
    """Label every view; returns ``([(index, points in target order, labelled view)], [(index, reason)])``.

    With ``facing="either"`` the side most views are seen from (a quorum of
    ``facing_quorum``) is taken for all of them and every view is relabelled
    with it; without a quorum all views are refused.
    """
    def run(side, which=None):
        ok, rejected = [], []
        for j, v in enumerate(views):
            if which is not None and j not in which:
                continue
            pts = _points_of(v)
            if labelled:
                ok.append((j, pts, None))
                continue
            try:
                lv = label_view(pts, target, K0, dist0, facing=side)
                ok.append((j, lv.points_px, lv))
            except CalibrationError as e:
                rejected.append((j, e.reason))
        return ok, rejected

    ok, rejected = run(facing)
    if labelled or facing != "either" or not ok:
        return ok, rejected
    sides = [lv.facing for _, _, lv in ok]
    top = max(set(sides), key=sides.count)
    if sides.count(top) < facing_quorum * len(sides):
        return [], [(j, "views disagree on which side of the target faces the camera") for j in range(len(views))]
    # views labelled on the majority side keep their label (the restricted search would find the
    # same); the others are labelled again on that side
    keep = [x for x in ok if x[2].facing == top]
    again_ok, again_rej = run(top, {j for j, _, lv in ok if lv.facing != top} | {j for j, _ in rejected})
    return sorted(keep + again_ok, key=lambda x: x[0]), again_rej


def calibrate_intrinsics(
    views: Sequence,
    target: Target,
    image_size: tuple[int, int],
    K0: np.ndarray | None = None,
    flags: CameraFlags = CameraFlags(),
    *,
    dist0: np.ndarray | None = None,
    camera_index: int = 0,
    labelled: bool = False,
    min_views: int = 15,
    min_tilted_views: int = 3,
    tilted_deg: float = 15.0,
    facing: str = "either",
) -> IntrinsicsCalibration:
    """Intrinsics of one camera from views (``(n, 2)`` blob arrays or :class:`StillView`).

    ``image_size`` is ``(width, height)``. Views are labelled with ``K0`` (the
    rig's; a generic guess when None) unless ``labelled``. Refuses fewer than
    ``min_views`` usable views and views that are all nearly frontal (the focal
    length is then unobservable, Zhang 2000): at least ``min_tilted_views``
    must be tilted by ``tilted_deg`` or more. ``facing``: the side of the target
    the LEDs are on (module docstring); ``"either"`` finds it by a vote.
    """
    import cv2

    size = (int(image_size[0]), int(image_size[1]))
    K0 = default_K0(size) if K0 is None else np.asarray(K0, dtype=float).copy()
    d0 = np.zeros(5) if (dist0 is None or flags.no_distortion) else np.asarray(dist0, dtype=float).copy()
    ok, rejected = label_views(views, target, K0, d0, labelled, facing)
    if len(ok) < min_views:
        why = "; ".join(f"view {j}: {r}" for j, r in rejected[:3])
        raise CalibrationError(f"too few usable views: {len(ok)} of {len(views)}, need at least {min_views}"
                               + (f" ({why})" if why else ""))
    obj = np.asarray(target.markers_T_m, dtype=np.float32)
    if not labelled:
        n_tilted = sum(1 for _, _, lv in ok if lv.tilt_deg >= tilted_deg)
        if n_tilted < min_tilted_views:
            raise CalibrationError(
                f"views too similar: only {n_tilted} views tilted by {tilted_deg:g} deg or more (need "
                f"{min_tilted_views}); frontal views cannot separate the focal length from the distance")
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)

    def pts(ok_views):
        return ([obj.reshape(-1, 1, 3) for _ in ok_views],
                [p.astype(np.float32).reshape(-1, 1, 2) for _, p, _ in ok_views])

    _, K, dist, _, _ = cv2.calibrateCamera(*pts(ok), size, K0.copy(), d0.reshape(1, 5).copy(), flags=flags.cv(),
                                           criteria=crit)
    if rejected and not labelled:
        # second pass: views refused with K0 (e.g. unknown distortion) labelled with the first estimate
        first = [j for j, _ in rejected]
        side = ok[0][2].facing if ok[0][2] is not None else facing
        more, still = label_views([views[j] for j in first], target, K, np.asarray(dist).reshape(-1)[:5], False,
                                  side)
        rejected = [(first[j], r) for j, r in still]
        if more:
            ok = ok + [(first[j], p, lv) for j, p, lv in more]
    # final fit with the uncertainties (the extended call is the expensive one: once)
    rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = cv2.calibrateCameraExtended(
        *pts(ok), size, np.asarray(K, dtype=float), np.asarray(dist, dtype=float).reshape(1, -1)[:, :5].copy(),
        flags=flags.cv(), criteria=crit)
    std_in = np.asarray(std_in).reshape(-1)
    dist = np.asarray(dist).reshape(-1)[:5]
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError("the camera calibration diverged (views inconsistent with one camera)")
    return IntrinsicsCalibration(
        camera_index=camera_index, K=np.asarray(K, dtype=float), dist=dist, image_size=size, rms_px=float(rms),
        std_fx_px=float(std_in[0]), std_fy_px=float(std_in[1]), std_cx_px=float(std_in[2]),
        std_cy_px=float(std_in[3]), std_dist=std_in[4:9].astype(float), n_views=len(ok),
        n_points=len(ok) * len(obj), per_view_rms_px=np.asarray(per_view, dtype=float).reshape(-1),
        rvecs=np.array([np.asarray(r).reshape(3) for r in rvecs]),
        tvecs_m=np.array([np.asarray(t).reshape(3) for t in tvecs]), rejected=tuple(rejected),
    )
