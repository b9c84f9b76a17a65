"""Principals, credentials and the request audit log (the tables of migration 2).

Model. A *principal* is a person or a program with one role, ``viewer < operator <
calibrator < admin`` (:class:`Role`). It holds credentials of three kinds:

- ``api``: a bearer token for API clients (``oitrack token create``), optional expiry;
- ``session``: the secret of a browser's session cookie, made at sign-in, expiring;
- ``login``: a one-time code (the link ``oitrack serve`` prints), consumed at sign-in.

Secrets. Every secret is ``secrets.token_urlsafe(32)`` (256 random bits) with a kind prefix
(``oit_``, ``ois_``, ``oil_``). Only its lookup key ``HMAC-SHA256(key, secret)`` is stored, so
the database alone (a calibration file people copy around) holds nothing that signs in, and a
lookup is one indexed equality on a keyed digest (no timing side channel on the secret). A
slow password hash (argon2, scrypt) buys nothing for 256-bit random secrets and would cost
milliseconds per request; there are no passwords. The HMAC key is 32 random bytes in a file
beside the SQLite database (``<db>.auth-key``, mode 0600, :func:`load_or_create_key`); losing
it invalidates every credential (create new tokens), copying the database without it leaks none.

Audit. Token changes write an ``audit_log`` row in the same transaction; requests to the
console write one row each (:meth:`AuthStore.audit_request`) with principal, role, client
address, action, target and outcome. Portable SQLAlchemy Core only (SQLite and PostgreSQL).
"""
from __future__ import annotations

import enum
import hashlib
import hmac
import os
import re
import secrets
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any, Iterator, Mapping

from sqlalchemy import Connection, Engine, and_, insert, or_, select, update

from storage import schema as s
from storage.engine import make_engine
from storage.errors import NotFoundError, StoreError
from storage.migrations import migrate
from storage.models import AuditEntry, _Record
from storage.store import audit_entry

KEY_BYTES = 32
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@+-]{0,99}$")
PREFIX = {"api": "oit_", "session": "ois_", "login": "oil_"}
KINDS = tuple(PREFIX)


class Role(enum.IntEnum):
    """Roles in increasing power; each includes what the ones below may do."""

    viewer = 1  # pose, status, history, plots, 3D view, wizard progress
    operator = 2  # + device, filter, scenario, recordings, replay
    calibrator = 3  # + wizards (start, compute, accept, reject), activate a version, import a rig
    admin = 4  # + tokens, principals, audit log

    @classmethod
    def parse(cls, value: "str | Role") -> "Role":
        if isinstance(value, Role):
            return value
        try:
            return cls[str(value).strip().lower()]
        except KeyError:
            raise StoreError(f"unknown role {value!r}; choose one of {', '.join(r.name for r in cls)}") from None


def _now() -> datetime:
    return datetime.now(timezone.utc)


@dataclass(frozen=True)
class Credential(_Record):
    """A verified credential: who (principal) and through which token."""

    principal_id: int
    name: str
    role: Role
    token_id: int
    kind: str
    expires_utc: datetime | None

    def to_dict(self) -> dict[str, Any]:
        d = super().to_dict()
        d["role"] = self.role.name
        return d


@dataclass(frozen=True)
class TokenInfo(_Record):
    """A token as listed (never with its secret)."""

    id: int
    principal: str
    role: str
    kind: str
    label: str
    created_utc: datetime
    created_by: str
    expires_utc: datetime | None
    revoked_utc: datetime | None
    used_utc: datetime | None
    last_used_utc: datetime | None

    @property
    def valid(self) -> bool:
        return self.revoked_utc is None and self.used_utc is None and (
            self.expires_utc is None or self.expires_utc > _now())


@dataclass(frozen=True)
class PrincipalInfo(_Record):
    id: int
    name: str
    role: str
    created_utc: datetime
    created_by: str
    disabled_utc: datetime | None


def key_file_for(db: str | os.PathLike) -> Path:
    """Where the HMAC key of a SQLite database lives: ``<db>.auth-key`` beside it."""
    return Path(f"{Path(db).expanduser().resolve()}.auth-key")


def load_or_create_key(path: str | os.PathLike) -> bytes:
    """The 32-byte HMAC key in ``path``, created (mode 0600, exclusive create) when missing."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        data = p.read_bytes()
        if len(data) != KEY_BYTES:
            raise StoreError(f"auth key file {p} is damaged ({len(data)} bytes, expected {KEY_BYTES}); "
                             "remove it and create new tokens") from None
        return data
    key = secrets.token_bytes(KEY_BYTES)
    try:
        os.write(fd, key)
        os.fsync(fd)
    finally:
        os.close(fd)
    return key


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise StoreError(f"principal name {name!r}: 1-100 letters, digits or _.@+- (starting with a letter or digit)")
    return name


class AuthStore:
    """Principals, tokens and request audit rows on a store's engine (migrated on open)."""

    def __init__(self, engine: Engine, key: bytes):
        if not isinstance(key, bytes) or len(key) < 16:
            raise StoreError("the auth key must be at least 16 random bytes")
        self.engine = engine
        self._key = key
        self.schema_version = migrate(engine)

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> "AuthStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def _read(self) -> Iterator[Connection]:
        with self.engine.connect() as conn, conn.begin():
            yield conn

    @contextmanager
    def _write(self) -> Iterator[Connection]:
        with self.engine.connect() as conn:
            conn.execution_options(oitrack_write=True)
            with conn.begin():
                yield conn

    def lookup_key(self, secret: str) -> str:
        return hmac.new(self._key, secret.encode("utf-8"), hashlib.sha256).hexdigest()

    @staticmethod
    def _audit(conn: Connection, actor: str, action: str, target: str, detail: Mapping[str, Any] | None = None,
               *, principal_id: int | None = None, role: str | None = None, client: str | None = None,
               outcome: str = "ok") -> None:
        conn.execute(insert(s.audit_log).values(
            utc=_now(), actor=str(actor)[:200], action=action[:40], rig_id=None, version_id=None,
            detail=dict(detail or {}), principal_id=principal_id, role=role, client=client,
            target=target, outcome=outcome[:200]))

    # ------------------------------------------------------------------ principals
    def _principal_row(self, conn: Connection, name: str):
        return conn.execute(select(s.principals).where(s.principals.c.name == name)).one_or_none()

    def ensure_principal(self, name: str, role: str | Role | None, by: str) -> PrincipalInfo:
        """The principal ``name``; created with ``role`` if missing. An existing principal keeps its
        role: asking for another one is refused (roles are not changed as a side effect)."""
        with self._write() as conn:
            return self._ensure_principal_tx(conn, name, role, by)

    def _ensure_principal_tx(self, conn: Connection, name: str, role, by: str) -> PrincipalInfo:
        check_name(name)
        row = self._principal_row(conn, name)
        if row is not None:
            if role is not None and Role.parse(role).name != row.role:
                raise StoreError(f"principal {name!r} exists with role {row.role}, not {Role.parse(role).name} "
                                 f"(a role is not changed by creating a token; use --role {row.role} or omit it)")
            if row.disabled_utc is not None:
                raise StoreError(f"principal {name!r} is disabled")
            return self._principal(row)
        if role is None:
            raise StoreError(f"no principal {name!r}: give --role to create it")
        r = Role.parse(role)
        pid = conn.execute(insert(s.principals).values(
            name=name, role=r.name, created_utc=_now(), created_by=str(by)[:200])).inserted_primary_key[0]
        self._audit(conn, by, "create_principal", name, {"role": r.name})
        return self._principal(conn.execute(select(s.principals).where(s.principals.c.id == pid)).one())

    @staticmethod
    def _principal(row) -> PrincipalInfo:
        return PrincipalInfo(id=row.id, name=row.name, role=row.role, created_utc=row.created_utc,
                             created_by=row.created_by, disabled_utc=row.disabled_utc)

    def list_principals(self) -> list[PrincipalInfo]:
        with self._read() as conn:
            return [self._principal(r) for r in conn.execute(select(s.principals).order_by(s.principals.c.id))]

    # ------------------------------------------------------------------ tokens
    def create_token(self, name: str, role: str | Role | None = None, *, kind: str = "api", label: str = "",
                     expires_s: float | None = None, by: str = "") -> tuple[str, TokenInfo]:
        """A new credential of ``kind`` for principal ``name`` (created with ``role`` if missing).
        Returns ``(secret, info)``: the secret is shown this once and stored only as its HMAC."""
        if kind not in KINDS:
            raise StoreError(f"token kind must be one of {', '.join(KINDS)}, got {kind!r}")
        if expires_s is not None and not (expires_s > 0):
            raise StoreError(f"a token's lifetime must be positive, got {expires_s!r} s")
        secret = PREFIX[kind] + secrets.token_urlsafe(32)
        now = _now()
        with self._write() as conn:
            p = self._ensure_principal_tx(conn, name, role, by)
            tid = conn.execute(insert(s.tokens).values(
                principal_id=p.id, kind=kind, label=str(label)[:100], lookup_key=self.lookup_key(secret),
                created_utc=now, created_by=str(by)[:200],
                expires_utc=now + timedelta(seconds=expires_s) if expires_s is not None else None,
            )).inserted_primary_key[0]
            if kind != "session":  # sessions are audited as sign-ins by the console
                self._audit(conn, by, "create_token", f"token {tid} of {name}",
                            {"kind": kind, "label": label, "role": p.role, "token_id": int(tid),
                             "expires_s": expires_s})
            info = self._token_info(conn, int(tid))
        return secret, info

    def _token_select(self):
        t, p = s.tokens, s.principals
        return select(t, p.c.name.label("principal"), p.c.role, p.c.disabled_utc).select_from(
            t.join(p, p.c.id == t.c.principal_id))

    def _token_info(self, conn: Connection, token_id: int) -> TokenInfo:
        row = conn.execute(self._token_select().where(s.tokens.c.id == token_id)).one_or_none()
        if row is None:
            raise NotFoundError(f"no token {token_id}")
        return self._info(row)

    @staticmethod
    def _info(row) -> TokenInfo:
        return TokenInfo(id=row.id, principal=row.principal, role=row.role, kind=row.kind, label=row.label,
                         created_utc=row.created_utc, created_by=row.created_by, expires_utc=row.expires_utc,
                         revoked_utc=row.revoked_utc, used_utc=row.used_utc, last_used_utc=row.last_used_utc)

    def list_tokens(self, *, kinds: tuple[str, ...] = ("api",), include_invalid: bool = False,
                    principal: str | None = None) -> list[TokenInfo]:
        q = self._token_select().where(s.tokens.c.kind.in_(kinds)).order_by(s.tokens.c.id)
        if principal is not None:
            q = q.where(s.principals.c.name == principal)
        with self._read() as conn:
            out = [self._info(r) for r in conn.execute(q)]
        return out if include_invalid else [t for t in out if t.valid]

    def get_token(self, token_id: int) -> TokenInfo:
        with self._read() as conn:
            return self._token_info(conn, int(token_id))

    def verify(self, secret: str, kinds: tuple[str, ...] = ("api", "session")) -> Credential | None:
        """The credential a secret stands for, or None (unknown, wrong kind, revoked, expired,
        consumed, principal disabled). One indexed read."""
        if not isinstance(secret, str) or not 8 <= len(secret) <= 200:
            return None
        with self._read() as conn:
            row = conn.execute(self._token_select().where(s.tokens.c.lookup_key == self.lookup_key(secret))
                               ).one_or_none()
        if row is None or row.kind not in kinds or not self._usable(row):
            return None
        return Credential(principal_id=row.principal_id, name=row.principal, role=Role.parse(row.role),
                          token_id=row.id, kind=row.kind, expires_utc=row.expires_utc)

    @staticmethod
    def _usable(row, now: datetime | None = None) -> bool:
        now = now or _now()
        return (row.revoked_utc is None and row.used_utc is None and row.disabled_utc is None
                and (row.expires_utc is None or row.expires_utc > now))

    def still_valid(self, token_id: int) -> bool:
        """Whether a token verified earlier is still usable (for long-lived websockets)."""
        with self._read() as conn:
            row = conn.execute(self._token_select().where(s.tokens.c.id == token_id)).one_or_none()
        return row is not None and self._usable(row)

    def consume_login(self, code: str) -> Credential | None:
        """Use a one-time login code: the credential it stood for, once; None ever after."""
        if not isinstance(code, str) or not 8 <= len(code) <= 200:
            return None
        key = self.lookup_key(code)
        with self._write() as conn:
            row = conn.execute(self._token_select().where(s.tokens.c.lookup_key == key)).one_or_none()
            if row is None or row.kind != "login" or not self._usable(row):
                return None
            # compare-and-set: a second sign-in with the same code changes no row
            n = conn.execute(update(s.tokens).where(and_(s.tokens.c.id == row.id, s.tokens.c.used_utc.is_(None)))
                             .values(used_utc=_now())).rowcount
            if n != 1:
                return None
        return Credential(principal_id=row.principal_id, name=row.principal, role=Role.parse(row.role),
                          token_id=row.id, kind="login", expires_utc=row.expires_utc)

    def touch(self, token_id: int) -> None:
        with self._write() as conn:
            conn.execute(update(s.tokens).where(s.tokens.c.id == token_id).values(last_used_utc=_now()))

    def revoke(self, token_id: int, by: str, *, audit: bool = True) -> TokenInfo:
        """Revoke one token (idempotent: an already revoked token stays as it was)."""
        with self._write() as conn:
            info = self._token_info(conn, int(token_id))
            if info.revoked_utc is None:
                conn.execute(update(s.tokens).where(s.tokens.c.id == info.id).values(revoked_utc=_now()))
                if audit:
                    self._audit(conn, by, "revoke_token", f"token {info.id} of {info.principal}",
                                {"kind": info.kind, "label": info.label, "token_id": info.id})
            return self._token_info(conn, info.id)

    def revoke_principal(self, name: str, by: str) -> list[int]:
        """Revoke every valid token of ``name`` (api, session and login); returns their ids."""
        with self._write() as conn:
            row = self._principal_row(conn, name)
            if row is None:
                raise NotFoundError(f"no principal {name!r}")
            t = s.tokens
            ids = [int(r.id) for r in conn.execute(select(t.c.id).where(and_(
                t.c.principal_id == row.id, t.c.revoked_utc.is_(None))))]
            if ids:
                conn.execute(update(t).where(t.c.id.in_(ids)).values(revoked_utc=_now()))
            self._audit(conn, by, "revoke_token", f"every token of {name}", {"token_ids": ids})
            return ids

    # ------------------------------------------------------------------ audit
    def audit_request(self, *, actor: str, action: str, target: str, outcome: str, principal_id: int | None,
                      role: str | None, client: str | None, detail: Mapping[str, Any] | None = None) -> None:
        """One row for one request to the console."""
        with self._write() as conn:
            self._audit(conn, actor, action, target, detail, principal_id=principal_id, role=role,
                        client=client, outcome=outcome)

    def audit(self, *, limit: int = 100, before_id: int | None = None, actor: str | None = None,
              action: str | None = None) -> list[AuditEntry]:
        """Audit rows (every kind: requests, calibration changes, token changes), newest first."""
        return self.audit_rows(self.engine, limit=limit, before_id=before_id, actor=actor, action=action)

    @staticmethod
    def audit_rows(engine: Engine, *, limit: int = 100, before_id: int | None = None, actor: str | None = None,
                   action: str | None = None) -> list[AuditEntry]:
        """:meth:`audit` on any migrated engine (reading the log needs no key)."""
        a = s.audit_log
        q = select(a).order_by(a.c.id.desc()).limit(int(limit))
        if before_id is not None:
            q = q.where(a.c.id < int(before_id))
        if actor is not None:
            q = q.where(a.c.actor == actor)
        if action is not None:
            q = q.where(or_(a.c.action == action, a.c.action.like(f"{action}.%")))
        with engine.connect() as conn, conn.begin():
            return [audit_entry(r) for r in conn.execute(q)]


def open_auth_store(url_or_path: str | os.PathLike, key_file: str | os.PathLike | None = None) -> AuthStore:
    """The auth tables of a store (migrated). ``key_file`` defaults to ``<db>.auth-key`` beside a
    SQLite file; a ``postgresql://`` URL needs it given."""
    loc = os.fspath(url_or_path)
    if key_file is None:
        if "://" in loc and not loc.startswith("sqlite:///"):
            raise StoreError("a database URL needs an explicit auth key file (--auth-key-file)")
        key_file = key_file_for(loc.removeprefix("sqlite:///"))
    engine = make_engine(url_or_path)
    try:
        return AuthStore(engine, load_or_create_key(key_file))
    except BaseException:
        engine.dispose()
        raise
