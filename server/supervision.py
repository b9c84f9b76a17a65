"""Supervised threads: an exception is caught, counted, shown, and the work restarts with back-off.

A :class:`Supervised` thread runs ``target()`` (a loop that returns only when the shared
``stop`` event is set). If ``target`` raises (or returns while ``stop`` is not set), the
error is recorded (``errors``, ``last_error``, its host and UTC time), the thread waits a
back-off (``backoff_min_s`` doubling up to ``backoff_max_s``; back to the minimum once a run
lasted ``healthy_after_s``) and calls ``target()`` again (``restarts``). During the back-off
``alive`` is false: the console says the work stopped (the freshness watchdog reports
"fusion stopped") instead of showing the last numbers as if nothing happened.

``info()`` is what ``/api/status`` shows under ``threads``.
"""
from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from datetime import datetime, timezone
from typing import Any

TRACEBACKS_PRINTED = 3  # per thread: the first errors go to stderr with their traceback


def utc_iso(t: float | None = None) -> str:
    """UTC wall-clock time as ISO 8601 with milliseconds (for people; never used in a decision)."""
    return datetime.fromtimestamp(time.time() if t is None else t, timezone.utc).isoformat(timespec="milliseconds")


class Supervised:
    """``Supervised(name, target, stop)``; ``start()``, ``join(timeout)``, ``alive``, ``info()``."""

    def __init__(self, name: str, target: Callable[[], None], stop: threading.Event, *,
                 backoff_min_s: float = 0.05, backoff_max_s: float = 5.0, healthy_after_s: float = 10.0,
                 on_error: Callable[[BaseException], None] | None = None):
        if not (0 < backoff_min_s <= backoff_max_s):
            raise ValueError("need 0 < backoff_min_s <= backoff_max_s")
        self.name = name
        self._target = target
        self._stop = stop
        self.backoff_min_s = float(backoff_min_s)
        self.backoff_max_s = float(backoff_max_s)
        self.healthy_after_s = float(healthy_after_s)
        self._on_error = on_error
        self._thread: threading.Thread | None = None
        self._running = False  # inside target() (not in a back-off)
        self.restarts = 0
        self.errors = 0
        self.last_error: str | None = None
        self.last_error_host_s: float | None = None
        self.last_error_utc: str | None = None
        self.started_host_s: float | None = None

    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            return
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def join(self, timeout: float | None = None) -> None:
        t = self._thread
        if t is not None:
            t.join(timeout)
        self._thread = None

    @property
    def alive(self) -> bool:
        """The thread runs its target now (false while stopped, dead, or waiting to restart)."""
        t = self._thread
        return bool(t is not None and t.is_alive() and self._running)

    def _record(self, e: BaseException | str) -> None:
        self.errors += 1
        self.last_error = e if isinstance(e, str) else f"{type(e).__name__}: {e}"
        self.last_error_host_s = time.monotonic()
        self.last_error_utc = utc_iso()
        if not isinstance(e, str) and self.errors <= TRACEBACKS_PRINTED:
            traceback.print_exception(e)
        if self._on_error is not None:
            try:
                self._on_error(e if not isinstance(e, str) else RuntimeError(e))
            except Exception:  # noqa: BLE001 - a reporting hook must not stop the supervisor
                pass

    def _run(self) -> None:
        backoff = self.backoff_min_s
        stop = self._stop
        first = True
        while not stop.is_set():
            if not first:
                self.restarts += 1
            first = False
            t0 = time.monotonic()
            self.started_host_s = t0
            self._running = True
            try:
                self._target()
                if not stop.is_set():
                    self._record(f"{self.name} returned without being stopped")
            except Exception as e:  # noqa: BLE001 - the point of a supervisor
                self._record(e)
            finally:
                self._running = False
            if stop.is_set():
                break
            if time.monotonic() - t0 >= self.healthy_after_s:
                backoff = self.backoff_min_s
            backoff = min(max(backoff, self.backoff_min_s), self.backoff_max_s)  # settings may change
            stop.wait(backoff)
            backoff = min(2.0 * backoff, self.backoff_max_s)

    def info(self) -> dict[str, Any]:
        return {"alive": self.alive, "restarts": self.restarts, "errors": self.errors,
                "last_error": self.last_error, "last_error_utc": self.last_error_utc,
                "last_error_age_s": (time.monotonic() - self.last_error_host_s
                                     if self.last_error_host_s is not None else None)}


__all__ = ["Supervised", "utc_iso"]
