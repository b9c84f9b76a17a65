"""Database engines: a file path or ``sqlite:///`` URL means SQLite; ``postgresql://`` PostgreSQL.

Locations. :func:`database_url` turns what a user typed (``--db``, ``OITRACK_DB``) into a
SQLAlchemy URL: a path is a SQLite file (its folder must exist); ``postgresql://``,
``postgres://`` and ``postgresql+psycopg://`` are PostgreSQL through psycopg 3 (a
dependency of oitrack: the bare ``postgresql://`` would otherwise mean psycopg2, which
is not installed). :func:`check_location` validates without connecting (settings, CLI);
:func:`display_location` is the form to show or log (password hidden).

SQLite setup (per connection, in the ``connect`` event):

- ``journal_mode=WAL``: readers never block the writer and vice versa; a crash
  mid-write leaves uncommitted frames that are ignored on the next open.
- ``foreign_keys=ON`` (off by default in SQLite), ``busy_timeout`` (wait for the
  write lock instead of failing at once), ``synchronous=FULL`` (a committed
  calibration survives power loss; writes are rare, so the fsync is cheap).
- Transactions: Python's ``sqlite3`` (legacy mode) does not emit BEGIN before a
  SELECT and autocommits DDL. We switch that off (``isolation_level = None``) and
  emit BEGIN ourselves (SQLAlchemy's documented recipe): ``BEGIN IMMEDIATE`` for a
  connection with the execution option ``oitrack_write=True`` (the write lock is
  taken up front, so two writers never deadlock on a read-to-write lock upgrade,
  which busy_timeout cannot resolve), plain ``BEGIN`` (a consistent snapshot) for
  readers.

PostgreSQL setup:

- writers run in READ COMMITTED and lock the rig row (``SELECT ... FOR UPDATE``) in
  :mod:`storage.store`: after the lock every statement sees what the previous writer
  committed; readers ask for REPEATABLE READ (one snapshot for the whole read, like
  SQLite's ``BEGIN``), see :meth:`storage.store.CalibrationStore._read`;
- migrations take a transaction-scoped advisory lock (:mod:`storage.migrations`);
- ``pool_pre_ping``: a connection the server dropped (restart, failover) is replaced
  before use instead of failing the next request; ``connect_timeout`` and TCP
  keepalives bound how long a dead server or network can hold a caller (defaults
  below, overridable in the URL query, e.g. ``?connect_timeout=10``);
- ``application_name=oitrack`` (visible in ``pg_stat_activity``).
"""
from __future__ import annotations

import json
import os
import sqlite3
import time
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError, NoSuchModuleError

from storage.errors import StoreError

BUSY_TIMEOUT_MS = 15000

# libpq connection parameters for PostgreSQL unless the URL gives them (seconds)
PG_CONNECT_DEFAULTS = {"connect_timeout": "5", "keepalives": "1", "keepalives_idle": "5",
                       "keepalives_interval": "2", "keepalives_count": "3", "application_name": "oitrack"}

_PG_SCHEMES = ("postgresql", "postgres", "postgresql+psycopg")


def _json_dumps(obj) -> str:
    # Strict JSON (no NaN/Infinity: PostgreSQL's jsonb refuses them); floats repr round-trip exactly.
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def is_url(location: str | os.PathLike) -> bool:
    """A database URL (``scheme://...``) rather than a file path."""
    return "://" in os.fspath(location)


def _parse(url_s: str) -> URL:
    scheme = url_s.split("://", 1)[0].lower()
    if scheme in ("postgres", "postgresql"):  # psycopg 3 is what oitrack installs
        url_s = "postgresql+psycopg://" + url_s.split("://", 1)[1]
    try:
        url = make_url(url_s)
    except ArgumentError as e:
        raise StoreError(f"not a database URL: {display_location(url_s)!r} ({e})") from None
    backend = url.get_backend_name()
    if backend not in ("sqlite", "postgresql"):
        raise StoreError(f"unsupported database {backend!r}: use a SQLite file or a postgresql:// URL")
    if backend == "postgresql":
        if url.get_driver_name() != "psycopg":
            raise StoreError(f"PostgreSQL through {url.get_driver_name()!r} is not supported: "
                             "use postgresql:// or postgresql+psycopg:// (psycopg 3)")
        if not url.database:
            raise StoreError("a PostgreSQL URL needs a database name: postgresql://user@host:port/DBNAME")
    return url


def database_url(url_or_path: str | os.PathLike) -> str:
    """A SQLAlchemy URL for a path (SQLite file) or a URL string (checked, not connected)."""
    return _render(_location(url_or_path))


def _render(url: URL) -> str:
    return url.render_as_string(hide_password=False)


def _location(url_or_path: str | os.PathLike) -> URL:
    s = os.fspath(url_or_path).strip()
    if not s:
        raise StoreError("empty database location: give a file path or a URL")
    if s == ":memory:":
        raise StoreError("an in-memory database is not supported (one per connection); use a temporary file")
    if is_url(s):
        url = _parse(s)
        if url.get_backend_name() == "sqlite":
            if url.database in (None, "", ":memory:"):
                raise StoreError("an in-memory SQLite database is not supported; use a file")
            _check_sqlite_file(Path(url.database))
        return url
    p = Path(s).expanduser().resolve()
    _check_sqlite_file(p)
    return make_url(f"sqlite:///{p}")


def _check_sqlite_file(p: Path) -> None:
    p = p.expanduser().resolve()
    if not p.parent.is_dir():
        raise StoreError(f"cannot create the database {p}: folder {p.parent} does not exist")
    if p.is_dir():
        raise StoreError(f"the database {p} is a folder, not a file")


def check_location(url_or_path: str | os.PathLike) -> str:
    """Validate a database location without connecting; returns it normalised (a URL)."""
    return database_url(url_or_path)


def backend_of(url_or_path: str | os.PathLike) -> str:
    """``"sqlite"`` or ``"postgresql"``."""
    return _location(url_or_path).get_backend_name()


def display_location(url_or_path: str | os.PathLike) -> str:
    """The location as it may be shown or logged: a path as given, a URL with its password hidden."""
    s = os.fspath(url_or_path)
    if not is_url(s):
        return s
    try:
        return make_url(s).render_as_string(hide_password=True)
    except ArgumentError:
        return s.split("://", 1)[0] + "://(unparsable URL)"


def make_engine(url_or_path: str | os.PathLike) -> Engine:
    url = _location(url_or_path)
    backend = url.get_backend_name()
    kwargs: dict = {"json_serializer": _json_dumps}
    if backend == "postgresql":
        query = dict(url.query)
        for k, v in PG_CONNECT_DEFAULTS.items():
            query.setdefault(k, v)
        url = url.set(query=query)
        kwargs["pool_pre_ping"] = True
    try:
        engine = create_engine(url, **kwargs)
    except (ModuleNotFoundError, NoSuchModuleError) as e:
        raise StoreError(f"the database driver for {backend} is not installed ({e}); "
                         "for PostgreSQL: pip install 'psycopg[binary]'") from None
    if backend == "sqlite":
        _setup_sqlite(engine)
    return engine


def _setup_sqlite(engine: Engine) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):  # noqa: ANN001
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (see module docstring)
        cur = dbapi_conn.cursor()
        try:
            cur.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
            cur.execute("PRAGMA foreign_keys = ON")
            # switching a new file to WAL takes an exclusive lock, and SQLite answers "database is
            # locked" at once (no busy handler) to a connection that would deadlock waiting for it:
            # consoles opening a new database together retry, within the busy timeout
            deadline = time.monotonic() + BUSY_TIMEOUT_MS / 1000.0
            while True:
                try:
                    mode = cur.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                    break
                except sqlite3.OperationalError as e:
                    if "locked" not in str(e) or time.monotonic() > deadline:
                        raise
                    time.sleep(0.005)
            if str(mode).lower() != "wal":
                raise StoreError(f"could not switch the SQLite database to WAL mode (got {mode!r})")
            cur.execute("PRAGMA synchronous = FULL")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):  # noqa: ANN001
        write = conn.get_execution_options().get("oitrack_write", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")
