"""The console's front door (pure ASGI middleware, outermost): trusted Host, same Origin,
the audit row of every state-changing request, the access log.

For every HTTP request and websocket handshake, in this order:

1. **Host** must be one of :meth:`server.settings.Settings.trusted_hosts` (loopback names,
   ``--host``, ``--allowed-host``), else 400. A page on ``evil.example`` whose name was made
   to resolve to 127.0.0.1 (DNS rebinding) reaches the port but not the app.
2. **Origin**, when the request has one, must be the console's own (scheme, host and port of
   the request), else 403. Browsers send Origin with every cross-origin request, every
   websocket handshake and every POST, so no other web page (another port on localhost
   included: cookies are not port-specific and SameSite treats ports as the same site) can
   drive the console. A state-changing request or handshake that carries the session cookie
   but neither Origin nor ``Sec-Fetch-Site: same-origin`` is refused too: CSRF-safe by
   construction, not by a token the pages must remember to send.
3. **Audit**: every request that is not GET/HEAD/OPTIONS gets one ``audit_log`` row
   (principal, role, client address, action = ``<tag>.<route name>``, target = the path
   parameters, outcome = ``ok 200`` / ``denied 403: ...`` / ``refused 409: ...``) before its
   response is sent: a client that saw the answer knows the row is written. The request body
   (small JSON) is kept in ``detail`` with secret fields (``token``, ``code``) masked.
4. **Access log**: one line per request on the ``oitrack.access`` logger: client, principal,
   method, path, status, milliseconds.
"""
from __future__ import annotations

import json
import logging
import time
from urllib.parse import urlsplit

import anyio
from starlette.datastructures import Headers
from starlette.responses import JSONResponse

log = logging.getLogger("oitrack.access")
audit_log = logging.getLogger("oitrack.audit")

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
BODY_KEEP = 4096
SECRET_FIELDS = frozenset({"token", "code", "secret", "password"})
DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def _split_host(value: str) -> tuple[str, int | None]:
    """``host[:port]`` (IPv6 in brackets) -> (lowercase host without brackets, port or None)."""
    v = value.strip().lower()
    if v.startswith("["):
        host, _, rest = v[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif v.count(":") == 1:
        host, _, port = v.partition(":")
    else:
        host, port = v, ""
    try:
        return host, int(port) if port else None
    except ValueError:
        return host, -1


def _mask(body):
    if isinstance(body, dict):
        return {k: ("***" if k.lower() in SECRET_FIELDS else _mask(v)) for k, v in body.items()}
    if isinstance(body, list):
        return [_mask(x) for x in body]
    return body


def outcome_word(status: int) -> str:
    if status < 400:
        return "ok"
    if status in (401, 403):
        return "denied"
    if status in (400, 404, 409, 413, 415, 422, 429):
        return "refused"
    return "failed"


class Guard:
    """ASGI middleware; ``app.state.auth`` (:class:`server.auth.AuthService`) and
    ``app.state.settings`` are read per request (built by :func:`server.app.create_app`)."""

    def __init__(self, app, settings, auth):
        self.app = app
        self.settings = settings
        self.auth = auth
        self.trusted = frozenset(settings.trusted_hosts())
        self.scheme = "https" if settings.tls else "http"

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()
        headers = Headers(scope=scope)
        method = scope.get("method", "WS") if scope["type"] == "http" else "WS"
        refusal = self._check(scope, headers, method)
        if refusal is not None:
            status, detail = refusal
            await self._refuse(scope, receive, send, status, detail)
            if method not in SAFE_METHODS and method != "WS":
                await self._audit(scope, headers, method, status, detail, body=None)
            self._log(scope, method, status, t0)
            return
        if scope["type"] == "websocket":
            logged = [False]

            async def ws_send(message):
                if not logged[0]:
                    status = {"websocket.accept": 101, "websocket.close": 403}.get(message["type"])
                    if message["type"] == "websocket.http.response.start":
                        status = message["status"]
                    if status is not None:
                        logged[0] = True
                        self._log(scope, method, status, t0)
                await send(message)

            await self.app(scope, receive, ws_send)
            return
        if method in SAFE_METHODS:
            status_box = [500]

            async def plain_send(message):
                if message["type"] == "http.response.start":
                    status_box[0] = message["status"]
                await send(message)

            try:
                await self.app(scope, receive, plain_send)
            finally:
                self._log(scope, method, status_box[0], t0)
            return
        await self._audited(scope, receive, send, headers, method, t0)

    # ------------------------------------------------------------------ checks
    def _check(self, scope, headers: Headers, method: str) -> tuple[int, str] | None:
        host_header = headers.get("host", "")
        host, _ = _split_host(host_header)
        if host not in self.trusted:
            return 400, (f"Host {host_header!r} is not served here (answers to {', '.join(sorted(self.trusted))}; "
                         "add a name with --allowed-host)")
        origin = headers.get("origin")
        state_changing = method not in SAFE_METHODS
        if origin is not None:
            if not self._same_origin(origin, host_header):
                return 403, f"cross-origin request refused: Origin {origin!r} is not this console"
        elif state_changing and "authorization" not in headers and self._has_cookie(headers):
            if headers.get("sec-fetch-site") != "same-origin":
                return 403, "a browser request without Origin cannot change the console's state"
        return None

    def _same_origin(self, origin: str, host_header: str) -> bool:
        try:
            u = urlsplit(origin)
        except ValueError:
            return False
        if u.scheme != self.scheme or not u.netloc:
            return False
        o_host, o_port = _split_host(u.netloc)
        h_host, h_port = _split_host(host_header)
        dflt = DEFAULT_PORTS[self.scheme]
        return o_host == h_host and (o_port or dflt) == (h_port or dflt)

    def _has_cookie(self, headers: Headers) -> bool:
        return self.auth.cookie_name in headers.get("cookie", "")

    async def _refuse(self, scope, receive, send, status: int, detail: str) -> None:
        resp = JSONResponse({"detail": detail}, status_code=status)
        if scope["type"] == "websocket":
            if "websocket.http.response" in scope.get("extensions", {}):
                await resp(scope, receive, send)  # Starlette sends it as a handshake denial
            else:
                await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
            return
        await resp(scope, receive, send)

    # ------------------------------------------------------------------ audit
    async def _audited(self, scope, receive, send, headers: Headers, method: str, t0: float) -> None:
        body = bytearray()

        async def tee_receive():
            message = await receive()
            if message["type"] == "http.request" and len(body) < BODY_KEEP:
                body.extend(message.get("body", b"")[: BODY_KEEP - len(body)])
            return message

        held: list[dict] = []
        status_box = [500]
        sent = [False]

        async def hold_send(message):
            if message["type"] == "http.response.start":
                status_box[0] = message["status"]
                held.append(message)
                return
            if message["type"] == "http.response.body" and not sent[0]:
                held.append(message)
                if message.get("more_body", False):
                    return
                await self._audit(scope, headers, method, status_box[0], _detail_of(held), bytes(body))
                sent[0] = True
                for m in held:
                    await send(m)
                held.clear()
                return
            await send(message)

        try:
            await self.app(scope, tee_receive, hold_send)
        except BaseException:
            if not sent[0]:
                await self._audit(scope, headers, method, 500, "internal error", bytes(body))
                sent[0] = True
            raise
        finally:
            self._log(scope, method, status_box[0], t0)

    async def _audit(self, scope, headers: Headers, method: str, status: int, detail: str | None,
                     body: bytes | None) -> None:
        state = scope.get("state") or {}
        who = state.get("principal")
        route = scope.get("route")
        action = _action(route, method, scope.get("path", ""))
        params = scope.get("path_params") or {}
        target = state.get("audit_target") or (", ".join(f"{k}={v}" for k, v in params.items()) or None)
        client = scope.get("client")
        outcome = outcome_word(status) + f" {status}" + (f": {detail}" if detail and status >= 400 else "")
        doc: dict = {"method": method, "path": scope.get("path", "")}
        if body:
            try:
                doc["body"] = _mask(json.loads(body))
            except ValueError:
                doc["body_bytes"] = len(body)
        if headers.get("origin"):
            doc["origin"] = headers.get("origin")
        row = dict(actor=who.name if who else "-", action=action, target=target, outcome=outcome[:200],
                   principal_id=who.principal_id if who else None, role=who.role.name if who else None,
                   client=f"{client[0]}:{client[1]}" if client else None, detail=doc)
        try:
            await anyio.to_thread.run_sync(lambda: self.auth.store.audit_request(**row))
        except Exception:  # noqa: BLE001 - the action happened: say loudly that its row is lost
            audit_log.exception("AUDIT ROW LOST for %s %s by %s (%s)", method, scope.get("path"), row["actor"],
                                outcome)

    # ------------------------------------------------------------------ access log
    def _log(self, scope, method: str, status, t0: float) -> None:
        if not self.settings.access_log:
            return
        who = (scope.get("state") or {}).get("principal")
        client = scope.get("client")
        q = scope.get("query_string", b"")
        path = scope.get("path", "") + (f"?{q.decode('latin-1')}" if q else "")
        log.info("%s %s %s %s %s %.1f ms", f"{client[0]}:{client[1]}" if client else "-",
                 f"{who.name}({who.role.name})" if who else "-", method, path, status,
                 (time.perf_counter() - t0) * 1e3)


def _action(route, method: str, path: str) -> str:
    if route is None:
        return f"{method} {path}"[:40]
    tags = getattr(route, "tags", None) or []
    name = getattr(route, "name", None) or "?"
    return f"{tags[0]}.{name}"[:40] if tags else name[:40]


def _detail_of(messages: list[dict]) -> str | None:
    body = b"".join(m.get("body", b"") for m in messages if m["type"] == "http.response.body")
    if not body or len(body) > 20000:
        return None
    try:
        d = json.loads(body).get("detail")
    except (ValueError, AttributeError):
        return None
    if isinstance(d, list):
        d = "; ".join(str(e.get("msg", e)) if isinstance(e, dict) else str(e) for e in d)
    return str(d)[:150] if d is not None else None
