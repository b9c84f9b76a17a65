"""Can a camera frame tell two marker bodies apart? (refusal of look-alike marker models)

The cameras report unlabelled blobs, so a body is recognised by its marker
geometry alone (stereo, triangulation, model correspondence:
:func:`fusion.optical.label_points`). Two bodies ``A`` and ``B`` cannot be told
apart by a frame when the markers of one, *all of them*, can be laid onto
markers of the other by a rigid motion with a residual the measurement noise
explains: a frame that shows ``A`` whole then fits ``B`` (whole, or ``B`` with
some markers hidden) as well as ``A``, and no prediction can be trusted to break
the tie on entry or after a loss.

Definitions (all pure numpy):

- **Residual** ``rho(A -> B)``: the smallest RMS distance (m) of the best proper
  rigid alignment (Kabsch with ``det = +1``: a mirror image is *not* alike, the
  two cameras see chirality) of all ``n_A`` markers of ``A`` onto ``n_A`` distinct
  markers of ``B`` (``n_A <= n_B``), over every injective correspondence. The
  correspondences are enumerated depth-first and pruned by the inter-marker
  distances: if the RMS is below ``delta`` every point is within ``sqrt(n) delta``
  of its match, so every distance within ``2 sqrt(n) delta`` (no false prune).
- **Noise** ``sigma_3d``: the RMS per-coordinate standard deviation of a
  triangulated marker at the working point, ``sqrt(trace(sigma_px^2 (J^T J)^-1) / 3)``,
  ``J`` the stacked pixel Jacobians (:func:`fusion.camera.project_with_jacobian`)
  of every camera at ``(0, 0, working_distance_m)`` in ``C`` (1 m on the reference
  camera's axis: the thesis's volume is 0.6-1.3 m, its experiments 0.93 m), with
  ``sigma_px = 0.5`` px (0.3 px Gaussian noise plus whole-pixel rounding is 0.42 px).
  On the thesis rig: 0.37 and 0.26 mm laterally, 1.37 mm in depth, ``sigma_3d`` = 0.83 mm.
  With one camera only the lateral terms (``J^T J`` restricted to them).
- **Alike**: ``rho < ALIKE_SIGMAS * sigma_3d`` (5 sigma: 4.2 mm on the thesis rig, about the
  4 mm model-fit gate of :func:`fusion.optical.label_points`).
  A correct match of ``k >= 3`` points has a residual sum of squares of about
  ``sigma^2 chi^2(3k - 6)``, whose 99.9 % quantile is an RMS of at most 2.4 sigma
  (``k = 3``); a mismatch 5 sigma away stays above that gate in more than 99 % of
  frames even after its own noise. Below it a frame cannot decide.

Not refused, but reported by :func:`subset_separation` (``oitrack rig check``
can print it): *partial* coincidences, e.g. one triangle of ``A`` congruent to a
triangle of ``B``. They matter only when the rest of the body is hidden, which a
multi-body tracker resolves with each body's prediction; the thesis tool itself
has a near-symmetric triangle (``fusion.optical.label_points``). The example
navigation rig keeps every triangle of every body more than ``ALIKE_SIGMAS * sigma_3d``
from every triangle of every other body (tested).

Lazy imports (deliberate): :mod:`fusion.camera` (fusion imports rig: a package cycle).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

ALIKE_SIGMAS = 5.0
SIGMA_PX = 0.5
WORKING_DISTANCE_M = 1.0


@dataclass(frozen=True)
class Separation:
    """How far body ``a``'s full marker set is from the nearest fit onto body ``b``'s markers."""

    a: str
    b: str
    rms_m: float  # best alignment residual (inf when n_a > n_b or nothing fits within the prune)
    threshold_m: float
    a_markers: tuple[int, ...] = ()  # the correspondence of the best fit: a's markers ...
    b_markers: tuple[int, ...] = ()  # ... onto these of b

    @property
    def alike(self) -> bool:
        return self.rms_m < self.threshold_m


def kabsch_rms(A: np.ndarray, B: np.ndarray) -> float:
    """RMS residual (m) of the best proper rigid alignment ``R A + t ~ B`` (rows are points)."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    a = A - A.mean(axis=0)
    b = B - B.mean(axis=0)
    U, S, Vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    R = Vt.T @ D @ U.T
    r = a @ R.T - b
    return float(np.sqrt(np.mean(np.sum(r * r, axis=1))))


def _pairwise(P: np.ndarray) -> np.ndarray:
    d = P[:, None, :] - P[None, :, :]
    return np.sqrt(np.sum(d * d, axis=2))


def full_set_residual(A: np.ndarray, B: np.ndarray, tol_m: float, limit: int = 20000
                      ) -> tuple[float, tuple[int, ...]]:
    """``(rho, b_idx)``: the best alignment of ALL points of ``A`` onto distinct points of ``B``
    among the correspondences whose distances agree within ``tol_m`` (inf if none)."""
    A = np.asarray(A, dtype=float).reshape(-1, 3)
    B = np.asarray(B, dtype=float).reshape(-1, 3)
    na, nb = len(A), len(B)
    if na > nb or na < 3:
        return float("inf"), ()
    Da, Db = _pairwise(A), _pairwise(B)
    best = [float("inf"), ()]
    assign: list[int] = []
    count = [0]

    def rec(j: int, used: int) -> None:
        if count[0] >= limit:
            return
        if j == na:
            count[0] += 1
            rms = kabsch_rms(A, B[assign])
            if rms < best[0]:
                best[0], best[1] = rms, tuple(assign)
            return
        for p in range(nb):
            if used >> p & 1:
                continue
            if all(abs(Db[p, q] - Da[j, jj]) <= tol_m for jj, q in enumerate(assign)):
                assign.append(p)
                rec(j + 1, used | (1 << p))
                assign.pop()

    rec(0, 0)
    return best[0], best[1]


def triangulation_sigma_m(cameras, sigma_px: float = SIGMA_PX, working_distance_m: float = WORKING_DISTANCE_M
                          ) -> float:
    """RMS per-coordinate std (m) of a triangulated point at ``(0, 0, d)`` in ``C`` (module docstring)."""
    from fusion.camera import project_with_jacobian

    X = np.array([[0.0, 0.0, float(working_distance_m)]])
    H = np.zeros((3, 3))
    for cam in cameras:
        _, J, z = project_with_jacobian(cam, X)
        if z[0] > 0:
            H += J[0].T @ J[0]
    w, V = np.linalg.eigh(H)
    if w[-1] <= 0:
        raise ValueError("no camera sees the working point")
    keep = w > 1e-9 * w[-1]  # one camera: depth is unobserved; the lateral terms only
    var = (sigma_px ** 2) / w[keep]
    return float(np.sqrt(np.mean(var)))


def separation(name_a: str, markers_a: np.ndarray, name_b: str, markers_b: np.ndarray, threshold_m: float
               ) -> Separation:
    """:class:`Separation` of the smaller body's full set onto the other (names in that order)."""
    A = np.asarray(markers_a, dtype=float).reshape(-1, 3)
    B = np.asarray(markers_b, dtype=float).reshape(-1, 3)
    if len(A) > len(B):
        name_a, A, name_b, B = name_b, B, name_a, A
    # the prune only saves time: small bodies are searched whole, so the residual reported is real
    tol = 2.0 * np.sqrt(len(A)) * threshold_m if len(B) > 6 else np.inf
    rms, idx = full_set_residual(A, B, tol)
    return Separation(name_a, name_b, rms, threshold_m, tuple(range(len(A))) if idx else (), idx)


def alike_threshold_m(cameras, sigma_px: float = SIGMA_PX, working_distance_m: float = WORKING_DISTANCE_M) -> float:
    """``ALIKE_SIGMAS * sigma_3d`` for these cameras (module docstring)."""
    return ALIKE_SIGMAS * triangulation_sigma_m(cameras, sigma_px, working_distance_m)


def body_separations(bodies, cameras, **kw) -> list[Separation]:
    """:class:`Separation` of every pair of bodies (``rig.model.Body``), in body order."""
    thr = alike_threshold_m(cameras, **kw)
    return [separation(a.name, a.markers_X_m, b.name, b.markers_X_m, thr)
            for a, b in itertools.combinations(bodies, 2)]


def subset_separation(markers_a: np.ndarray, markers_b: np.ndarray, k: int = 3) -> float:
    """Smallest alignment residual (m) of any ``k`` markers of ``a`` onto any ``k`` of ``b``
    (partial coincidences, see the module docstring)."""
    A = np.asarray(markers_a, dtype=float).reshape(-1, 3)
    B = np.asarray(markers_b, dtype=float).reshape(-1, 3)
    best = float("inf")
    for ia in itertools.combinations(range(len(A)), k):
        for ib in itertools.permutations(range(len(B)), k):
            best = min(best, kabsch_rms(A[list(ia)], B[list(ib)]))
    return best


__all__ = ["ALIKE_SIGMAS", "SIGMA_PX", "WORKING_DISTANCE_M", "Separation", "kabsch_rms", "full_set_residual",
           "triangulation_sigma_m", "separation", "alike_threshold_m", "body_separations", "subset_separation"]
