"""Association of one camera's unlabelled blobs with the predicted markers (thesis 5.1.5.4).

Mahalanobis distance between blob ``i`` and the prediction of marker ``j``
(thesis 5.1.5.4, after Jung & Wohn 1997)::

    d2_ij = (y_i - yhat_j)^T S_j^-1 (y_i - yhat_j),    S_j = R + C_j P C_j^T

with ``S_j`` the (2x2) innovation covariance of marker ``j`` (the filter's
``innovation_cov``). Under the filter's model ``d2`` of the right pair is
chi-square with 2 dof, so a pair is *gated* when ``d2 <= chi2_2(gate_prob)``
(13.8 for 99.9 %).

The thesis leaves the assignment itself open; here it is the optimal one
(``linear_sum_assignment``: scipy's algorithm, :mod:`fusion.assignment`) on a cost matrix augmented so that
every blob may stay unassigned at the gate cost and every marker may be
missing at no cost::

              markers (n)        blob dummies (m)
    blobs     d2 (inf out of gate) diag(gate), inf elsewhere
    dummies   diag(0), inf        0

so a pair is taken only when ``d2 < gate`` and the total
``sum d2 + gate * (unassigned blobs)`` is minimal: spurious blobs and
missing markers are handled by the same rule.

Ambiguity (not in the thesis). When two markers' predictions are both in
the gate of one blob (or two blobs in the gate of one marker), the optimum may
be a coin toss, and a wrong association corrupts the filter far more than a
lost measurement. After the assignment, every assigned pair is compared with
its best single alternative (the blob to another gated marker, the marker
to another gated blob, or the swap of two pairs); when the alternative costs
less than ``ambiguity_margin_d2`` more (default 9.21: the alternative is at
least 100 times less likely, ``exp(-9.21 / 2) = 0.01``), the pairs involved
are *refused* (their blobs go to ``rejected_blob_idx``) rather than guessed.
``ambiguity_margin_d2=0`` keeps the optimal assignment whatever the margin.

``associate_px`` does the same with a fixed pixel gate when there is no
covariance (initialisation, the optical tracker): ``S = I`` so ``d2`` is the
squared pixel distance.

Pure numpy/scipy, no I/O. About 15-40 us for 4 blobs x 4 markers on a laptop
core (fast path without ``linear_sum_assignment`` when the gated graph is a
plain matching).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit
from fusion.assignment import linear_sum_assignment
from fusion.chi2 import chi2_isf

_INF = np.inf
_BIG = 1e12
_EMPTY_I = np.zeros(0, dtype=np.intp)
_EMPTY_F = np.zeros(0)
#: ``chi2.ppf(p, 2) = -2 ln(1 - p)`` (2 dof has a closed form).
CHI2_2_999 = float(-2.0 * np.log(1.0 - 0.999))


class Association(NamedTuple):
    """Result of one camera's association (unpacks as a 4-tuple)."""

    blob_idx: np.ndarray  # (k,) indices into the blobs
    marker_idx: np.ndarray  # (k,) indices into the predicted markers
    rejected_blob_idx: np.ndarray  # blobs left out: outside every gate, spurious, or ambiguous
    d2: np.ndarray  # (k,) d2 of the associated pairs (px^2 for associate_px)


def chi2_gate(prob: float = 0.999, dof: int = 2) -> float:
    """Chi-square quantile for gating (closed form for 2 dof)."""
    if not 0.0 < prob < 1.0:
        raise ValueError(f"gate probability must be in (0, 1); got {prob}")
    if dof == 2:
        return float(-2.0 * np.log1p(-prob))
    return chi2_isf(1.0 - prob, dof)


def mahalanobis_d2(uv_blobs: np.ndarray, uv_pred: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``d2[i, j]`` (m, n) for blobs ``(m, 2)``, predictions ``(n, 2)`` and ``S`` ``(n, 2, 2)`` (SPD)."""
    y = np.asarray(uv_blobs, dtype=float).reshape(-1, 2)
    yh = np.asarray(uv_pred, dtype=float).reshape(-1, 2)
    S = np.asarray(S, dtype=float).reshape(-1, 2, 2)
    a = S[:, 0, 0]
    b = S[:, 0, 1]
    c = S[:, 1, 1]
    det = a * c - b * b
    if len(a) and not (det.min() > 0.0 and a.min() > 0.0):
        raise ValueError("innovation covariances must be symmetric positive definite")
    dx = y[:, None, 0] - yh[None, :, 0]
    dy = y[:, None, 1] - yh[None, :, 1]
    return (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det


def assign(d2: np.ndarray, gate_d2: float, *, ambiguity_margin_d2: float = 9.21) -> Association:
    """Optimal gated assignment on a precomputed ``d2`` (m blobs, n markers); see the module doc."""
    d2 = np.asarray(d2, dtype=float)
    m, n = d2.shape
    if m == 0:
        return Association(_EMPTY_I, _EMPTY_I, _EMPTY_I, _EMPTY_F)
    if n == 0:
        return Association(_EMPTY_I, _EMPTY_I, np.arange(m), _EMPTY_F)
    gated = d2 <= gate_d2  # NaN (invalid prediction) is never gated
    nb = gated.sum(axis=1)
    if nb.max() <= 1 and gated.sum(axis=0).max() <= 1:
        # fast path: the gated graph is already a matching, the optimum is unique and unambiguous
        bi, mj = np.nonzero(gated)
        return Association(bi, mj, np.flatnonzero(nb == 0), d2[bi, mj])
    C = np.zeros((m + n, n + m))
    C[:m] = _BIG
    C[:m, :n] = np.where(gated, d2, _BIG)
    C[m:, :n] = _BIG
    ar_m = np.arange(m)
    ar_n = np.arange(n)
    C[ar_m, n + ar_m] = gate_d2
    C[m + ar_n, ar_n] = 0.0
    r, c = linear_sum_assignment(C)
    sel = (r < m) & (c < n)
    bi, mj = r[sel], c[sel]
    ok = gated[bi, mj]
    bi, mj = bi[ok], mj[ok]
    if ambiguity_margin_d2 > 0.0 and len(bi):
        # plain Python on these tiny matrices is faster than numpy calls
        D = d2.tolist()
        G = gated.tolist()
        pairs = list(zip(bi.tolist(), mj.tolist()))
        marker_of = [-1] * m
        blob_of = [-1] * n
        for i, j in pairs:
            marker_of[i] = j
            blob_of[j] = i
        refused = [False] * m

        def cost(i: int, j: int) -> float:  # cost of blob i taking marker j, or of i unassigned
            return D[i][j] if G[i][j] else gate_d2

        for i, j in pairs:
            base = D[i][j]
            Gi = G[i]
            for k in range(n):  # blob i to another gated marker k (swapping with k's blob, if any)
                if k == j or not Gi[k]:
                    continue
                i2 = blob_of[k]
                if i2 < 0:
                    if D[i][k] - base < ambiguity_margin_d2:
                        refused[i] = True
                elif D[i][k] + cost(i2, j) - base - D[i2][k] < ambiguity_margin_d2:
                    refused[i] = refused[i2] = True
            for i2 in range(m):  # marker j to another gated blob i2
                if i2 == i or not G[i2][j]:
                    continue
                k = marker_of[i2]
                delta = D[i2][j] - base if k < 0 else D[i2][j] + cost(i, k) - base - D[i2][k]
                if delta < ambiguity_margin_d2:
                    refused[i] = refused[i2] = True
        keep = [not refused[i] for i in bi.tolist()]
        bi, mj = bi[keep], mj[keep]
    used = np.zeros(m, dtype=bool)
    used[bi] = True
    order = np.argsort(bi)
    bi, mj = bi[order], mj[order]
    return Association(bi, mj, np.nonzero(~used)[0], d2[bi, mj])


@njit(cache=True, nogil=True)
def _d2_matching(y, yh, S, valid, gate_d2):  # pragma: no cover - compiled
    """``d2 (m, n)`` (inf for invalid predictions), whether the gated pairs form a matching (every
    blob and every marker in at most one gate: the common case, decided in one pass), whether every
    ``S`` is SPD, and for a matching its pairs ``(blob_idx, marker_idx, rejected_blob_idx, d2)``."""
    m, n = y.shape[0], yh.shape[0]
    d2 = np.empty((m, n))
    per_marker = np.zeros(n, np.int64)
    per_blob = np.zeros(m, np.int64)
    matching = True
    for j in range(n):
        a, b, c = S[j, 0, 0], S[j, 0, 1], S[j, 1, 1]
        det = a * c - b * b
        if not (det > 0.0 and a > 0.0):
            e = np.zeros(0, np.int64)
            return d2, False, False, e, e, e, np.zeros(0)
        for i in range(m):
            if not valid[j]:
                d2[i, j] = np.inf
                continue
            dx = y[i, 0] - yh[j, 0]
            dy = y[i, 1] - yh[j, 1]
            d2[i, j] = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
            if d2[i, j] <= gate_d2:
                per_marker[j] += 1
                per_blob[i] += 1
                if per_marker[j] > 1 or per_blob[i] > 1:
                    matching = False
    if not matching:
        e = np.zeros(0, np.int64)
        return d2, False, True, e, e, e, np.zeros(0)
    k = 0
    for i in range(m):
        k += per_blob[i]
    bi = np.empty(k, np.int64)
    mj = np.empty(k, np.int64)
    dv = np.empty(k)
    rej = np.empty(m - k, np.int64)
    p = 0
    r = 0
    for i in range(m):  # blob order, as assign() returns them
        if per_blob[i] == 0:
            rej[r] = i
            r += 1
            continue
        for j in range(n):
            if d2[i, j] <= gate_d2:
                bi[p] = i
                mj[p] = j
                dv[p] = d2[i, j]
                p += 1
    return d2, True, True, bi, mj, rej, dv


def associate(uv_blobs: np.ndarray, uv_pred: np.ndarray, S: np.ndarray, *, gate_prob: float = 0.999,
              gate_d2: float | None = None, ambiguity_margin_d2: float = 9.21,
              valid: np.ndarray | None = None) -> Association:
    """Associate blobs ``(m, 2)`` with predicted markers ``uv_pred (n, 2)``, ``S (n, 2, 2)``.

    ``gate_d2`` overrides ``gate_prob`` (chi-square, 2 dof). ``valid`` (n,) bool
    excludes predictions (e.g. behind the camera, or facing away). Returns
    ``(blob_idx, marker_idx, rejected_blob_idx, d2)``.
    """
    g = chi2_gate(gate_prob) if gate_d2 is None else float(gate_d2)
    y = np.asarray(uv_blobs, dtype=float).reshape(-1, 2)
    yh = np.asarray(uv_pred, dtype=float).reshape(-1, 2)
    if len(yh) == 0 or len(y) == 0:
        return assign(np.zeros((len(y), len(yh))), g, ambiguity_margin_d2=ambiguity_margin_d2)
    ok = np.ones(len(yh), dtype=np.bool_) if valid is None else np.asarray(valid, dtype=np.bool_).reshape(-1)
    d2, matching, spd, bi, mj, rej, dv = _d2_matching(y, yh, np.ascontiguousarray(S, dtype=float).reshape(-1, 2, 2),
                                                      ok, g)
    if not spd:
        raise ValueError("innovation covariances must be symmetric positive definite")
    if matching:  # the fast path of assign(), decided and built in the kernel
        return Association(bi, mj, rej, dv)
    return assign(d2, g, ambiguity_margin_d2=ambiguity_margin_d2)


def associate_px(uv_blobs: np.ndarray, uv_pred: np.ndarray, *, gate_px: float = 8.0,
                 ambiguity_margin_px2: float | None = None, valid: np.ndarray | None = None) -> Association:
    """Association with a fixed pixel gate (no covariance): ``d2`` is the squared pixel distance.

    ``ambiguity_margin_px2`` defaults to ``gate_px^2 / 4`` (the alternative must be
    farther by about half the gate).
    """
    y = np.asarray(uv_blobs, dtype=float).reshape(-1, 2)
    yh = np.asarray(uv_pred, dtype=float).reshape(-1, 2)
    margin = gate_px * gate_px / 4.0 if ambiguity_margin_px2 is None else float(ambiguity_margin_px2)
    d2 = np.sum((y[:, None, :] - yh[None, :, :]) ** 2, axis=2) if len(y) and len(yh) else np.zeros((len(y), len(yh)))
    if valid is not None and d2.size:
        d2[:, ~np.asarray(valid, dtype=bool)] = _INF
    return assign(d2, gate_px * gate_px, ambiguity_margin_d2=margin)


def explained_blobs(uv_blobs: np.ndarray, predictions, associations, gate_d2: float) -> np.ndarray:
    """``(m,)`` bool: the blobs some body explains -- assigned to one of its markers, or inside the gate
    of one (refused as ambiguous, or a near miss) -- for the ``predictions`` and ``associations`` of
    :func:`associate_bodies`. What is left may start another body (it steals nothing)."""
    y = np.asarray(uv_blobs, dtype=float).reshape(-1, 2)
    mask = np.zeros(len(y), dtype=bool)
    if not len(y):
        return mask
    for a in associations:
        mask[a.blob_idx] = True
    for uv_pred, S, valid in predictions:
        if len(uv_pred) == 0:
            continue
        d2 = mahalanobis_d2(y, uv_pred, S)
        if valid is not None:
            d2[:, ~np.asarray(valid, dtype=bool)] = np.inf
        mask |= np.any(d2 <= gate_d2, axis=1)
    return mask


def associate_bodies(uv_blobs: np.ndarray, predictions, *, gate_d2: float,
                     ambiguity_margin_d2: float = 9.21) -> list[Association]:
    """Associate one camera frame's blobs with the predicted markers of several bodies at once.

    ``predictions`` is a sequence of ``(uv_pred (n_b, 2), S (n_b, 2, 2), valid (n_b,) or None)``,
    one per body. The markers of all bodies form one assignment problem (each blob goes to at most
    one marker of one body, and an ambiguity between two bodies' markers is refused like one
    within a body); the result is split back: one :class:`Association` per body, ``marker_idx``
    indexing that body's markers. With one body this is :func:`associate`."""
    if len(predictions) == 1:
        uv_pred, S, valid = predictions[0]
        return [associate(uv_blobs, uv_pred, S, gate_d2=gate_d2, ambiguity_margin_d2=ambiguity_margin_d2,
                          valid=valid)]
    sizes = [len(np.asarray(p[0]).reshape(-1, 2)) for p in predictions]
    uv_all = np.concatenate([np.asarray(p[0], dtype=float).reshape(-1, 2) for p in predictions])
    S_all = np.concatenate([np.asarray(p[1], dtype=float).reshape(-1, 2, 2) for p in predictions])
    valid_all = np.concatenate([np.ones(n, dtype=bool) if p[2] is None else np.asarray(p[2], dtype=bool)
                                for n, p in zip(sizes, predictions)])
    a = associate(uv_blobs, uv_all, S_all, gate_d2=gate_d2, ambiguity_margin_d2=ambiguity_margin_d2,
                  valid=valid_all)
    out = []
    start = 0
    for n in sizes:
        sel = (a.marker_idx >= start) & (a.marker_idx < start + n)
        out.append(Association(a.blob_idx[sel], a.marker_idx[sel] - start, a.rejected_blob_idx, a.d2[sel]))
        start += n
    return out
