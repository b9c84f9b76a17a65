"""Database engines: a file path or ``sqlite:///`` URL means SQLite; ``postgresql://`` works too.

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

PostgreSQL: nothing special here; writers lock the rig row (``SELECT ... FOR
UPDATE``) in :mod:`storage.store`, and migrations take an advisory lock. The
driver (``psycopg``) is not a dependency of oitrack yet; a clear error says so.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, NoSuchModuleError

from storage.errors import StoreError

BUSY_TIMEOUT_MS = 15000


def _json_dumps(obj) -> str:
    # Strict JSON (no NaN/Infinity: PostgreSQL's jsonb refuses them); floats repr round-trip exactly.
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


def database_url(url_or_path: str | os.PathLike) -> str:
    """A SQLAlchemy URL for a path (SQLite file) or a URL string."""
    s = os.fspath(url_or_path)
    if not s:
        raise StoreError("empty database location: give a file path or a URL")
    if "://" in s:
        return s
    if s == ":memory:":
        raise StoreError("an in-memory database is not supported (one per connection); use a temporary file")
    p = Path(s).expanduser().resolve()
    if not p.parent.is_dir():
        raise StoreError(f"cannot create the database {p}: folder {p.parent} does not exist")
    return f"sqlite:///{p}"


def make_engine(url_or_path: str | os.PathLike) -> Engine:
    url_s = database_url(url_or_path)
    try:
        url = make_url(url_s)
    except ArgumentError as e:
        raise StoreError(f"not a database URL: {url_s!r} ({e})") from None
    backend = url.get_backend_name()
    if backend not in ("sqlite", "postgresql"):
        raise StoreError(f"unsupported database {backend!r}: use a SQLite file or a postgresql:// URL")
    if backend == "sqlite":
        if url.database in (None, "", ":memory:"):
            raise StoreError("an in-memory SQLite database is not supported; use a file")
        parent = Path(url.database).expanduser().resolve().parent
        if not parent.is_dir():
            raise StoreError(f"cannot create the database {url.database}: folder {parent} does not exist")
    kwargs: dict = {"json_serializer": _json_dumps}
    if backend == "postgresql":
        kwargs["pool_pre_ping"] = True
    try:
        engine = create_engine(url, **kwargs)
    except (ModuleNotFoundError, NoSuchModuleError) as e:
        raise StoreError(f"the database driver for {backend} is not installed ({e}); "
                         "for PostgreSQL: pip install 'psycopg[binary]' and use postgresql+psycopg://") from None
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
            mode = cur.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise StoreError(f"could not switch the SQLite database to WAL mode (got {mode!r})")
            cur.execute("PRAGMA synchronous = FULL")
        finally:
            cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):  # noqa: ANN001
        write = conn.get_execution_options().get("oitrack_write", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")
