"""Device clock: unwrap the 32-bit microsecond counter of protocol v1 into seconds.

The Sensor Unit stamps every packet with ``t_us``, a u32 that wraps at 2^32 us
(about 71.6 min). :meth:`DeviceClock.unwrap` extends it to an unbounded count
by adding the *signed* modular difference to the last value seen::

    d = ((t_us - t_last) mod 2^32), taken in [-2^31, 2^31)
    T = T_last + d,   t_s = T / 1e6

so it crosses wraps forward, tolerates small backward steps (a camera stamp is
mid-exposure and can precede the last IMU stamp; frames can be reordered by a
few ms), also at the wrap, and is never re-based: the first value is taken as
is (``t_us = 1_000_000 -> 1.0 s``). Consequences worth knowing:

- a start just after a wrap followed by a slightly older stamp gives a small
  negative ``t_s`` (that is the true device time relative to the epoch we picked);
- a jump of more than 2^31 us (about 35.8 min) between two stamps aliases;
- a device reboot (counter back near 0) shows up as a large backward step, so
  ``t_s`` restarts near its raw value as long as no wrap had been crossed.

``t_s`` is computed as ``T / 1_000_000`` (not ``T * 1e-6``) so that it is the
double nearest to the exact decimal value (1004000 us -> 1.004 exactly as a
CSV reader parses "1.004").
"""
from __future__ import annotations

_WRAP = 1 << 32
_MASK = _WRAP - 1
_HALF = 1 << 31


class DeviceClock:
    """Unwraps successive ``t_us`` stamps of one device (one per stream)."""

    __slots__ = ("_last_raw", "_last_us")

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._last_us = 0

    def unwrap_us(self, t_us: int) -> int:
        """Unwrapped device time in integer microseconds."""
        raw = int(t_us) & _MASK
        last = self._last_raw
        if last is None:
            ext = raw
        else:
            d = (raw - last) & _MASK
            if d >= _HALF:
                d -= _WRAP
            ext = self._last_us + d
        self._last_raw = raw
        self._last_us = ext
        return ext

    def unwrap(self, t_us: int) -> float:
        """Unwrapped device time in seconds (see the module docstring)."""
        return self.unwrap_us(t_us) / 1_000_000

    @property
    def last_s(self) -> float | None:
        """The last unwrapped time in seconds, ``None`` before the first stamp."""
        return None if self._last_raw is None else self._last_us / 1_000_000

    def state(self) -> tuple[int, int, int]:
        """``(has_last, last_raw, last_us)``: the history, as the bulk decoder takes it
        (:func:`sensor.decoder.decode_arrays`)."""
        return (0, 0, 0) if self._last_raw is None else (1, self._last_raw, self._last_us)

    def set_state(self, has_last: int, last_raw: int, last_us: int) -> None:
        """Set the history (the inverse of :meth:`state`)."""
        self._last_raw = int(last_raw) if has_last else None
        self._last_us = int(last_us) if has_last else 0

    def reset(self) -> None:
        """Forget the history: the next stamp is taken as is."""
        self._last_raw = None
        self._last_us = 0


__all__ = ["DeviceClock"]
