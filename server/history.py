"""Bounded in-memory pose history: a preallocated ring buffer of the last estimates.

One writer (the fusion thread) appends; readers (REST handlers, the 3D view)
take copies under a short lock. Times are device time ``t_s``; the buffer is
cleared when time goes backwards (a new source, a replay, a device reboot), so
it is always sorted and ``since`` is a binary search.
"""
from __future__ import annotations

import threading

import numpy as np

from fusion.types import Estimate, TrackStatus

STATUS_CODES: tuple[str, ...] = tuple(s.value for s in TrackStatus)
FIELDS: tuple[str, ...] = ("t_s", "p_C", "q_BC", "v_C", "a_b_B_m_s2", "w_b_B_rad_s", "P_pose", "status", "nis")
_STATUS_INDEX = {s: i for i, s in enumerate(TrackStatus)}


class PoseHistory:
    """Ring buffer of ``capacity`` estimates (``t_s``, pose, velocity, biases, covariance, status, NIS)."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError("history capacity must be >= 1")
        n = int(capacity)
        self.capacity = n
        self._t = np.zeros(n)
        self._p = np.zeros((n, 3))
        self._q = np.zeros((n, 4))
        self._v = np.zeros((n, 3))
        self._ba = np.zeros((n, 3))
        self._bw = np.zeros((n, 3))
        self._P = np.zeros((n, 6, 6))
        self._status = np.zeros(n, dtype=np.int8)
        self._nis = np.full(n, np.nan)
        self._head = 0  # next write index
        self._size = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._size

    def clear(self) -> None:
        with self._lock:
            self._head = 0
            self._size = 0

    def append(self, est: Estimate) -> None:
        with self._lock:
            if self._size and est.t_s < self._t[(self._head - 1) % self.capacity]:
                self._head = 0  # time went backwards: a new stream
                self._size = 0
            i = self._head
            self._t[i] = est.t_s
            self._p[i] = est.p_C
            self._q[i] = est.q_BC
            self._v[i] = est.v_C
            self._ba[i] = est.a_b_B_m_s2
            self._bw[i] = est.w_b_B_rad_s
            self._P[i] = est.P_pose
            self._status[i] = _STATUS_INDEX.get(est.status, 0)
            self._nis[i] = est.nis
            self._head = (i + 1) % self.capacity
            self._size = min(self._size + 1, self.capacity)

    def _order(self) -> np.ndarray:
        start = (self._head - self._size) % self.capacity
        return (start + np.arange(self._size)) % self.capacity

    def span(self) -> tuple[float, float] | None:
        """``(t_first, t_last)`` held, or ``None`` when empty."""
        with self._lock:
            if not self._size:
                return None
            idx = self._order()
            return float(self._t[idx[0]]), float(self._t[idx[-1]])

    def since(self, t_s: float, limit: int | None = None,
              fields: tuple[str, ...] = FIELDS) -> dict[str, np.ndarray]:
        """Estimates with ``t > t_s`` (oldest first), at most ``limit`` (the oldest ones, so a
        polling client pages forward by passing the last ``t_s`` it got); copies of ``fields``
        only (the writer waits for the lock while readers copy)."""
        with self._lock:
            idx = self._order()
            t = self._t[idx]
            k = int(np.searchsorted(t, t_s, side="right"))
            idx = idx[k:]
            if limit is not None:
                idx = idx[: max(int(limit), 0)]
            cols = self._columns()
            return {f: cols[f][idx] for f in fields}  # fancy indexing copies

    def last(self, seconds: float, fields: tuple[str, ...] = FIELDS) -> dict[str, np.ndarray]:
        """The estimates of the last ``seconds`` of device time (for plots and the trail)."""
        with self._lock:
            t_last = float(self._t[(self._head - 1) % self.capacity]) if self._size else np.inf
        return self.since(t_last - seconds, fields=fields)

    def _columns(self) -> dict[str, np.ndarray]:
        return {"t_s": self._t, "p_C": self._p, "q_BC": self._q, "v_C": self._v, "a_b_B_m_s2": self._ba,
                "w_b_B_rad_s": self._bw, "P_pose": self._P, "status": self._status, "nis": self._nis}
