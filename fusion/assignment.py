"""Linear sum assignment of small square cost matrices (compiled; the gated matchings of
:mod:`fusion.association` and :mod:`fusion.stereo`).

The algorithm is scipy's (``scipy.optimize.linear_sum_assignment``: the shortest augmenting path
of Jonker-Volgenant as described by Crouse, "On implementing 2D rectangular assignment
algorithms", IEEE TAES 2016), step for step with the same tie-breaking, so that the answers are
the same, ties included (``tests/fusion/test_assignment.py`` compares them on random and tie-heavy
matrices). Why not call scipy: importing ``scipy.optimize`` costs 0.5-0.7 s (under load), a third of
``oitrack replay``'s start, and every replay needs an assignment (the first stereo match), while
the matrices here are at most a few tens of rows.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _solve(cost):  # pragma: no cover - compiled
    n = cost.shape[0]
    u = np.zeros(n)
    v = np.zeros(n)
    spc = np.empty(n)  # shortest path costs
    path = np.full(n, -1, dtype=np.int64)
    col4row = np.full(n, -1, dtype=np.int64)
    row4col = np.full(n, -1, dtype=np.int64)
    SR = np.zeros(n, dtype=np.bool_)
    SC = np.zeros(n, dtype=np.bool_)
    remaining = np.empty(n, dtype=np.int64)
    for cur in range(n):
        # augmenting path from row `cur` (Crouse 2016, Algorithm 1)
        min_val = 0.0
        num_remaining = n
        for it in range(n):
            remaining[it] = n - it - 1
        SR[:] = False
        SC[:] = False
        spc[:] = np.inf
        sink = -1
        i = cur
        while sink == -1:
            index = -1
            lowest = np.inf
            SR[i] = True
            for it in range(num_remaining):
                j = remaining[it]
                r = min_val + cost[i, j] - u[i] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                # among equal costs prefer a column that ends the path (scipy's tie rule)
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val == np.inf or index < 0:
                return col4row, False  # infeasible
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            SC[j] = True
            num_remaining -= 1
            remaining[index] = remaining[num_remaining]
        # dual update
        u[cur] += min_val
        for i in range(n):
            if SR[i] and i != cur:
                u[i] += min_val - spc[col4row[i]]
        for j in range(n):
            if SC[j]:
                v[j] -= min_val - spc[j]
        # augment
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    return col4row, True


def linear_sum_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)`` of the minimum-cost assignment of a square, finite cost matrix (as scipy's
    ``linear_sum_assignment``: ``rows = arange(n)``)."""
    C = np.ascontiguousarray(cost, dtype=np.float64)
    if C.ndim != 2 or C.shape[0] != C.shape[1]:
        raise ValueError(f"cost must be a square matrix, got shape {C.shape}")
    if not np.all(np.isfinite(C)):
        raise ValueError("cost must be finite")
    n = C.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    cols, ok = _solve(C)
    if not ok:  # pragma: no cover - cannot happen for a finite square matrix
        raise ValueError("cost matrix is infeasible")
    return np.arange(n, dtype=np.intp), cols.astype(np.intp)
