"""Ordered schema migrations, run on every open (idempotent).

``MIGRATIONS`` is a list of ``(version, name, fn(conn))``, numbered 1, 2, 3...
:func:`migrate` applies, in one write transaction per migration, each one the
database has not yet recorded in ``schema_version``; a database whose version is
newer than the newest this code knows is refused (:class:`SchemaTooNewError`),
so an old console never writes into a schema it does not understand.

Writing a migration: add ``(n + 1, "what it does", fn)`` at the end; ``fn`` uses
portable DDL (``op``-style ``ALTER TABLE ... ADD COLUMN`` through SQLAlchemy, or
table definitions frozen in the migration) and must not import the current
tables from :mod:`storage.schema` for anything it creates. Then update
:mod:`storage.schema` to the new current shape (a test compares the two).
"""
from __future__ import annotations

from datetime import datetime, timezone
from typing import Callable

from sqlalchemy import Connection, Engine, MetaData, Table, inspect, select, text
from sqlalchemy.schema import CreateColumn

from storage.errors import SchemaTooNewError, StoreError
from storage.schema import NAMING, audit_columns_v2, define_tables_v1, define_tables_v2, schema_version


def _v1_initial(conn: Connection) -> None:
    md = MetaData(naming_convention=NAMING)
    define_tables_v1(md)
    md.create_all(conn)


def _add_column(conn: Connection, table: str, column) -> None:
    """Portable ``ALTER TABLE t ADD COLUMN c`` (SQLite and PostgreSQL both take it for a nullable
    column without constraints); the column's DDL is compiled for the connection's dialect."""
    Table(table, MetaData(), column)  # binds the column to a table so that it compiles
    ddl = CreateColumn(column).compile(dialect=conn.dialect)
    conn.exec_driver_sql(f"ALTER TABLE {conn.dialect.identifier_preparer.quote(table)} ADD COLUMN {ddl}")


def _v2_access_control(conn: Connection) -> None:
    md = MetaData(naming_convention=NAMING)
    tables = define_tables_v2(md)
    md.create_all(conn, tables=list(tables.values()))
    for col in audit_columns_v2():
        _add_column(conn, "audit_log", col)


Migration = tuple[int, str, Callable[[Connection], None]]

MIGRATIONS: list[Migration] = [
    (1, "initial: rigs, calibration versions, active versions, audit log, recordings", _v1_initial),
    (2, "access control: principals, tokens; audit log with principal, role, client, target, outcome",
     _v2_access_control),
]

LATEST = MIGRATIONS[-1][0]


def _check_numbering() -> None:
    for want, (got, _, _) in enumerate(MIGRATIONS, start=1):
        if got != want:
            raise RuntimeError(f"storage.migrations: migration numbers must be 1, 2, 3...; found {got} at {want}")


_check_numbering()


def current_version(conn: Connection) -> int:
    """The newest applied migration, 0 for an empty database."""
    if not inspect(conn).has_table("schema_version"):
        return 0
    v = conn.execute(text("SELECT MAX(version) FROM schema_version")).scalar()
    return int(v or 0)


def _lock_for_migration(conn: Connection) -> None:
    # SQLite: the write transaction (BEGIN IMMEDIATE) already serialises openers.
    # PostgreSQL: DDL is transactional, but two consoles opening an empty database at
    # once would both try CREATE TABLE; a transaction-scoped advisory lock serialises them.
    if conn.dialect.name == "postgresql":
        conn.execute(text("SELECT pg_advisory_xact_lock(7419001)"))


def migrate(engine: Engine) -> int:
    """Bring the database to :data:`LATEST`, one transaction per migration; returns the version.

    The transactions are write transactions (``oitrack_write``: SQLite takes its write lock
    up front), so two processes opening a new database at once do not race."""
    while True:
        with engine.connect() as conn:
            conn = conn.execution_options(oitrack_write=True)
            with conn.begin():
                _lock_for_migration(conn)
                have = current_version(conn)
                if have > LATEST:
                    raise SchemaTooNewError(
                        f"the database schema is version {have}, newer than this oitrack knows ({LATEST}); "
                        "upgrade oitrack before opening it")
                if have == LATEST:
                    return have
                version, name, fn = MIGRATIONS[have]
                try:
                    fn(conn)
                except Exception as e:  # noqa: BLE001 - re-raised with context
                    raise StoreError(f"migration {version} ({name}) failed: {e}") from e
                conn.execute(schema_version.insert().values(
                    version=version, name=name, applied_utc=datetime.now(timezone.utc)))


def applied(engine: Engine) -> list[tuple[int, str]]:
    """``[(version, name)]`` recorded in the database."""
    with engine.connect() as conn:
        return [(int(r.version), r.name) for r in conn.execute(
            select(schema_version.c.version, schema_version.c.name).order_by(schema_version.c.version))]
