"""Device time -> host time: where on the host clock a device instant ``t_s`` happened.

Each frame gives a pair ``(t_s, t_host_s)``: its device stamp and the host time its last
byte was read. Model::

    t_host = t_s + offset(t_s) + delay,     offset(t) = a + b (t - t0),   delay >= 0

``b`` is the skew of the two crystals (tens of ppm) and ``delay`` the transport and
scheduling latency (serial line, USB polling, the reader thread), positive and
variable. The least delayed frames show the offset best, so the estimate is the
*lower envelope*: the minimum of ``t_host - t_s`` in each block of ``block_s`` of
device time, and a least-squares line through the minima of the last ``n_blocks``
blocks, lowered until no minimum lies below it (a constant -- the minimum so far --
until two blocks are complete). What it gives is the device instant on the host clock
plus the smallest delay seen, i.e. the earliest the host could have known about it. A
caller that maps an instant whose own read time it knows should still clamp to it
(``min(to_host(t_s), t_host_s)``): between two block minima the line can lie above a
sample by the skew times the block length (50 ppm x 1 s = 50 us).

A new stream (device time more than ``restart_s`` behind the last sample: reboot,
looping replay) starts the estimate afresh. A skew beyond ``max_skew`` (1000 ppm, no
crystal is that bad) means the fit saw a change of delay, not a clock: the line falls
back to the newest block's minimum.

Pure (no clock is read here): the caller passes host times, e.g. ``time.monotonic()``. One
thread adds, others may read (:meth:`to_host` reads only attributes that :meth:`add` replaces
whole).
"""
from __future__ import annotations

import math
from collections import deque


class DeviceHostClock:
    """Lower-envelope estimate of ``t_host(t_s)`` from ``(t_s, t_host_s)`` pairs (module doc)."""

    def __init__(self, block_s: float = 1.0, n_blocks: int = 30, restart_s: float = 1.0,
                 max_skew: float = 1e-3):
        if not (block_s > 0 and n_blocks >= 2 and restart_s > 0 and max_skew > 0):
            raise ValueError("block_s, restart_s and max_skew must be > 0 and n_blocks >= 2")
        self.block_s = float(block_s)
        self.restart_s = float(restart_s)
        self.max_skew = float(max_skew)
        self._blocks: deque[tuple[float, float]] = deque(maxlen=int(n_blocks))  # (t_s at min, min offset)
        self.reset()

    def reset(self) -> None:
        self._blocks.clear()
        self._block_start: float | None = None
        self._cur: tuple[float, float] | None = None  # current block's (t_s, min offset)
        self._last_t: float | None = None
        self._line: tuple[float, float, float] | None = None  # (t0, a, b)
        self.n = 0
        self.restarts = 0

    def add(self, t_s: float, t_host_s: float) -> None:
        """One observation: device instant ``t_s`` was known on the host at ``t_host_s``."""
        t_s, t_host_s = float(t_s), float(t_host_s)
        if not (math.isfinite(t_s) and math.isfinite(t_host_s)):
            return
        if self._last_t is not None and t_s < self._last_t - self.restart_s:
            restarts = self.restarts + 1
            self.reset()
            self.restarts = restarts
        self._last_t = t_s if self._last_t is None else max(self._last_t, t_s)
        self.n += 1
        d = t_host_s - t_s
        if self._block_start is None:
            self._block_start = t_s
        if t_s >= self._block_start + self.block_s:  # close the block
            if self._cur is not None:
                self._blocks.append(self._cur)
                self._fit()
            self._block_start = t_s
            self._cur = None
        if self._cur is None or d < self._cur[1]:
            self._cur = (t_s, d)

    def _fit(self) -> None:
        pts = list(self._blocks)
        if len(pts) < 2:
            self._line = None
            return
        t0 = pts[-1][0]
        xs = [p[0] - t0 for p in pts]
        ys = [p[1] for p in pts]
        n = len(pts)
        mx, my = sum(xs) / n, sum(ys) / n
        sxx = sum((x - mx) ** 2 for x in xs)
        b = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx > 0 else 0.0
        if abs(b) > self.max_skew:
            self._line = (t0, pts[-1][1], 0.0)
            return
        a = my - b * mx
        a -= max(0.0, max(a + b * x - y for x, y in zip(xs, ys)))  # a lower support of the minima
        self._line = (t0, a, b)

    def offset_s(self, t_s: float) -> float | None:
        """``t_host - t_s`` at device time ``t_s`` (``None`` before the first pair)."""
        cur = self._cur
        if self._line is None:
            if cur is None and not self._blocks:
                return None
            cands = [b[1] for b in list(self._blocks)] + ([cur[1]] if cur is not None else [])
            return min(cands)
        t0, a, b = self._line
        off = a + b * (float(t_s) - t0)
        if cur is not None:  # the current block may already know a smaller delay
            off = min(off, cur[1])
        return off

    def to_host(self, t_s: float) -> float | None:
        """Host time of device instant ``t_s`` (``None`` before the first pair)."""
        off = self.offset_s(t_s)
        return None if off is None else float(t_s) + off

    @property
    def skew_ppm(self) -> float | None:
        return None if self._line is None else self._line[2] * 1e6


__all__ = ["DeviceHostClock"]
