"""Pick up a newly activated calibration without restarting, and know whether the database is there.

A :class:`RigWatcher` follows one rig of a store for one thread (a console's calibration
watcher):

- :meth:`RigWatcher.poll` compares the rig's generation (one primary-key lookup) with the
  last one seen and returns the new validated rig when it moved;
- :meth:`RigWatcher.wait` blocks until the active calibration may have changed, then polls.
  On **PostgreSQL** it LISTENs on :data:`storage.store.NOTIFY_CHANNEL` on a connection of its
  own (autocommit, outside the engine's pool): the writer's transaction sends the NOTIFY and
  the server delivers it at the commit, so an activation made by any process (another
  console, the CLI) wakes the watcher within milliseconds instead of a poll period. Every
  (re)connection is followed by a poll, so a change made while the listener was away is not
  missed; while connected, a ``SELECT 1`` every ``ping_s`` seconds without a notification
  (plus TCP keepalives, :mod:`storage.engine`) finds a dead connection. On **SQLite** (no
  server to push) it polls the generation every ``poll_s`` seconds.

A database that cannot be reached never raises out of :meth:`wait`: the watcher records
the error, reports ``connected: False`` in :meth:`status`, and reconnects with back-off
(``retry_min_s`` doubling to ``retry_max_s``); the caller keeps the rig it has. No wall
clock decides anything here except these waits.

Lazy imports (deliberate): psycopg only for PostgreSQL (optional); :mod:`storage.store` (an import
cycle: it imports this module).
"""
from __future__ import annotations

import json
import threading
import time
from typing import TYPE_CHECKING, Any

from rig.io import parse_rig
from rig.model import Rig
from storage.errors import StoreError, UnavailableError

if TYPE_CHECKING:
    from storage.store import CalibrationStore, RigRef


class RigWatcher:
    """Follows one rig's active calibration. One watcher per thread (it keeps the last generation
    seen and, on PostgreSQL, its listening connection); the store underneath is thread-safe."""

    def __init__(self, store: "CalibrationStore", rig: "RigRef", *, poll_s: float = 1.0, ping_s: float = 2.0,
                 retry_min_s: float = 0.25, retry_max_s: float = 5.0):
        self.store = store
        self.rig_id = store.get_rig(rig).id
        self.generation: int | None = None
        self.doc: dict | None = None
        self.poll_s, self.ping_s = float(poll_s), float(ping_s)
        self.retry_min_s, self.retry_max_s = float(retry_min_s), float(retry_max_s)
        self.mode = "notify" if store.backend == "postgresql" else "poll"
        self._lock = threading.Lock()  # guards the status fields read by other threads
        self._conn = None  # psycopg connection that LISTENs (PostgreSQL)
        self._retry_at = 0.0
        self._retry_s = self.retry_min_s
        self._last_traffic = 0.0
        self._catch_up = True  # poll at the next wait (first use, after a reconnection)
        self._next_poll = 0.0  # SQLite: when the next generation poll is due
        self._notified = False  # the current wait was woken by a notification for our rig
        self.connected = True
        self.last_error: str | None = None
        self.outages = 0  # times the database was lost
        self.reconnects = 0  # times the listener connected again after a loss
        self.notifications = 0
        self.last_change: dict[str, Any] | None = None

    # ------------------------------------------------------------------ reading
    def current(self) -> Rig:
        """The active rig now (loads it on first use)."""
        if self.doc is None:
            self.poll()
        assert self.doc is not None
        return parse_rig(self.doc)

    def poll(self, *, changed: bool = False) -> Rig | None:
        """The new active rig if its generation changed since the last poll, else None
        (``changed=True``: a notification said so, skip the cheap generation check and read the
        state at once). Raises :class:`UnavailableError` when the database cannot be reached."""
        if not changed and self.generation is not None and self.store.generation(self.rig_id) == self.generation:
            return None
        gen, doc = self.store.active_rig_state(self.rig_id)
        changed = gen != self.generation
        self.generation, self.doc = gen, doc
        return parse_rig(doc) if changed else None

    # ------------------------------------------------------------------ waiting
    def wait(self, timeout: float, stop: threading.Event | None = None) -> Rig | None:
        """Wait up to ``timeout`` s for a change of the active calibration; the new rig, or None.

        Never raises for an unreachable database (see :meth:`status`); a rig that was removed
        raises :class:`NotFoundError`."""
        stop = stop if stop is not None else threading.Event()
        self._notified = False
        due = self._wait_notify(timeout, stop) if self.mode == "notify" else self._wait_poll(timeout, stop)
        if not due or stop.is_set():
            return None
        try:
            rig = self.poll(changed=self._notified)
        except UnavailableError as e:
            self._lost(e)
            self._catch_up = True
            stop.wait(min(timeout, self._retry_s))  # the database is away: no busy retrying
            self._retry_s = min(self._retry_s * 2.0, self.retry_max_s)
            return None
        self._catch_up = False
        if self.mode == "poll" or self._conn is not None:
            self._set_connected()
            self._retry_s = self.retry_min_s
        if rig is not None:
            with self._lock:
                self.last_change = {"generation": self.generation, "t_host_s": time.monotonic()}
        return rig

    def _wait_poll(self, timeout: float, stop: threading.Event) -> bool:
        """SQLite: True once every ``poll_s`` seconds."""
        now = time.monotonic()
        if now < self._next_poll:
            if stop.wait(min(timeout, self._next_poll - now)) or time.monotonic() < self._next_poll:
                return False
        self._next_poll = time.monotonic() + self.poll_s
        return True

    def _wait_notify(self, timeout: float, stop: threading.Event) -> bool:
        """True when a poll is due: a notification for our rig, or (re)connected."""
        now = time.monotonic()
        if self._conn is None:
            if now < self._retry_at:
                stop.wait(min(timeout, self._retry_at - now))
                return False
            if not self._connect():
                return False
            return True  # connected (again): catch up on what happened meanwhile
        if self._catch_up:  # a poll failed while the listener stayed up: try again now
            return True
        try:
            ours = False
            for n in self._conn.notifies(timeout=max(0.0, min(timeout, self.ping_s)), stop_after=1):
                ours |= self._is_ours(n.payload)
            if ours:
                # take every queued notification now: one poll covers them all
                for n in self._conn.notifies(timeout=0.0):
                    ours |= self._is_ours(n.payload)
                self._last_traffic = time.monotonic()
                self._notified = True
                return True
            if time.monotonic() - self._last_traffic >= self.ping_s:
                self._conn.execute("SELECT 1")
                self._last_traffic = time.monotonic()
            return False
        except Exception as e:  # noqa: BLE001 - psycopg raises OperationalError & co. on a dead connection
            self._drop_conn()
            self._lost(e)
            return False

    def _is_ours(self, payload: str) -> bool:
        self.notifications += 1
        try:
            return int(json.loads(payload)["rig_id"]) == self.rig_id
        except (ValueError, KeyError, TypeError):
            return True  # unreadable: poll (cheap) rather than miss a change

    def _connect(self) -> bool:
        import psycopg
        from psycopg import sql

        from storage.store import NOTIFY_CHANNEL

        try:
            _, kwargs = self.store.engine.dialect.create_connect_args(self.store.engine.url)
            conn = psycopg.connect(**kwargs, autocommit=True)
            conn.execute(sql.SQL("LISTEN {}").format(sql.Identifier(NOTIFY_CHANNEL)))
        except Exception as e:  # noqa: BLE001 - psycopg.OperationalError and friends
            self._lost(e)
            self._retry_at = time.monotonic() + self._retry_s
            self._retry_s = min(self._retry_s * 2.0, self.retry_max_s)
            return False
        had_outage = not self.connected or self.last_error is not None
        self._conn = conn
        self._last_traffic = time.monotonic()
        self._retry_s = self.retry_min_s
        self._catch_up = True
        if had_outage:
            with self._lock:
                self.reconnects += 1
        self._set_connected()
        return True

    def _drop_conn(self) -> None:
        conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:  # noqa: BLE001 - already dead
                pass
        self._retry_at = time.monotonic() + self._retry_s

    def _lost(self, e: BaseException) -> None:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if not isinstance(e, StoreError):
            msg = f"database {self.store.url} unavailable: {msg}"
        with self._lock:
            if self.connected:
                self.outages += 1
            self.connected = False
            self.last_error = msg

    def _set_connected(self) -> None:
        with self._lock:
            self.connected = True
            self.last_error = None

    # ------------------------------------------------------------------ status
    def status(self) -> dict[str, Any]:
        """``{backend, mode, connected, last_error, outages, reconnects, notifications,
        generation, last_change}`` (JSON types; ``last_change.t_host_s`` is CLOCK_MONOTONIC)."""
        with self._lock:
            return {"backend": self.store.backend, "mode": self.mode, "connected": self.connected,
                    "last_error": self.last_error, "outages": self.outages, "reconnects": self.reconnects,
                    "notifications": self.notifications, "generation": self.generation,
                    "last_change": dict(self.last_change) if self.last_change else None}

    def close(self) -> None:
        """Close the listening connection (PostgreSQL); the watcher can be used again after."""
        self._drop_conn()
        self._retry_at = 0.0
        self._catch_up = True

    def __enter__(self) -> "RigWatcher":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
