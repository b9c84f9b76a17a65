"""Versioned calibration store: rigs, calibration versions, activation, audit log, recordings.

Model. A rig is a *base* document (``oitrack.rig/1``) plus calibration versions.
A version belongs to a target ``(rig, kind, index)`` (kinds and their fields:
:data:`rig.fields.KINDS`; single-target kinds use index 0), is numbered 1, 2, 3...
per target, and holds ``params`` (rig field path -> value). At most one version
per target is active (primary key of ``active_versions``); activating an older
one is the roll-back, deactivating falls back to the base value. The *active
rig document* is the base with the params of every active version applied; it
is validated with :func:`rig.io.parse_rig` whenever it changes, so a version
that would make the rig invalid is refused (``RigError`` naming the field) and
nothing is written.

Change notification. Every activation change increments ``rigs.generation`` in
the same transaction, so any process can poll :meth:`CalibrationStore.generation`
(one primary-key lookup) and reload :meth:`active_rig_doc` when it moved. On
PostgreSQL the same transaction also sends ``NOTIFY oitrack_calibration`` (payload
JSON ``{"rig_id", "kind", "index", "version_id"}``; delivered by the server at the
commit, never for a rolled-back change), so consoles are woken instead of polling
(:class:`storage.watch.RigWatcher` does both: LISTEN on PostgreSQL, the generation
poll on SQLite). In-process, :meth:`subscribe` callbacks run after the commit, in
the writing thread, with ``(rig_id, kind, index, version_id)`` (``version_id`` None
after a deactivation).

Transactions. Every public write is one transaction (:meth:`_write`); a crash
before the commit leaves the previous state (SQLite WAL discards uncommitted
frames). Writers serialise per rig: SQLite by ``BEGIN IMMEDIATE``
(:mod:`storage.engine`), PostgreSQL by ``SELECT ... FOR UPDATE`` on the rig row
(rendered as nothing on SQLite), with ``UNIQUE(rig, kind, index, number)`` as a
backstop. Reads run in one transaction each, a consistent snapshot (SQLite's
``BEGIN``; REPEATABLE READ on PostgreSQL, whose default READ COMMITTED would let a
commit land between two statements of one read).

Outages. A database that cannot be reached (server down, connection dropped, file
locked past the busy timeout) raises :class:`storage.errors.UnavailableError` (a
``StoreError``) naming the location with its password hidden; the engine's pool
replaces dead connections, so the next call after the outage simply works.

Threads. One store may be shared by any number of threads: every call checks a
connection out of SQLAlchemy's pool for its own duration (one connection per
thread at a time, never shared); the subscriber list has its own lock.

Portability. SQLAlchemy Core only, no raw SQL except ``pg_advisory_xact_lock`` in
migrations and ``BEGIN [IMMEDIATE]`` in the SQLite engine setup (``pg_notify`` is a
Core function call). Moving a fleet to PostgreSQL is
``open_store("postgresql://user@host:port/db")`` (psycopg 3 is a dependency).

Lazy imports (deliberate): :mod:`storage.watch` (an import cycle: it imports this module).
"""
from __future__ import annotations

import copy
import json
import logging
import os
import re
import threading
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from sqlalchemy import Connection, Engine, and_, delete, func, insert, select, update
from sqlalchemy.exc import DBAPIError, IntegrityError, InterfaceError, OperationalError

from rig import fields as rf
from rig.io import RigError, load_rig, parse_rig, write_rig_doc
from storage import schema as s
from storage.engine import PG_CONNECT_DEFAULTS, display_location, make_engine
from storage.errors import NotFoundError, StaleActiveError, StoreError, UnavailableError
from storage.migrations import migrate
from storage.models import AuditEntry, CalibrationVersion, ImportResult, Recording, RigInfo

log = logging.getLogger(__name__)

RECORDING_SCHEMA = "oitrack.recording/1"
NOTIFY_CHANNEL = "oitrack_calibration"  # PostgreSQL LISTEN/NOTIFY channel of activation changes

RigRef = int | str | RigInfo
Callback = Callable[[int, str, int, int | None], None]
ANY_ACTIVE = object()  # add_version(expect_active=...) default: no check
Event = tuple[int, str, int, int | None]


def _now() -> datetime:
    return datetime.now(timezone.utc)


def _json(value: Any, what: str) -> Any:
    try:
        return rf.to_json_value(value, what)
    except RigError as e:
        raise StoreError(str(e)) from None


@contextmanager
def unavailable_as_error(location: str) -> Iterator[None]:
    """Turn "cannot reach the database" errors of SQLAlchemy (and psycopg) into
    :class:`UnavailableError` with one clear line; other errors pass unchanged."""
    try:
        yield
    except (OperationalError, InterfaceError) as e:
        raise UnavailableError(f"database {location} unavailable: {_first_line(e.orig or e)}") from e
    except DBAPIError as e:
        if e.connection_invalidated:
            raise UnavailableError(f"database {location} unavailable: {_first_line(e.orig or e)}") from e
        raise


def _first_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
    return lines[0] if lines else type(e).__name__


class CalibrationStore:
    """The repository: every database access of oitrack's calibrations goes through here."""

    def __init__(self, engine: Engine):
        self.engine = engine
        self.backend = engine.dialect.name  # "sqlite" | "postgresql"
        self._subscribers: list[Callback] = []
        self._sub_lock = threading.Lock()
        with unavailable_as_error(self.url):
            self.schema_version = migrate(engine)

    # ------------------------------------------------------------------ plumbing
    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "CalibrationStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def url(self) -> str:
        """The database URL with its password hidden (for messages and status), without the
        connection defaults :mod:`storage.engine` adds."""
        u = self.engine.url
        u = u.set(query={k: v for k, v in u.query.items() if PG_CONNECT_DEFAULTS.get(k) != v})
        return display_location(u.render_as_string(hide_password=True))

    @contextmanager
    def _read(self) -> Iterator[Connection]:
        with unavailable_as_error(self.url), self.engine.connect() as conn:
            if self.backend == "postgresql":
                conn.execution_options(isolation_level="REPEATABLE READ")
            with conn.begin():
                yield conn

    @contextmanager
    def _write(self) -> Iterator[tuple[Connection, list[Event]]]:
        """One write transaction; subscribers hear of its events only after the commit (and so
        do other processes: on PostgreSQL the NOTIFYs are sent in the transaction, delivered at
        its commit)."""
        events: list[Event] = []
        with unavailable_as_error(self.url), self.engine.connect() as conn:
            conn.execution_options(oitrack_write=True)
            with conn.begin():
                yield conn, events
                if events and self.backend == "postgresql":
                    for rig_id, kind, index, version_id in events:
                        payload = json.dumps({"rig_id": rig_id, "kind": kind, "index": index,
                                              "version_id": version_id})
                        conn.execute(select(func.pg_notify(NOTIFY_CHANNEL, payload)))
        self._notify(events)

    def subscribe(self, callback: Callback) -> Callable[[], None]:
        """Call ``callback(rig_id, kind, index, version_id)`` after every committed activation
        change made through this store object; returns a function that unsubscribes."""
        with self._sub_lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._sub_lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)
        return unsubscribe

    def _notify(self, events: list[Event]) -> None:
        if not events:
            return
        with self._sub_lock:
            subs = list(self._subscribers)
        for ev in events:
            for cb in subs:
                try:
                    cb(*ev)
                except Exception:  # a bad subscriber must not break the writer
                    log.exception("calibration store subscriber %r failed", cb)

    def _audit(self, conn: Connection, actor: str, action: str, rig_id: int | None,
               version_id: int | None = None, detail: Mapping[str, Any] | None = None) -> None:
        conn.execute(insert(s.audit_log).values(
            utc=_now(), actor=str(actor), action=action, rig_id=rig_id, version_id=version_id,
            detail=_json(dict(detail or {}), "detail")))

    # ------------------------------------------------------------------ rigs
    def _rig_row(self, conn: Connection, rig: RigRef, *, lock: bool = False):
        t = s.rigs
        if isinstance(rig, RigInfo):
            rig = rig.id
        if isinstance(rig, bool) or not isinstance(rig, (int, str)):
            raise StoreError(f"a rig is named by its id (int) or name (str), got {rig!r}")
        q = select(t).where(t.c.id == rig if isinstance(rig, int) else t.c.name == rig)
        if lock:
            q = q.with_for_update()
        row = conn.execute(q).one_or_none()
        if row is None:
            raise NotFoundError(f"no rig {rig!r}")
        return row

    @staticmethod
    def _rig_info(row) -> RigInfo:
        return RigInfo(id=row.id, name=row.name, created_utc=row.created_utc, generation=int(row.generation),
                       base_doc=copy.deepcopy(row.base_doc))

    def add_rig(self, name: str, base_doc: Mapping[str, Any], author: str = "") -> int:
        """Register a rig under a unique ``name`` with its validated base document; returns its id."""
        with self._write() as (conn, _):
            return self._add_rig_tx(conn, name, base_doc, author, action="add_rig")

    def _add_rig_tx(self, conn: Connection, name: str, base_doc: Mapping[str, Any], author: str,
                    action: str, detail: Mapping[str, Any] | None = None) -> int:
        if not isinstance(name, str) or not name.strip():
            raise StoreError("a rig needs a non-empty name")
        doc = _json(base_doc, "base_doc")
        parse_rig(doc)
        if conn.execute(select(s.rigs.c.id).where(s.rigs.c.name == name)).first() is not None:
            raise StoreError(f"a rig named {name!r} exists already")
        try:
            rig_id = conn.execute(insert(s.rigs).values(
                name=name, base_doc=doc, created_utc=_now(), generation=0)).inserted_primary_key[0]
        except IntegrityError:
            raise StoreError(f"a rig named {name!r} exists already") from None
        self._audit(conn, author, action, rig_id, None, {"name": name, **(detail or {})})
        return int(rig_id)

    def list_rigs(self) -> list[RigInfo]:
        with self._read() as conn:
            return [self._rig_info(r) for r in conn.execute(select(s.rigs).order_by(s.rigs.c.id))]

    def get_rig(self, rig: RigRef) -> RigInfo:
        with self._read() as conn:
            return self._rig_info(self._rig_row(conn, rig))

    def generation(self, rig: RigRef) -> int:
        """The rig's activation counter (one indexed lookup: cheap to poll)."""
        t = s.rigs
        if isinstance(rig, RigInfo):
            rig = rig.id
        q = select(t.c.generation).where(t.c.id == rig if isinstance(rig, int) else t.c.name == rig)
        with unavailable_as_error(self.url), self.engine.connect() as conn:
            g = conn.execute(q).scalar_one_or_none()
        if g is None:
            raise NotFoundError(f"no rig {rig!r}")
        return int(g)

    # ------------------------------------------------------------------ versions
    def _version_select(self):
        cv, av = s.calibration_versions, s.active_versions
        return select(cv, av.c.activated_utc).select_from(cv.outerjoin(av, av.c.version_id == cv.c.id))

    @staticmethod
    def _version(row) -> CalibrationVersion:
        return CalibrationVersion(
            id=row.id, rig_id=row.rig_id, kind=row.kind, index=row.target_index, number=row.number,
            params=copy.deepcopy(row.params), quality=copy.deepcopy(row.quality),
            source_recording=row.source_recording, author=row.author, note=row.note,
            created_utc=row.created_utc, active=row.activated_utc is not None, activated_utc=row.activated_utc)

    def _version_by_id(self, conn: Connection, version_id: int | CalibrationVersion) -> CalibrationVersion:
        if isinstance(version_id, CalibrationVersion):
            version_id = version_id.id
        if isinstance(version_id, bool) or not isinstance(version_id, int):
            raise StoreError(f"a version is named by its id (int), got {version_id!r}")
        row = conn.execute(self._version_select().where(s.calibration_versions.c.id == version_id)).one_or_none()
        if row is None:
            raise NotFoundError(f"no calibration version {version_id}")
        return self._version(row)

    def _active_params(self, conn: Connection, rig_id: int) -> dict[tuple[str, int], tuple[int, dict]]:
        cv, av = s.calibration_versions, s.active_versions
        rows = conn.execute(select(av.c.kind, av.c.target_index, cv.c.id, cv.c.params)
                            .select_from(av.join(cv, cv.c.id == av.c.version_id))
                            .where(av.c.rig_id == rig_id))
        return {(r.kind, r.target_index): (r.id, r.params) for r in rows}

    @staticmethod
    def _compose(base_doc: dict, active: Mapping[tuple[str, int], tuple[int, dict]]) -> dict:
        """Base document with the params of ``active`` applied, validated (RigError names the field)."""
        doc = copy.deepcopy(base_doc)
        order = {k: n for n, k in enumerate(rf.KINDS)}
        for key in sorted(active, key=lambda k: (order.get(k[0], 99), k[1])):
            for path, value in active[key][1].items():
                doc = rf.set_field(doc, path, value)
        parse_rig(doc)
        return doc

    def _check_params(self, kind: str, index: int | None, params: Any) -> tuple[int, dict]:
        i = rf.normalize_index(kind, index)
        allowed = rf.kind_fields(kind, i)
        if not isinstance(params, Mapping) or not params:
            raise StoreError(f"params of a {kind} calibration must be a non-empty mapping of {allowed}")
        for path in params:
            if path not in allowed:
                raise RigError(str(path), f"is not a field of kind {kind!r} index {i} (its fields: {allowed})")
        return i, _json(dict(params), "params")

    def add_version(self, rig: RigRef, kind: str, index: int | None, params: Mapping[str, Any],
                    quality: Mapping[str, Any] | None = None, source_recording: str | None = None,
                    author: str = "", note: str = "", activate: bool = False,
                    expect_active: int | None | object = ANY_ACTIVE) -> CalibrationVersion:
        """Store a new calibration result as the next version of ``(rig, kind, index)``.

        ``params`` (field path -> value, only fields of ``kind``) are validated by applying them to
        the current active rig document; a value that makes the rig invalid raises ``RigError``
        naming the field and nothing is written. ``activate=True`` activates it in the same
        transaction. ``expect_active`` (a version id, or None for "none active") is checked in the
        same transaction: if the target's active version is another one, :class:`StaleActiveError`
        names it and nothing is written (a review computed against an older calibration).
        """
        i, p = self._check_params(kind, index, params)
        q = _json(dict(quality or {}), "quality")
        if source_recording is not None and not isinstance(source_recording, str):
            raise StoreError("source_recording must be a string (recording path or id) or None")
        with self._write() as (conn, events):
            rig_row = self._rig_row(conn, rig, lock=True)
            if expect_active is not ANY_ACTIVE:
                now = self._active_params(conn, rig_row.id).get((kind, i), (None, None))[0]
                if now != expect_active:
                    cur = self._version_by_id(conn, now) if now is not None else None
                    raise StaleActiveError(kind, i, expect_active, cur)
            v_id = self._add_version_tx(conn, events, rig_row, kind, i, p, q, source_recording,
                                        author, note, activate)
            return self._version_by_id(conn, v_id)

    def add_versions(self, rig: RigRef, kind: str, params_by_index: Mapping[int, Mapping[str, Any]],
                     quality: Mapping[str, Any] | None = None, source_recording: str | None = None,
                     author: str = "", note: str = "", activate: bool = False,
                     expect_active: Mapping[int, int | None] | object = ANY_ACTIVE) -> list[CalibrationVersion]:
        """:meth:`add_version` for several targets of one kind in ONE transaction (all or nothing; a
        watcher sees them together): e.g. the time offsets of all cameras of a rig, which are
        triggered together and calibrated as one. Same checks, same numbering per target;
        ``expect_active`` ``{index: version id or None}`` for the targets to check."""
        if not isinstance(params_by_index, Mapping) or not params_by_index:
            raise StoreError("add_versions needs a non-empty mapping of target index to params")
        checked = [self._check_params(kind, index, params) for index, params in sorted(params_by_index.items())]
        q = _json(dict(quality or {}), "quality")
        if source_recording is not None and not isinstance(source_recording, str):
            raise StoreError("source_recording must be a string (recording path or id) or None")
        with self._write() as (conn, events):
            rig_row = self._rig_row(conn, rig, lock=True)
            if expect_active is not ANY_ACTIVE:
                active = self._active_params(conn, rig_row.id)
                for i, want in dict(expect_active).items():
                    now = active.get((kind, i), (None, None))[0]
                    if now != want:
                        cur = self._version_by_id(conn, now) if now is not None else None
                        raise StaleActiveError(kind, i, want, cur)
            ids = [self._add_version_tx(conn, events, rig_row, kind, i, p, q, source_recording, author, note,
                                        activate) for i, p in checked]
            return [self._version_by_id(conn, v) for v in ids]

    def _add_version_tx(self, conn: Connection, events: list[Event], rig_row, kind: str, index: int,
                        params: dict, quality: dict, source_recording: str | None, author: str, note: str,
                        activate: bool) -> int:
        cv = s.calibration_versions
        active = self._active_params(conn, rig_row.id)
        current = self._compose(rig_row.base_doc, active)
        rf.apply_fields(current, params)  # refuses a target the rig lacks or a value that breaks it
        n = conn.execute(select(func.max(cv.c.number)).where(and_(
            cv.c.rig_id == rig_row.id, cv.c.kind == kind, cv.c.target_index == index))).scalar()
        number = int(n or 0) + 1
        v_id = int(conn.execute(insert(cv).values(
            rig_id=rig_row.id, kind=kind, target_index=index, number=number, params=params, quality=quality,
            source_recording=source_recording, author=str(author), note=str(note), created_utc=_now(),
        )).inserted_primary_key[0])
        self._audit(conn, author, "add_version", rig_row.id, v_id,
                    {"kind": kind, "index": index, "number": number, "note": note})
        if activate:
            self._activate_tx(conn, events, rig_row, v_id, author)
        return v_id

    def _activate_tx(self, conn: Connection, events: list[Event], rig_row, version_id: int, author: str) -> bool:
        av = s.active_versions
        v = self._version_by_id(conn, version_id)
        if v.rig_id != rig_row.id:
            raise StoreError(f"version {version_id} belongs to another rig")
        if v.active:
            return False
        active = self._active_params(conn, rig_row.id)
        previous = active.get((v.kind, v.index), (None, None))[0]
        active[(v.kind, v.index)] = (v.id, v.params)
        self._compose(rig_row.base_doc, active)  # the rig with it must be valid
        target = and_(av.c.rig_id == rig_row.id, av.c.kind == v.kind, av.c.target_index == v.index)
        conn.execute(delete(av).where(target))
        conn.execute(insert(av).values(rig_id=rig_row.id, kind=v.kind, target_index=v.index, version_id=v.id,
                                       activated_utc=_now(), activated_by=str(author)))
        conn.execute(update(s.rigs).where(s.rigs.c.id == rig_row.id)
                     .values(generation=s.rigs.c.generation + 1))
        self._audit(conn, author, "activate", rig_row.id, v.id,
                    {"kind": v.kind, "index": v.index, "number": v.number, "previous_version_id": previous})
        events.append((rig_row.id, v.kind, v.index, v.id))
        return True

    def activate(self, version_id: int | CalibrationVersion, author: str = "") -> CalibrationVersion:
        """Make this version the active one of its target (an older one: roll-back). Idempotent."""
        with self._write() as (conn, events):
            v = self._version_by_id(conn, version_id)
            rig_row = self._rig_row(conn, v.rig_id, lock=True)
            self._activate_tx(conn, events, rig_row, v.id, author)
            return self._version_by_id(conn, v.id)

    def deactivate(self, rig: RigRef, kind: str, index: int | None = None, author: str = "") -> bool:
        """No active version for the target any more: the base rig's values apply again.
        Returns False (and changes nothing) if none was active."""
        i = rf.normalize_index(kind, index)
        av = s.active_versions
        with self._write() as (conn, events):
            rig_row = self._rig_row(conn, rig, lock=True)
            active = self._active_params(conn, rig_row.id)
            if (kind, i) not in active:
                return False
            previous = active.pop((kind, i))[0]
            self._compose(rig_row.base_doc, active)
            conn.execute(delete(av).where(and_(av.c.rig_id == rig_row.id, av.c.kind == kind,
                                               av.c.target_index == i)))
            conn.execute(update(s.rigs).where(s.rigs.c.id == rig_row.id)
                         .values(generation=s.rigs.c.generation + 1))
            self._audit(conn, author, "deactivate", rig_row.id, previous, {"kind": kind, "index": i})
            events.append((rig_row.id, kind, i, None))
            return True

    def active(self, rig: RigRef, kind: str, index: int | None = None) -> CalibrationVersion | None:
        i = rf.normalize_index(kind, index)
        av = s.active_versions
        with self._read() as conn:
            rig_row = self._rig_row(conn, rig)
            vid = conn.execute(select(av.c.version_id).where(and_(
                av.c.rig_id == rig_row.id, av.c.kind == kind, av.c.target_index == i))).scalar_one_or_none()
            return None if vid is None else self._version_by_id(conn, int(vid))

    def history(self, rig: RigRef, kind: str | None = None, index: int | None = None) -> list[CalibrationVersion]:
        """Versions of the rig (optionally one kind / one target), ordered by kind, index, number."""
        cv = s.calibration_versions
        with self._read() as conn:
            rig_row = self._rig_row(conn, rig)
            q = self._version_select().where(cv.c.rig_id == rig_row.id)
            if kind is not None:
                rf.kind_spec(kind)
                q = q.where(cv.c.kind == kind)
            if index is not None:
                q = q.where(cv.c.target_index == index)
            q = q.order_by(cv.c.kind, cv.c.target_index, cv.c.number)
            return [self._version(r) for r in conn.execute(q)]

    def get_version(self, version_id: int) -> CalibrationVersion:
        with self._read() as conn:
            return self._version_by_id(conn, version_id)

    def diff(self, version_a: int | CalibrationVersion, version_b: int | CalibrationVersion) -> list[dict[str, Any]]:
        """Field-by-field change from ``version_a`` (old) to ``version_b`` (new) of the same target
        (:func:`rig.fields.diff_fields`: values, max |change|, rotation angles in degrees)."""
        with self._read() as conn:
            a, b = self._version_by_id(conn, version_a), self._version_by_id(conn, version_b)
        if (a.kind, a.index) != (b.kind, b.index):
            raise StoreError(f"cannot diff versions of different targets ({a.kind}[{a.index}] vs {b.kind}[{b.index}])")
        return rf.diff_fields(a.params, b.params)

    def active_rig_doc(self, rig: RigRef) -> dict:
        """The base rig with every active version applied (validated)."""
        return self.active_rig_state(rig)[1]

    def active_snapshot(self, rig: RigRef) -> tuple[int, dict, dict[tuple[str, int], int]]:
        """``(generation, active rig document, {(kind, index): active version id})`` in one snapshot."""
        with self._read() as conn:
            rig_row = self._rig_row(conn, rig)
            active = self._active_params(conn, rig_row.id)
            return (int(rig_row.generation), self._compose(rig_row.base_doc, active),
                    {k: v[0] for k, v in active.items()})

    def active_rig_state(self, rig: RigRef) -> tuple[int, dict]:
        """``(generation, active rig document)`` read in one snapshot."""
        with self._read() as conn:
            rig_row = self._rig_row(conn, rig)
            return int(rig_row.generation), self._compose(rig_row.base_doc, self._active_params(conn, rig_row.id))

    # ------------------------------------------------------------------ import / export
    def export_rig(self, rig: RigRef, path: str | os.PathLike, author: str = "") -> Path:
        """Write the active rig document to ``path`` atomically (temporary file, fsync, rename)."""
        info = self.get_rig(rig)
        gen, doc = self.active_rig_state(info.id)
        p = Path(path)
        if not p.parent.is_dir():
            raise StoreError(f"cannot export to {p}: folder {p.parent} does not exist")
        write_rig_doc(doc, p)
        with self._write() as (conn, _):
            self._audit(conn, author, "export", info.id, None, {"path": str(p.resolve()), "generation": gen})
        return p

    def import_rig(self, path_or_doc: str | os.PathLike | Mapping[str, Any], name: str | None = None,
                   author: str = "", note: str = "") -> ImportResult:
        """Import a rig document (file or dict) under ``name`` (default: the document's name).

        A new name creates the rig with the document as its base. For an existing rig, every
        target whose calibration fields differ from the active rig document gets a new, activated
        version, so exporting afterwards gives the imported document back. Fields outside the
        calibration kinds (marker model, image size, filter tuning, extra fields) cannot be versioned:
        if they differ the import is refused, naming them. One transaction: all or nothing.
        """
        if isinstance(path_or_doc, Mapping):
            doc, origin = _json(dict(path_or_doc), "document"), "(document)"
            parse_rig(doc)
        else:
            doc, origin = load_rig(path_or_doc).raw, str(Path(path_or_doc).resolve())
            doc = _json(doc, "document")
        name = name if name is not None else doc.get("name")
        if not isinstance(name, str) or not name.strip():
            raise StoreError("import needs a rig name (the document has none)")
        created: list[int] = []
        with self._write() as (conn, events):
            existing = conn.execute(select(s.rigs.c.id).where(s.rigs.c.name == name)).scalar_one_or_none()
            if existing is None:
                rig_id = self._add_rig_tx(conn, name, doc, author, action="import",
                                          detail={"origin": origin, "created": True, "note": note})
                return ImportResult(rig=self._rig_info(self._rig_row(conn, rig_id)), created_rig=True, versions=())
            rig_row = self._rig_row(conn, existing, lock=True)
            current = self._compose(rig_row.base_doc, self._active_params(conn, rig_row.id))
            _check_only_calibration_differs(current, doc, name)
            for kind, index in rf.targets(doc):
                new = rf.extract_fields(doc, kind, index)
                if new and new != rf.extract_fields(current, kind, index):  # ({}: an optional field unset)
                    created.append(self._add_version_tx(
                        conn, events, rig_row, kind, index, new, {"imported_from": origin}, None, author,
                        note or f"imported from {origin}", activate=True))
            self._audit(conn, author, "import", rig_row.id, None,
                        {"origin": origin, "created": False, "version_ids": created, "note": note})
            versions = tuple(self._version_by_id(conn, v) for v in created)
            return ImportResult(rig=self._rig_info(self._rig_row(conn, rig_row.id)), created_rig=False,
                                versions=versions)

    # ------------------------------------------------------------------ audit
    def audit(self, rig: RigRef | None = None, limit: int | None = None) -> list[AuditEntry]:
        """Audit entries (oldest first), of one rig or all; ``limit`` keeps the newest ``limit``."""
        a = s.audit_log
        with self._read() as conn:
            q = select(a)
            if rig is not None:
                q = q.where(a.c.rig_id == self._rig_row(conn, rig).id)
            q = q.order_by(a.c.id.desc())
            if limit is not None:
                q = q.limit(int(limit))
            rows = list(conn.execute(q))
        return [audit_entry(r) for r in reversed(rows)]

    # ------------------------------------------------------------------ recordings
    def add_recording(self, path: str | os.PathLike, sidecar: Mapping[str, Any], author: str = "") -> Recording:
        """Index a recording by its (absolute) path with its ``oitrack.recording/1`` sidecar;
        indexing the same path again updates the entry (e.g. once the recording is complete)."""
        side = _check_sidecar(sidecar)
        key = str(Path(path).expanduser().resolve())
        rig = side.get("rig")
        values = dict(source=side["source"], rig_name=rig.get("name") if isinstance(rig, dict) else None,
                      start_time_utc=_parse_utc(side["start_time_utc"]), byte_count=side["byte_count"],
                      sha256=side["sha256"].lower(), complete=side["complete"], sidecar=side)
        r = s.recordings
        with self._write() as (conn, _):
            rid = conn.execute(select(r.c.id).where(r.c.path == key)).scalar_one_or_none()
            if rid is None:
                rid = conn.execute(insert(r).values(path=key, added_utc=_now(), **values)).inserted_primary_key[0]
                action = "add_recording"
            else:
                conn.execute(update(r).where(r.c.id == rid).values(**values))
                action = "update_recording"
            self._audit(conn, author, action, None, None, {"recording_id": int(rid), "path": key})
            return self._recording(conn.execute(select(r).where(r.c.id == rid)).one())

    @staticmethod
    def _recording(row) -> Recording:
        return Recording(id=row.id, path=row.path, source=row.source, rig_name=row.rig_name,
                         start_time_utc=row.start_time_utc, byte_count=int(row.byte_count), sha256=row.sha256,
                         complete=bool(row.complete), sidecar=copy.deepcopy(row.sidecar), added_utc=row.added_utc)

    def list_recordings(self, rig_name: str | None = None) -> list[Recording]:
        r = s.recordings
        q = select(r)
        if rig_name is not None:
            q = q.where(r.c.rig_name == rig_name)
        with self._read() as conn:
            return [self._recording(x) for x in conn.execute(q.order_by(r.c.start_time_utc, r.c.id))]

    def get_recording(self, recording_id: int | str) -> Recording:
        """By id, or by path."""
        r = s.recordings
        if isinstance(recording_id, int) and not isinstance(recording_id, bool):
            cond = r.c.id == recording_id
        else:
            cond = r.c.path == str(Path(recording_id).expanduser().resolve())
        with self._read() as conn:
            row = conn.execute(select(r).where(cond)).one_or_none()
        if row is None:
            raise NotFoundError(f"no recording {recording_id!r}")
        return self._recording(row)

    # ------------------------------------------------------------------ watching
    def watch(self, rig: RigRef, **options):
        """A :class:`storage.watch.RigWatcher` of the rig's active calibration (LISTEN/NOTIFY on
        PostgreSQL, generation poll on SQLite); ``options``: its ``poll_s``, ``ping_s``, ..."""
        from storage.watch import RigWatcher
        return RigWatcher(self, rig, **options)


def audit_entry(r) -> AuditEntry:
    """An :class:`AuditEntry` from an ``audit_log`` row."""
    return AuditEntry(id=r.id, utc=r.utc, actor=r.actor, action=r.action, rig_id=r.rig_id,
                      version_id=r.version_id, detail=r.detail, principal_id=r.principal_id, role=r.role,
                      client=r.client, target=r.target, outcome=r.outcome)


def _parse_utc(value: str) -> datetime:
    try:
        t = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except (ValueError, AttributeError):
        raise StoreError(f"sidecar start_time_utc: not an ISO 8601 time: {value!r}") from None
    if t.tzinfo is None:
        raise StoreError(f"sidecar start_time_utc: needs an explicit UTC offset: {value!r}")
    return t.astimezone(timezone.utc)


def _check_sidecar(sidecar: Any) -> dict:
    if not isinstance(sidecar, Mapping):
        raise StoreError("sidecar must be a JSON object")
    side = _json(dict(sidecar), "sidecar")
    if side.get("schema") != RECORDING_SCHEMA:
        raise StoreError(f"sidecar schema must be {RECORDING_SCHEMA!r}, got {side.get('schema')!r}")
    for key, types, what in (("source", (str,), "a string"), ("complete", (bool,), "true or false"),
                             ("start_time_utc", (str,), "an ISO 8601 string"), ("sha256", (str,), "a hex string")):
        if key not in side:
            raise StoreError(f"sidecar {key}: missing")
        if not isinstance(side[key], types):
            raise StoreError(f"sidecar {key}: must be {what}")
    bc = side.get("byte_count")
    if isinstance(bc, bool) or not isinstance(bc, int) or bc < 0:
        raise StoreError(f"sidecar byte_count: must be a non-negative integer, got {bc!r}")
    if not re.fullmatch(r"[0-9a-fA-F]{64}", side["sha256"]):
        raise StoreError("sidecar sha256: must be 64 hex digits")
    if side.get("rig") is not None and not isinstance(side["rig"], dict):
        raise StoreError("sidecar rig: must be a rig document or null")
    _parse_utc(side["start_time_utc"])
    return side


def _diff_paths(a: Any, b: Any, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            p = f"{path}.{k}" if path else k
            out += [p] if (k in a) != (k in b) else _diff_paths(a[k], b[k], p)
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b) and \
            any(isinstance(x, dict) for x in a):
        return [q for i, (x, y) in enumerate(zip(a, b)) for q in _diff_paths(x, y, f"{path}[{i}]")]
    return [] if a == b else [path or "(document)"]


def _check_only_calibration_differs(current: dict, doc: dict, name: str) -> None:
    """Refuse an import whose non-calibration fields differ from the rig's active document."""
    probe = copy.deepcopy(current)
    try:
        for kind, index in rf.targets(doc):
            for path, value in rf.extract_fields(doc, kind, index).items():
                probe = rf.set_field(probe, path, value)
    except RigError:
        probe = None
    diffs = _diff_paths(current if probe is None else probe, doc)
    diffs = [d for d in diffs if not _is_calibration_path(d)] if probe is None else diffs
    if diffs:
        shown = ", ".join(diffs[:8]) + (f" and {len(diffs) - 8} more" if len(diffs) > 8 else "")
        raise StoreError(
            f"import into rig {name!r}: {shown} differ and are not versioned calibration fields "
            f"(kinds: {', '.join(rf.KINDS)}); import it under a new rig name instead")


def _is_calibration_path(path: str) -> bool:
    try:
        rf.classify(path)
        return True
    except RigError:
        return False


def open_store(url_or_path: str | os.PathLike) -> CalibrationStore:
    """Open (and migrate) a store: a file path or ``sqlite:///...`` URL is SQLite, a
    ``postgresql://`` (``postgresql+psycopg://``) URL PostgreSQL. Raises
    :class:`storage.errors.SchemaTooNewError` for a database written by a newer oitrack and
    :class:`storage.errors.UnavailableError` when it cannot be reached."""
    engine = make_engine(url_or_path)
    try:
        return CalibrationStore(engine)
    except BaseException:
        engine.dispose()
        raise
