"""The interval between a stream's samples, measured from the device time stamps that arrive (pure).

Rates, timeouts and gates of the tracker come from what the device does, not from the rig's
nominal rates (a camera running at 12.5 Hz on a rig file that says 50 Hz must not be declared
lost between two frames). Device time only: a replay gives the same intervals whatever the load.

The interval is the median of the last ``window`` positive differences between successive
instants (stamps closer than ``tol_s`` are one instant: the cameras of one exposure); the median
ignores a dropped frame (one double interval) and an occasional early one. Until two instants
were seen the interval is unknown (``None``).
"""
from __future__ import annotations

from bisect import bisect_left, insort
from collections import deque


class FrameClock:
    """Measured interval of one stream (camera exposures, IMU samples), with the nominal rate for
    the mismatch report."""

    def __init__(self, nominal_hz: float | None = None, *, tol_s: float = 0.002, window: int = 15,
                 mismatch_ratio: float = 0.1):
        self.nominal_hz = float(nominal_hz) if nominal_hz else None
        self.tol_s = float(tol_s)
        self.mismatch_ratio = float(mismatch_ratio)
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self._dts: deque[float] = deque()  # the last intervals, in arrival order ...
        self._sorted: list[float] = []  # ... and sorted (the median per sample costs ~1 us, not numpy's 50)
        self.reset()

    def reset(self) -> None:
        self._dts.clear()
        self._sorted.clear()
        self._last_t = None
        self.interval_s: float | None = None

    def tick(self, t_s: float) -> None:
        """A sample (or exposure) at device time ``t_s``; going backwards restarts the measurement."""
        last = self._last_t
        if last is not None:
            dt = t_s - last
            if dt < -self.tol_s:
                self.reset()
            elif dt <= self.tol_s:
                return  # the same instant (another camera of the exposure)
            else:
                dts, srt = self._dts, self._sorted
                dts.append(dt)
                insort(srt, dt)
                if len(dts) > self.window:
                    del srt[bisect_left(srt, dts.popleft())]
                n = len(srt)
                if n <= 2:
                    self.interval_s = srt[-1]  # the longer one until there are three
                else:
                    self.interval_s = srt[n // 2] if n % 2 else 0.5 * (srt[n // 2 - 1] + srt[n // 2])
        self._last_t = t_s

    def tick_increasing(self, t_s) -> None:
        """:meth:`tick` of each of ``t_s`` in turn, for times each more than ``tol_s`` after the one
        before (the first after the last tick): only the last ``window + 1`` of them can change the
        state (the intervals kept and their median), so only they are ticked."""
        n = len(t_s)
        w = self.window
        if n > w + 1 and self._last_t is not None:
            self._last_t = t_s[n - w - 2]
            t_s = t_s[n - w - 1:]
        for t in t_s:
            self.tick(t)

    @property
    def rate_hz(self) -> float | None:
        return 1.0 / self.interval_s if self.interval_s else None

    @property
    def mismatch(self) -> bool:
        """Whether the measured rate differs from the nominal one by more than ``mismatch_ratio``."""
        r = self.rate_hz
        return bool(r and self.nominal_hz and abs(r - self.nominal_hz) > self.mismatch_ratio * self.nominal_hz)

    def report(self) -> dict:
        return {"interval_s": self.interval_s, "rate_hz": self.rate_hz, "nominal_hz": self.nominal_hz,
                "mismatch": self.mismatch}
