"""Access control of the console: who is asking (authentication) and may they (authorisation).

One mechanism. Every route and websocket declares the least role it needs with one of the
``Annotated`` aliases below (``RequireViewer``, ``RequireOperator``, ``RequireCalibrator``,
``RequireAdmin``; ``RequirePage`` for HTML pages; ``Public`` for the sign-in screen), or a
router-wide ``dependencies=[require(Role.x)]``. The dependency authenticates the request,
checks the role, stores the :class:`Principal` in ``request.state.principal`` (the audit
middleware, :mod:`server.guard`, reads it there) and returns it. A test walks the app's route
table and fails for any route without one (``tests/server/test_auth_routes.py``).

Credentials, in this order:

1. ``Authorization: Bearer TOKEN`` (API clients, websocket handshakes from programs); also
   ``Authorization: Basic`` with the token as the password (``curl -u :TOKEN``, a
   ``ws://user:TOKEN@host/`` URL). The console never sends a ``Basic`` challenge, so browsers
   never store such credentials.
2. The session cookie (``oitrack_session_<port>``; ``__Host-oitrack_session_<port>`` over TLS):
   HttpOnly, SameSite=Strict, made at sign-in from a one-time login code or a token.

Missing: 401 (pages: a redirect to ``/login``). Invalid: 401. Role too low: 403 naming the
role needed. ``--no-auth`` (loopback only) makes every request the principal ``no-auth``
with the admin role; the pages show a banner while it is on.

Long-lived websockets are watched: when their credential is revoked, signed out or expires
the socket is closed (1008), within :data:`WS_RECHECK_S` for a revocation made elsewhere
(the command line) and at once for one made through this console.

While the database cannot be reached, a credential verified before keeps working (expiry
checked; revocations made elsewhere are seen once it is back); an unknown one gets 503.

Verified credentials are remembered for :data:`CRED_CACHE_S` (keyed by the secret's HMAC; the
expiry is checked on every use): a request then costs one HMAC instead of a database read
(~1 ms under load, ``bench/auth_overhead.py``). A revocation or sign-out through this console
clears the entry at once; one made by another process (the command line, another console on
the same database) takes effect within :data:`CRED_CACHE_S`.
"""
from __future__ import annotations

import asyncio
import base64
import binascii
import getpass
import logging
import secrets
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import Depends
from starlette.requests import HTTPConnection

from storage.auth import NAME_RE, AuthStore, Credential, Role, open_auth_store
from storage.engine import display_location, make_engine
from storage.errors import UnavailableError
from storage.store import unavailable_as_error

log = logging.getLogger("oitrack.auth")

WS_RECHECK_S = 5.0
CRED_CACHE_S = 2.0
CRED_CACHE_MAX = 4096
TOUCH_EVERY_S = 60.0  # last_used_utc is written at most this often per token
LOGIN_CODE_S = 15 * 60  # lifetime of a printed one-time login link
NO_AUTH_NAME = "no-auth"


@dataclass(frozen=True)
class Principal:
    """Who made a request: ``via`` is ``token``, ``session`` or ``no-auth``."""

    name: str
    role: Role
    via: str
    principal_id: int | None = None
    token_id: int | None = None
    expires_utc: datetime | None = None

    def public(self) -> dict[str, Any]:
        return {"name": self.name, "role": self.role.name, "via": self.via,
                "expires_utc": self.expires_utc.isoformat() if self.expires_utc else None,
                "roles": {r.name: self.role >= r for r in Role}}


class AuthError(Exception):
    """401 / 403 (``redirect``: send a browser to the sign-in page instead)."""

    def __init__(self, status_code: int, detail: str, *, redirect: str | None = None):
        super().__init__(detail)
        self.status_code = status_code
        self.detail = detail
        self.redirect = redirect

    @property
    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": 'Bearer realm="oitrack"'} if self.status_code == 401 else {}


class AuthService:
    """The console's credentials: the auth store, the session cookie, websocket watching.

    With ``--db`` the principals, tokens and audit rows live in that database (HMAC key beside
    it); without, in a temporary database for this run only (the printed login link and tokens
    made through the API work; nothing outlives the process)."""

    def __init__(self, settings, store: AuthStore | None = None):
        self.settings = settings
        self.enabled = not settings.no_auth
        self._tmpdir: str | None = None
        if store is None:
            store = self._open(settings)
        self.store = store
        self.persistent = settings.db is not None
        self._touched: dict[int, float] = {}
        self._lock = threading.Lock()
        self._ws: dict[int, set] = {}  # token id -> {asyncio.Event set when it must close}
        self._cache: dict[str, tuple[Credential, float]] = {}  # HMAC of the secret -> (credential, checked at)
        self.port: int | None = None

    def _open(self, settings) -> AuthStore:
        if settings.db is not None:
            return open_auth_store(settings.db, settings.auth_key_file)

        self._tmpdir = tempfile.mkdtemp(prefix="oitrack-auth-")
        return AuthStore(make_engine(Path(self._tmpdir) / "auth.db"), secrets.token_bytes(32))

    def close(self) -> None:
        self.store.close()
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    # ------------------------------------------------------------------ cookie
    @property
    def cookie_name(self) -> str:
        # one cookie per console port (cookies ignore ports: two consoles on one host must not
        # overwrite each other's); the __Host- prefix pins it to this host and HTTPS
        base = f"oitrack_session_{self.port or self.settings.http_port}"
        return f"__Host-{base}" if self.settings.tls else base

    def set_cookie(self, response, secret: str, max_age_s: float) -> None:
        response.set_cookie(self.cookie_name, secret, max_age=int(max_age_s), path="/", httponly=True,
                            samesite="strict", secure=self.settings.tls)

    def clear_cookie(self, response) -> None:
        response.delete_cookie(self.cookie_name, path="/", httponly=True, samesite="strict",
                               secure=self.settings.tls)

    # ------------------------------------------------------------------ login codes, sessions
    def login_principal(self) -> str:
        return self.settings.login_as or _os_user()

    def create_login_code(self, name: str | None = None, role: str | Role | None = None,
                          by: str = "oitrack serve") -> str:
        """A one-time login code for ``name`` (default: the ``--login-as`` / OS user, admin when new)."""
        name = name or self.login_principal()
        if role is None and name == self.login_principal():
            existing = {p.name: p for p in self.store.list_principals()}
            role = None if name in existing else Role.admin
        secret, _ = self.store.create_token(name, role, kind="login", label="login link", expires_s=LOGIN_CODE_S,
                                            by=by)
        return secret

    def start_session(self, cred: Credential, client: str) -> tuple[str, float]:
        """A session secret for the principal of ``cred``; ``(secret, lifetime_s)`` (no longer than
        the token it came from)."""
        life = self.settings.session_hours * 3600.0
        if cred.kind == "api" and cred.expires_utc is not None:
            life = min(life, (cred.expires_utc - datetime.now(timezone.utc)).total_seconds())
        secret, _ = self.store.create_token(cred.name, None, kind="session", label=f"browser {client}"[:100],
                                            expires_s=max(life, 1.0), by=cred.name)
        return secret, life

    # ------------------------------------------------------------------ authentication
    def authenticate(self, conn: HTTPConnection) -> Principal | None:
        """The principal of a request, None without a credential; AuthError(401) for a bad one."""
        if not self.enabled:
            return Principal(NO_AUTH_NAME, Role.admin, "no-auth")
        header = conn.headers.get("authorization")
        if header:
            secret = _secret_from_header(header)
            cred = self._verify(secret, "api") if secret else None
            if cred is None:
                raise AuthError(401, "the credential in the Authorization header is unknown, revoked or expired")
            return self._principal(cred, "token")
        secret = conn.cookies.get(self.cookie_name)
        if secret:
            cred = self._verify(secret, "session")
            if cred is None:
                raise AuthError(401, "the session has ended (signed out, expired or revoked): sign in again")
            return self._principal(cred, "session")
        return None

    def _verify(self, secret: str, kind: str) -> Credential | None:
        if not 8 <= len(secret) <= 200:
            return None
        key = self.store.lookup_key(secret)
        now = time.monotonic()
        with self._lock:
            hit = self._cache.get(key)
        if hit is not None and hit[0].kind == kind and now - hit[1] < CRED_CACHE_S and (
                hit[0].expires_utc is None or hit[0].expires_utc > datetime.now(timezone.utc)):
            return hit[0]
        try:
            with unavailable_as_error(display_location(str(self.store.engine.url))):
                cred = self.store.verify(secret, (kind,))
        except UnavailableError:
            # the database is away (a fleet console lost it): a credential verified before stays
            # valid until it is back (its expiry still applies; a revocation made elsewhere meanwhile
            # cannot be seen) so the console keeps answering, /api/status included; an unknown one
            # is a 503 (server.app), never a 500
            if hit is not None and hit[0].kind == kind and (
                    hit[0].expires_utc is None or hit[0].expires_utc > datetime.now(timezone.utc)):
                return hit[0]
            raise
        with self._lock:
            if cred is None:
                self._cache.pop(key, None)
            else:
                if len(self._cache) >= CRED_CACHE_MAX:
                    self._cache.clear()
                self._cache[key] = (cred, now)
        return cred

    def forget(self, token_id: int) -> None:
        """Drop a token from the verified-credential cache (it was revoked here)."""
        with self._lock:
            for k in [k for k, (c, _) in self._cache.items() if c.token_id == token_id]:
                del self._cache[k]

    def _principal(self, cred: Credential, via: str) -> Principal:
        now = time.monotonic()
        with self._lock:
            last = self._touched.get(cred.token_id, 0.0)
            due = now - last >= TOUCH_EVERY_S or last == 0.0
            if due:
                self._touched[cred.token_id] = now
        if due:
            try:
                self.store.touch(cred.token_id)
            except Exception:  # noqa: BLE001 - a busy database must not refuse a valid credential
                log.warning("could not record the use of token %s", cred.token_id, exc_info=True)
        return Principal(cred.name, cred.role, via, cred.principal_id, cred.token_id, cred.expires_utc)

    # ------------------------------------------------------------------ revocation and websockets
    def revoke(self, token_id: int, by: str):
        info = self.store.revoke(token_id, by)
        self.forget(token_id)
        self._kick(token_id)
        return info

    def end_session(self, principal: Principal) -> bool:
        if principal.via != "session" or principal.token_id is None:
            return False
        self.store.revoke(principal.token_id, principal.name, audit=False)  # the request row says it
        self.forget(principal.token_id)
        self._kick(principal.token_id)
        return True

    def _kick(self, token_id: int) -> None:
        with self._lock:
            events = list(self._ws.get(token_id, ()))
        for ev in events:
            ev.loop.call_soon_threadsafe(ev.set)

    async def watch_websocket(self, ws, principal: Principal) -> None:
        """Close ``ws`` (1008) when its credential stops being valid; runs until cancelled."""
        if principal.token_id is None:
            return
        ev = asyncio.Event()
        ev.loop = asyncio.get_running_loop()  # type: ignore[attr-defined]
        with self._lock:
            self._ws.setdefault(principal.token_id, set()).add(ev)
        try:
            while True:
                try:
                    await asyncio.wait_for(ev.wait(), WS_RECHECK_S)
                    valid = False
                except asyncio.TimeoutError:
                    valid = await asyncio.to_thread(self.store.still_valid, principal.token_id)
                if not valid:
                    try:
                        await ws.close(code=1008, reason="the credential was revoked or expired")
                    except Exception:  # noqa: BLE001 - already closing
                        pass
                    return
        finally:
            with self._lock:
                s = self._ws.get(principal.token_id)
                if s is not None:
                    s.discard(ev)
                    if not s:
                        del self._ws[principal.token_id]


def _os_user() -> str:
    try:
        name = getpass.getuser()
    except Exception:  # noqa: BLE001 - no user name in this environment
        name = "console"

    return name if NAME_RE.fullmatch(name) else "console"


def _secret_from_header(header: str) -> str | None:
    scheme, _, value = header.strip().partition(" ")
    scheme = scheme.lower()
    value = value.strip()
    if scheme == "bearer":
        return value or None
    if scheme == "basic":
        try:
            raw = base64.b64decode(value, validate=True).decode("utf-8")
        except (binascii.Error, UnicodeDecodeError):
            return None
        _, _, password = raw.partition(":")
        return password or None
    return None


def get_auth(conn: HTTPConnection) -> AuthService:
    return conn.app.state.auth


# ---------------------------------------------------------------------- authorisation

class RoleRequirement:
    """The dependency: authenticate, require ``role`` (None: public), remember the principal.

    ``page=True``: a browser without a credential is redirected to the sign-in page."""

    def __init__(self, role: Role | None, *, page: bool = False):
        self.role = role
        self.page = page

    def __repr__(self) -> str:
        return f"RoleRequirement({self.role.name if self.role else 'public'}{', page' if self.page else ''})"

    def __call__(self, conn: HTTPConnection) -> Principal | None:
        auth: AuthService = conn.app.state.auth
        try:
            who = auth.authenticate(conn)
        except AuthError as e:
            if self.role is None:
                who = None
            elif self.page:
                raise AuthError(e.status_code, e.detail, redirect=_login_redirect(conn)) from None
            else:
                raise
        if who is not None:
            conn.state.principal = who
        if self.role is None:
            return who
        if who is None:
            if self.page:
                raise AuthError(401, "sign in first", redirect=_login_redirect(conn))
            raise AuthError(401, f"sign in: this needs the {self.role.name} role (send Authorization: Bearer "
                                 "TOKEN, or sign in in the browser)")
        if who.role < self.role:
            raise AuthError(403, f"needs the {self.role.name} role; {who.name} is {_article(who.role)} "
                                 f"{who.role.name}")
        return who


def _article(role: Role) -> str:
    return "an" if role.name[0] in "aeiou" else "a"


def _login_redirect(conn: HTTPConnection) -> str:
    path = conn.url.path + (f"?{conn.url.query}" if conn.url.query else "")
    return f"/login?next={quote(path, safe='')}"


_REQ: dict[tuple[Role | None, bool], RoleRequirement] = {}


def require(role: Role | None, *, page: bool = False) -> Any:
    """``Depends`` on the (shared) requirement of ``role``: for ``dependencies=[...]`` lists."""
    key = (role, page)
    if key not in _REQ:
        _REQ[key] = RoleRequirement(role, page=page)
    return Depends(_REQ[key])


RequireViewer = Annotated[Principal, require(Role.viewer)]
RequireOperator = Annotated[Principal, require(Role.operator)]
RequireCalibrator = Annotated[Principal, require(Role.calibrator)]
RequireAdmin = Annotated[Principal, require(Role.admin)]
RequirePage = Annotated[Principal, require(Role.viewer, page=True)]
Public = Annotated[Principal | None, require(None)]
AuthDep = Annotated[AuthService, Depends(get_auth)]


def route_requirements(route) -> list[RoleRequirement]:
    """Every :class:`RoleRequirement` in a route's dependency tree (for the route-table test)."""
    out: list[RoleRequirement] = []
    dep = getattr(route, "dependant", None)
    stack = [dep] if dep is not None else []
    while stack:
        d = stack.pop()
        if isinstance(d.call, RoleRequirement):
            out.append(d.call)
        stack.extend(d.dependencies)
    return out


async def _watched_viewer(conn: HTTPConnection, who: RequireViewer):
    """For websockets: the viewer requirement plus a watcher that closes the socket when its
    credential ends (see the module docstring)."""
    task = asyncio.create_task(conn.app.state.auth.watch_websocket(conn, who))
    try:
        yield who
    finally:
        task.cancel()


WatchedViewer = Annotated[Principal, Depends(_watched_viewer)]
