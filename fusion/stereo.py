"""Epipolar stereo matching and triangulation of unlabelled blobs (thesis 3.1.2.1, 5.1.5.4).

Geometry. Camera ``i`` maps reference-frame points by ``x_Ci = R_Ci_C x_C + t_Ci_C``;
between two cameras ``a`` and ``b``::

    x_Cb = R_ba x_Ca + t_ba,   R_ba = R_Cb_C R_Ca_C^-1,   t_ba = t_Cb_C - R_ba t_Ca_C

The fundamental matrix (thesis 5.1.5.4, H&Z p. 244, generalised from
``[R | t]`` of the left camera w.r.t. the right one to any pair)::

    F_ba = [K_b t_ba]x K_b R_ba K_a^-1,     x~_b^T F_ba x~_a = 0

holds for *ideal* (undistorted) pixels ``x~ = K [x_n, 1]`` where ``x_n`` are
the undistorted normalised coordinates (:func:`fusion.camera.normalized`).
Distortion is handled by undistorting first, which the thesis (no distortion
model) did not need. ``F`` is scaled to unit Frobenius norm.

Matching (thesis 5.1.5.4 matches by the epipolar constraint only). The cost
of a pair is the symmetric epipolar distance in (ideal) pixels: the mean of
the distance of ``x_b`` to the epipolar line ``F x_a`` and of ``x_a`` to
``F^T x_b``. Pairs beyond the gate, or whose triangulated point is not in
front of both cameras, are forbidden; among the rest the optimal assignment
(``linear_sum_assignment``, scipy's algorithm in :mod:`fusion.assignment`, on a cost matrix augmented with
"unmatched" entries at the gate) gives :func:`match_pair`. Markers that lie
on one epipolar plane (on the thesis tool, markers 1-2 and 3-4 share a row of
the marker model, so a tool held level puts them on one epipolar line of the
horizontal stereo rig) cannot be told apart by epipolar geometry at all: the
thesis does not address it. :func:`pair_hypotheses` therefore enumerates all
maximum-cardinality matchings of the gated graph, and the caller (the optical
tracker) keeps the one that fits the marker model.

Triangulation (thesis 3.1.2.1): linear (DLT) by ``cv2.triangulatePoints`` on
ideal pixels of the first two views of each point, then ``refine_steps``
Gauss-Newton steps minimising the reprojection error through the full
(distorted) camera model in every view (the thesis's "optimal" method in
spirit; with a correct model it can only help). The covariance of a point
from isotropic pixel noise ``sigma`` is the inverse Gauss-Newton normal
matrix ``(sum_i J_i^T J_i / sigma^2)^-1`` with ``J_i = d uv_i / d X_C``.

Pure numpy/OpenCV, no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fusion import camera as cam_model
from fusion.assignment import linear_sum_assignment
from fusion import so3
from rig.model import Camera

_BIG = 1e9


def ideal_pixels(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Undistorted pixel coordinates ``K [x_n, 1]`` ``(n, 2)`` of measured pixels ``uv`` (n, 2)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if not cam.has_distortion or len(uv) == 0:
        return uv.copy()
    xy = cam_model.normalized(cam, uv)
    K = cam.K
    return np.c_[K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]]


def relative_pose(cam_a: Camera, cam_b: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(R_ba, t_ba)`` with ``x_Cb = R_ba x_Ca + t_ba``."""
    R_ba = cam_b.R_Ci_C @ np.linalg.inv(cam_a.R_Ci_C)
    t_ba = cam_b.t_Ci_C_m - R_ba @ cam_a.t_Ci_C_m
    return R_ba, t_ba


def fundamental_matrix(cam_b: Camera, cam_a: Camera) -> np.ndarray:
    """``F_ba`` (3, 3), unit Frobenius norm, with ``x~_b^T F_ba x~_a = 0`` for ideal pixels.

    ``F = [K_b t_ba]x K_b R_ba K_a^-1`` (thesis 5.1.5.4 with ``a`` = right/reference
    and ``b`` = left camera). ``fundamental_matrix(rig.cameras[i], rig.cameras[0])``
    is the thesis's matrix for camera ``i``.
    """
    R_ba, t_ba = relative_pose(cam_a, cam_b)
    if np.linalg.norm(t_ba) < 1e-9:
        raise ValueError("the two cameras share their optical centre: no epipolar geometry")
    F = so3.skew(cam_b.K @ t_ba) @ cam_b.K @ R_ba @ np.linalg.inv(cam_a.K)
    return F / np.linalg.norm(F)


def epipolar_distances(F_ba: np.ndarray, x_b: np.ndarray, x_a: np.ndarray) -> np.ndarray:
    """Symmetric epipolar distance (px) ``D[j, k]`` between ideal pixels ``x_b[j]`` and ``x_a[k]``.

    ``D = (|x_b^T F x_a| / |(F x_a)_12| + |x_b^T F x_a| / |(F^T x_b)_12|) / 2``:
    the mean of the two point-to-epipolar-line distances.
    """
    x_b = np.asarray(x_b, dtype=float).reshape(-1, 2)
    x_a = np.asarray(x_a, dtype=float).reshape(-1, 2)
    hb = np.c_[x_b, np.ones(len(x_b))]
    ha = np.c_[x_a, np.ones(len(x_a))]
    lb = ha @ F_ba.T  # (na, 3) lines in image b: F x_a
    la = hb @ F_ba  # (nb, 3) lines in image a: F^T x_b
    e = np.abs(hb @ lb.T)  # (nb, na): x_b^T F x_a
    nb = np.hypot(lb[:, 0], lb[:, 1])[None, :]
    na = np.hypot(la[:, 0], la[:, 1])[:, None]
    return 0.5 * (e / np.maximum(nb, 1e-300) + e / np.maximum(na, 1e-300))


@dataclass(frozen=True)
class PairMatch:
    """Matched blob indices of cameras ``a`` and ``b`` and their epipolar distances (px)."""

    idx_a: np.ndarray  # (k,) int
    idx_b: np.ndarray  # (k,) int
    dist_px: np.ndarray  # (k,)

    @property
    def cost(self) -> float:
        return float(np.sum(self.dist_px))

    def __len__(self) -> int:
        return int(len(self.idx_a))


def _pair_cost(cam_a: Camera, cam_b: Camera, uv_a: np.ndarray, uv_b: np.ndarray, gate_px: float,
               min_depth_m: float) -> np.ndarray:
    """``(na, nb)`` epipolar distances; ``inf`` where gated out or not in front of both cameras."""
    xa = ideal_pixels(cam_a, uv_a)
    xb = ideal_pixels(cam_b, uv_b)
    D = epipolar_distances(fundamental_matrix(cam_b, cam_a), xb, xa).T  # (na, nb)
    D[~(D <= gate_px)] = np.inf
    ia, ib = np.nonzero(np.isfinite(D))
    if len(ia):
        X = _dlt_pair(cam_a, cam_b, xa[ia], xb[ib])
        za = cam_model.to_camera(cam_a, X)[:, 2]
        zb = cam_model.to_camera(cam_b, X)[:, 2]
        bad = ~((za > min_depth_m) & (zb > min_depth_m))
        D[ia[bad], ib[bad]] = np.inf
    return D


def match_pair(cam_a: Camera, cam_b: Camera, uv_a: np.ndarray, uv_b: np.ndarray, *,
               gate_px: float = 4.0, min_depth_m: float = 0.05) -> PairMatch:
    """Optimal epipolar matching of unlabelled blobs ``uv_a`` (na, 2) and ``uv_b`` (nb, 2).

    Minimises the summed symmetric epipolar distance with every blob free to
    stay unmatched at the cost of the gate (so a pair is taken only when it
    is within the gate; missing and spurious blobs are left out).
    """
    uv_a = np.asarray(uv_a, dtype=float).reshape(-1, 2)
    uv_b = np.asarray(uv_b, dtype=float).reshape(-1, 2)
    na, nb = len(uv_a), len(uv_b)
    empty = PairMatch(np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    if na == 0 or nb == 0:
        return empty
    D = _pair_cost(cam_a, cam_b, uv_a, uv_b, gate_px, min_depth_m)
    C = np.full((na + nb, nb + na), _BIG)
    C[:na, :nb] = np.where(np.isfinite(D), D, _BIG)
    C[np.arange(na), nb + np.arange(na)] = gate_px  # a unmatched
    C[na + np.arange(nb), np.arange(nb)] = gate_px  # b unmatched
    C[na:, nb:] = 0.0
    r, c = linear_sum_assignment(C)
    keep = (r < na) & (c < nb)
    r, c = r[keep], c[keep]
    keep = np.isfinite(D[r, c])
    r, c = r[keep], c[keep]
    return PairMatch(r.astype(int), c.astype(int), D[r, c])


def pair_hypotheses(cam_a: Camera, cam_b: Camera, uv_a: np.ndarray, uv_b: np.ndarray, *,
                    gate_px: float = 4.0, min_depth_m: float = 0.05,
                    max_hypotheses: int = 64) -> list[PairMatch]:
    """All maximum-cardinality matchings within the gate, best (lowest summed distance) first.

    The first is usually :func:`match_pair`'s answer (which may leave out a
    costly pair that a maximum matching keeps). Used when blobs share an
    epipolar line, where only a 3D model can decide. The depth-first search
    stops after ``4 max_hypotheses`` matchings or 20000 nodes (never reached
    with a few markers and blobs), and at most ``max_hypotheses`` are returned.
    """
    uv_a = np.asarray(uv_a, dtype=float).reshape(-1, 2)
    uv_b = np.asarray(uv_b, dtype=float).reshape(-1, 2)
    na, nb = len(uv_a), len(uv_b)
    if na == 0 or nb == 0:
        return [PairMatch(np.zeros(0, int), np.zeros(0, int), np.zeros(0))]
    D = _pair_cost(cam_a, cam_b, uv_a, uv_b, gate_px, min_depth_m)
    cands = [np.nonzero(np.isfinite(D[i]))[0] for i in range(na)]
    # upper bound on the cardinality still reachable from row i on
    reach = np.cumsum([len(c) > 0 for c in cands][::-1])[::-1].tolist() + [0]
    # the maximum cardinality of the gated graph (an assignment on 0/1 costs)
    G = np.zeros((max(na, nb), max(na, nb)))  # square (zero rows or columns change no optimum)
    G[:na, :nb] = np.where(np.isfinite(D), -1.0, 0.0)
    r, c = linear_sum_assignment(G)
    kmax = int(-G[r, c].sum())
    found: list[tuple[list[int], list[int]]] = []
    budget = [20000]

    def rec(i: int, used: set[int], ra: list[int], rb: list[int]) -> None:
        if budget[0] <= 0 or len(found) >= 4 * max_hypotheses:
            return
        budget[0] -= 1
        if len(ra) + reach[i] < kmax:
            return
        if i == na:
            found.append((ra.copy(), rb.copy()))
            return
        for j in cands[i]:
            if j not in used:
                used.add(int(j))
                ra.append(i)
                rb.append(int(j))
                rec(i + 1, used, ra, rb)
                ra.pop()
                rb.pop()
                used.discard(int(j))
        rec(i + 1, used, ra, rb)

    rec(0, set(), [], [])
    out = []
    seen = set()
    for ra, rb in found:
        if len(ra) != kmax:
            continue
        key = (tuple(ra), tuple(rb))
        if key in seen:
            continue
        seen.add(key)
        ia = np.array(ra, dtype=int)
        ib = np.array(rb, dtype=int)
        out.append(PairMatch(ia, ib, D[ia, ib] if len(ia) else np.zeros(0)))
    out.sort(key=lambda m: m.cost)
    return out[:max_hypotheses] if out else [PairMatch(np.zeros(0, int), np.zeros(0, int), np.zeros(0))]


def _dlt_pair(cam_a: Camera, cam_b: Camera, xa_ideal: np.ndarray, xb_ideal: np.ndarray) -> np.ndarray:
    """Linear triangulation (``cv2.triangulatePoints``) of ideal pixels -> ``(n, 3)`` in ``C``."""
    import cv2  # lazy: start time (commands that never triangulate do not load OpenCV)

    if len(xa_ideal) == 0:
        return np.zeros((0, 3))
    Xh = cv2.triangulatePoints(cam_model.projection_matrix(cam_a), cam_model.projection_matrix(cam_b),
                               np.ascontiguousarray(xa_ideal.T, dtype=float),
                               np.ascontiguousarray(xb_ideal.T, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (Xh[:3] / Xh[3]).T


@dataclass(frozen=True)
class Triangulation:
    """Triangulated points in ``C`` with per-point quality."""

    X_C: np.ndarray  # (n, 3) metres
    cov_C: np.ndarray | None  # (n, 3, 3) m^2 from pixel noise sigma (None when sigma not given)
    rms_px: np.ndarray  # (n,) reprojection RMS over the views used
    n_views: np.ndarray  # (n,) int
    in_front: np.ndarray  # (n,) bool: positive depth (> min_depth) in every view used


def triangulate(cams: Sequence[Camera], uv_views: Sequence[np.ndarray], *, sigma_px: float | None = None,
                refine_steps: int = 2, min_depth_m: float = 0.05) -> Triangulation:
    """Triangulate ``n`` points seen in several cameras.

    ``uv_views[i]`` is ``(n, 2)`` pixels of the ``n`` points in ``cams[i]``
    (row ``k`` of every view is the same point), ``NaN`` where camera ``i``
    does not see point ``k``; each point needs at least two views.
    ``refine_steps`` Gauss-Newton steps on the reprojection error follow the
    linear solution; ``sigma_px`` gives the covariance.
    """
    if len(cams) != len(uv_views) or len(cams) < 2:
        raise ValueError("triangulate needs one uv array per camera and at least 2 cameras")
    U = np.stack([np.asarray(u, dtype=float).reshape(-1, 2) for u in uv_views])  # (m, n, 2)
    m, n = U.shape[0], U.shape[1]
    seen = np.all(np.isfinite(U), axis=2)  # (m, n)
    nv = seen.sum(axis=0)
    if np.any(nv < 2):
        raise ValueError(f"points {np.nonzero(nv < 2)[0].tolist()} are seen in fewer than 2 cameras")
    X = np.full((n, 3), np.nan)
    ideal = [np.full((n, 2), np.nan) for _ in range(m)]
    for i in range(m):
        if seen[i].any():
            ideal[i][seen[i]] = ideal_pixels(cams[i], U[i, seen[i]])
    # linear: group by the first two views of each point
    order = np.argsort(~seen, axis=0, kind="stable")  # seen cameras first
    first, second = order[0], order[1]
    for a in range(m):
        for b in range(a + 1, m):
            k = np.nonzero((first == a) & (second == b))[0]
            if len(k):
                X[k] = _dlt_pair(cams[a], cams[b], ideal[a][k], ideal[b][k])
    for _ in range(max(0, int(refine_steps))):
        H, g, _ = _normal_equations(cams, U, seen, X)
        ok = np.all(np.isfinite(H), axis=(1, 2)) & (np.abs(np.linalg.det(H)) > 1e-30)
        if ok.any():
            X[ok] = X[ok] + np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
    H, _, (sq, z_ok) = _normal_equations(cams, U, seen, X, min_depth_m)
    rms = np.sqrt(sq / np.maximum(nv, 1))
    cov = None
    if sigma_px is not None:
        cov = np.full((n, 3, 3), np.nan)
        ok = np.all(np.isfinite(H), axis=(1, 2)) & (np.abs(np.linalg.det(H)) > 1e-30)
        cov[ok] = np.linalg.inv(H[ok]) * float(sigma_px) ** 2
    return Triangulation(X, cov, rms, nv.astype(int), z_ok)


def _normal_equations(cams, U, seen, X, min_depth_m: float = 0.0):
    """``H = sum J^T J``, ``g = sum J^T r`` per point, and (sum r^2, depth ok)."""
    n = X.shape[0]
    H = np.zeros((n, 3, 3))
    g = np.zeros((n, 3))
    sq = np.zeros(n)
    z_ok = np.ones(n, dtype=bool)
    for i, cam in enumerate(cams):
        k = np.nonzero(seen[i])[0]
        if len(k) == 0:
            continue
        uv, J, z = cam_model.project_with_jacobian(cam, X[k])
        r = U[i, k] - uv
        H[k] += np.einsum("nai,naj->nij", J, J)
        g[k] += np.einsum("nai,na->ni", J, r)
        sq[k] += np.sum(r * r, axis=1)
        z_ok[k] &= z > min_depth_m
    return H, g, (sq, z_ok)


def match_views(cams: Sequence[Camera], uvs: Sequence[np.ndarray], *, gate_px: float = 4.0,
                min_depth_m: float = 0.05) -> np.ndarray:
    """Tracks over any number of cameras: ``(k, m)`` blob indices (``-1`` = not seen), each seen >= 2 times.

    Anchor cameras in order: the unused blobs of every later camera are matched
    to the unused blobs of the anchor by :func:`match_pair`. A track seen by
    three or more cameras is checked by triangulation: a view whose
    reprojection error exceeds ``2 gate_px`` is dropped from the track.
    """
    m = len(cams)
    if m < 2 or len(uvs) != m:
        raise ValueError("match_views needs >= 2 cameras and one blob array per camera")
    uvs = [np.asarray(u, dtype=float).reshape(-1, 2) for u in uvs]
    used = [np.zeros(len(u), dtype=bool) for u in uvs]
    tracks: list[np.ndarray] = []
    for a in range(m):
        free_a = np.nonzero(~used[a])[0]
        if len(free_a) == 0:
            continue
        rows = {int(i): np.full(m, -1, dtype=int) for i in free_a}
        for b in range(a + 1, m):
            free_b = np.nonzero(~used[b])[0]
            if len(free_b) == 0:
                continue
            pm = match_pair(cams[a], cams[b], uvs[a][free_a], uvs[b][free_b], gate_px=gate_px,
                            min_depth_m=min_depth_m)
            for ia, ib in zip(free_a[pm.idx_a], free_b[pm.idx_b]):
                rows[int(ia)][b] = int(ib)
        for ia, row in rows.items():
            if np.count_nonzero(row >= 0) >= 1:
                row[a] = ia
                tracks.append(row)
                for c in range(m):
                    if row[c] >= 0:
                        used[c][row[c]] = True
    T = np.array(tracks, dtype=int).reshape(-1, m)
    if len(T) and m > 2:
        multi = np.nonzero(np.count_nonzero(T >= 0, axis=1) >= 3)[0]
        if len(multi):
            uv_views = [np.where((T[multi, c] >= 0)[:, None], uvs[c][np.maximum(T[multi, c], 0)]
                                 if len(uvs[c]) else np.nan, np.nan) for c in range(m)]
            tri = triangulate(cams, uv_views, refine_steps=2)
            for c in range(m):
                k = T[multi, c] >= 0
                if not k.any():
                    continue
                uv = cam_model.project(cams[c], tri.X_C[k])
                err = np.linalg.norm(uv - uvs[c][T[multi[k], c]], axis=1)
                bad = multi[k][err > 2.0 * gate_px]
                T[bad, c] = -1
        T = T[np.count_nonzero(T >= 0, axis=1) >= 2]
    return T
