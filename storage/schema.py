"""The current database schema (SQLAlchemy Core), used by the queries in :mod:`storage.store`.

Portable SQL only: the same tables work on SQLite and PostgreSQL. JSON columns are
``JSON`` (``JSONB`` on PostgreSQL); times are :class:`UTCDateTime` (``timestamptz`` on
PostgreSQL, ISO text on SQLite, always an aware UTC ``datetime`` in Python).

Tables:

- ``schema_version(version PK, name, applied_utc)``: one row per applied migration.
- ``rigs(id PK, name UNIQUE, base_doc JSON, created_utc, generation)``: ``generation``
  counts activation changes (the cheap poll for "a new calibration is active").
- ``calibration_versions(id PK, rig_id FK, kind, target_index, number, params JSON,
  quality JSON, source_recording, author, note, created_utc)``,
  ``UNIQUE(rig_id, kind, target_index, number)`` (numbering 1, 2, 3 per target).
- ``active_versions(rig_id, kind, target_index) PK -> version_id``: at most one active
  version per target by the primary key; a composite foreign key to
  ``calibration_versions(id, rig_id, kind, target_index)`` makes it impossible to
  activate a version under another target.
- ``audit_log(id PK, utc, actor, action, rig_id FK NULL, version_id NULL, detail JSON)``.
- ``recordings(id PK, path UNIQUE, source, rig_name, start_time_utc, byte_count,
  sha256, complete, sidecar JSON, added_utc)``.

Migration 2 (access control, :mod:`storage.auth`):

- ``principals(id PK, name UNIQUE, role, created_utc, created_by, disabled_utc NULL)``:
  who may use the console, with one role (viewer < operator < calibrator < admin).
- ``tokens(id PK, principal_id FK, kind, label, lookup_key UNIQUE, created_utc, created_by,
  expires_utc NULL, revoked_utc NULL, used_utc NULL, last_used_utc NULL)``: API tokens,
  browser sessions and one-time login codes. Only ``lookup_key`` = HMAC-SHA256(key, secret)
  is stored, never the secret.
- ``audit_log`` gains ``principal_id, role, client, target, outcome`` (NULL on rows written
  before, and on the store's own rows from the command line).

This module describes the schema at the newest migration; :mod:`storage.migrations`
creates it step by step (its definitions are frozen per migration), and a test checks
that both agree.
"""
from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Column,
    DateTime,
    ForeignKey,
    ForeignKeyConstraint,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.types import TypeDecorator


class UTCDateTime(TypeDecorator):
    """Aware UTC datetimes: ``timestamptz`` on PostgreSQL; naive-UTC text on SQLite."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if not isinstance(value, datetime):
            raise TypeError(f"expected a datetime, got {type(value).__name__}")
        if value.tzinfo is None:
            raise ValueError("naive datetime: give times in UTC with tzinfo")
        value = value.astimezone(timezone.utc)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        if isinstance(value, str):  # defensive: raw text from another writer
            value = datetime.fromisoformat(value)
        return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


JSONDoc = JSON().with_variant(JSONB(), "postgresql")

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "fk": "fk_%(table_name)s_%(column_0_N_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def define_tables_v1(metadata: MetaData) -> dict[str, Table]:
    """The tables of migration 1 (frozen: later migrations alter, they do not edit this)."""
    t: dict[str, Table] = {}
    t["schema_version"] = Table(
        "schema_version", metadata,
        Column("version", Integer, primary_key=True, autoincrement=False),
        Column("name", String(200), nullable=False),
        Column("applied_utc", UTCDateTime, nullable=False),
    )
    t["rigs"] = Table(
        "rigs", metadata,
        Column("id", Integer, primary_key=True),
        Column("name", String(200), nullable=False, unique=True),
        Column("base_doc", JSONDoc, nullable=False),
        Column("created_utc", UTCDateTime, nullable=False),
        Column("generation", BigInteger, nullable=False, server_default="0"),
    )
    t["calibration_versions"] = Table(
        "calibration_versions", metadata,
        Column("id", Integer, primary_key=True),
        Column("rig_id", Integer, ForeignKey("rigs.id", ondelete="CASCADE"), nullable=False),
        Column("kind", String(40), nullable=False),
        Column("target_index", Integer, nullable=False),
        Column("number", Integer, nullable=False),
        Column("params", JSONDoc, nullable=False),
        Column("quality", JSONDoc, nullable=False),
        Column("source_recording", Text, nullable=True),
        Column("author", String(200), nullable=False),
        Column("note", Text, nullable=False),
        Column("created_utc", UTCDateTime, nullable=False),
        UniqueConstraint("rig_id", "kind", "target_index", "number"),
        UniqueConstraint("id", "rig_id", "kind", "target_index"),  # target of the composite FK below
    )
    t["active_versions"] = Table(
        "active_versions", metadata,
        Column("rig_id", Integer, ForeignKey("rigs.id", ondelete="CASCADE"), primary_key=True),
        Column("kind", String(40), primary_key=True),
        Column("target_index", Integer, primary_key=True),
        Column("version_id", Integer, nullable=False),
        Column("activated_utc", UTCDateTime, nullable=False),
        Column("activated_by", String(200), nullable=False),
        ForeignKeyConstraint(
            ["version_id", "rig_id", "kind", "target_index"],
            ["calibration_versions.id", "calibration_versions.rig_id",
             "calibration_versions.kind", "calibration_versions.target_index"],
            name="fk_active_versions_version",
        ),
    )
    t["audit_log"] = Table(
        "audit_log", metadata,
        Column("id", Integer, primary_key=True),
        Column("utc", UTCDateTime, nullable=False),
        Column("actor", String(200), nullable=False),
        Column("action", String(40), nullable=False),
        Column("rig_id", Integer, ForeignKey("rigs.id", ondelete="SET NULL"), nullable=True),
        Column("version_id", Integer, nullable=True),
        Column("detail", JSONDoc, nullable=False),
        Index("ix_audit_log_rig_id_id", "rig_id", "id"),
    )
    t["recordings"] = Table(
        "recordings", metadata,
        Column("id", Integer, primary_key=True),
        Column("path", Text, nullable=False, unique=True),
        Column("source", Text, nullable=False),
        Column("rig_name", String(200), nullable=True),
        Column("start_time_utc", UTCDateTime, nullable=True),
        Column("byte_count", BigInteger, nullable=False),
        Column("sha256", String(64), nullable=False),
        Column("complete", Boolean, nullable=False),
        Column("sidecar", JSONDoc, nullable=False),
        Column("added_utc", UTCDateTime, nullable=False),
    )
    return t


def define_tables_v2(metadata: MetaData) -> dict[str, Table]:
    """The new tables of migration 2 (frozen)."""
    t: dict[str, Table] = {}
    t["principals"] = Table(
        "principals", metadata,
        Column("id", Integer, primary_key=True),
        Column("name", String(100), nullable=False, unique=True),
        Column("role", String(20), nullable=False),
        Column("created_utc", UTCDateTime, nullable=False),
        Column("created_by", String(200), nullable=False),
        Column("disabled_utc", UTCDateTime, nullable=True),
    )
    t["tokens"] = Table(
        "tokens", metadata,
        Column("id", Integer, primary_key=True),
        Column("principal_id", Integer, ForeignKey("principals.id", ondelete="CASCADE"), nullable=False),
        Column("kind", String(10), nullable=False),  # api, session, login
        Column("label", String(100), nullable=False),
        Column("lookup_key", String(64), nullable=False, unique=True),
        Column("created_utc", UTCDateTime, nullable=False),
        Column("created_by", String(200), nullable=False),
        Column("expires_utc", UTCDateTime, nullable=True),
        Column("revoked_utc", UTCDateTime, nullable=True),
        Column("used_utc", UTCDateTime, nullable=True),
        Column("last_used_utc", UTCDateTime, nullable=True),
        Index("ix_tokens_principal_id", "principal_id"),
    )
    return t


def audit_columns_v2() -> list[Column]:
    """Columns migration 2 adds to ``audit_log`` (frozen; all nullable: older rows have none)."""
    return [
        Column("principal_id", Integer, nullable=True),
        Column("role", String(20), nullable=True),
        Column("client", String(100), nullable=True),
        Column("target", Text, nullable=True),
        Column("outcome", String(200), nullable=True),
    ]


# The current schema (= after the newest migration).
metadata = MetaData(naming_convention=NAMING)
_t = define_tables_v1(metadata)
for _c in audit_columns_v2():
    _t["audit_log"].append_column(_c)
_t.update(define_tables_v2(metadata))
schema_version = _t["schema_version"]
rigs = _t["rigs"]
calibration_versions = _t["calibration_versions"]
active_versions = _t["active_versions"]
audit_log = _t["audit_log"]
recordings = _t["recordings"]
principals = _t["principals"]
tokens = _t["tokens"]
