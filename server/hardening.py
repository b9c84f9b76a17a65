"""Input hardening shared by every route and websocket (app level, so that access control fits beside it).

- :func:`strict_json_loads`: JSON as RFC 8259 has it. ``NaN``, ``Infinity`` and
  ``-Infinity`` (which Python's parser accepts) are refused, and so are numbers
  that do not fit: a float that overflows to infinity (``1e400``) and an integer
  outside the 64-bit range (a 400-digit integer). Refused at parse time, with a
  one-line reason, before any model sees the value.
- :class:`InputLimits` (ASGI middleware): a request body larger than
  ``max_body_bytes`` is a 413 (by ``Content-Length`` before reading, or while
  reading a chunked body); a JSON body is parsed strictly (422 with a short
  reason); concurrent HTTP requests and open websockets per client address, and
  open websockets in all, are capped (429 / 503, a websocket handshake refused
  with the same status and a JSON ``detail``). Idle keep-alive connections are
  bounded by uvicorn's ``limit_concurrency`` (``launch.uvicorn_server``).
- :func:`validation_error_handler`: FastAPI's 422 without the ``input`` echo of
  large values: each error keeps ``loc``, ``msg``, ``type``, and ``input`` only
  when it is a short scalar. A 30 MiB body is never sent back.
"""
from __future__ import annotations

import json
import math
from collections import Counter
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

INT_MIN, INT_MAX = -(2 ** 63), 2 ** 63 - 1
MAX_INT_DIGITS = 20  # beyond this a JSON integer is not parsed at all (int() of many digits is quadratic)
ECHO_MAX_CHARS = 64  # an invalid input is echoed in a 422 only up to this length


class JsonInputError(ValueError):
    """JSON that this API refuses: not JSON, or a number it cannot represent."""


def _constant(name: str):
    raise JsonInputError(f"{name} is not a JSON number (NaN and Infinity are refused)")


def _float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise JsonInputError(f"number out of range: {text[:24]}{'...' if len(text) > 24 else ''} "
                             "(beyond the range of a double)")
    return x


def _int(text: str) -> int:
    digits = len(text) - (text[0] == "-")
    if digits > MAX_INT_DIGITS:
        raise JsonInputError(f"integer out of range: {digits} digits (at most 64-bit integers)")
    x = int(text)
    if not INT_MIN <= x <= INT_MAX:
        raise JsonInputError(f"integer out of range: {text} (at most 64-bit integers)")
    return x


def strict_json_loads(data: str | bytes | bytearray) -> Any:
    """``json.loads`` that refuses NaN/Infinity and out-of-range numbers (:class:`JsonInputError`)."""
    try:
        return json.loads(data, parse_constant=_constant, parse_float=_float, parse_int=_int)
    except JsonInputError:
        raise
    except RecursionError:
        raise JsonInputError("JSON nested too deeply") from None
    except (ValueError, UnicodeDecodeError) as e:  # json.JSONDecodeError is a ValueError
        msg = e.msg if isinstance(e, json.JSONDecodeError) else str(e)
        pos = f" at character {e.pos}" if isinstance(e, json.JSONDecodeError) else ""
        raise JsonInputError(f"not valid JSON: {msg}{pos}") from None


def _short(v: Any) -> bool:
    if v is None or isinstance(v, bool):
        return True
    if isinstance(v, float):
        return math.isfinite(v)
    if isinstance(v, int):
        return abs(v) < 10 ** 18
    if isinstance(v, str):
        return len(v) <= ECHO_MAX_CHARS
    return False


def safe_errors(errors) -> list[dict[str, Any]]:
    """Validation errors as plain, bounded JSON: ``loc``, ``msg`` (cut at 300 characters), ``type``,
    and ``input`` only when it is a short scalar."""
    out = []
    for e in errors:
        d = {"loc": [x if isinstance(x, (int, str)) else str(x) for x in e.get("loc", ())][:10],
             "msg": str(e.get("msg", "invalid"))[:300], "type": str(e.get("type", "value_error"))[:60]}
        if "input" in e and _short(e["input"]):
            d["input"] = e["input"]
        out.append(d)
    return out[:50]


async def validation_error_handler(request: Request, exc: RequestValidationError) -> JSONResponse:
    return JSONResponse({"detail": safe_errors(exc.errors())}, status_code=422)


def _json_response(status: int, detail: Any) -> tuple[dict, dict]:
    body = json.dumps({"detail": detail}, separators=(",", ":")).encode()
    start = {"type": "http.response.start", "status": status,
             "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]}
    return start, {"type": "http.response.body", "body": body}


def _client_host(scope) -> str:
    c = scope.get("client")
    return c[0] if c else ""


def _is_json(scope) -> bool:
    for k, v in scope.get("headers", ()):
        if k == b"content-type":
            t = v.split(b";", 1)[0].strip().lower()
            return t == b"application/json" or (t.startswith(b"application/") and t.endswith(b"+json"))
    return False


class Limits:
    """The caps and the counters :class:`InputLimits` keeps (``app.state.input_limits``; ``/api/status``)."""

    def __init__(self, *, max_body_bytes: int = 1 << 20, max_requests_per_client: int = 32,
                 max_websockets: int = 200, max_websockets_per_client: int = 64):
        self.max_body_bytes = int(max_body_bytes)
        self.max_requests_per_client = int(max_requests_per_client)
        self.max_websockets = int(max_websockets)
        self.max_websockets_per_client = int(max_websockets_per_client)
        self.requests: Counter = Counter()  # in-flight HTTP requests per client address
        self.websockets: Counter = Counter()  # open websockets per client address
        self.refused: Counter = Counter()  # by reason

    @property
    def websockets_open(self) -> int:
        return sum(self.websockets.values())

    def info(self) -> dict[str, Any]:
        return {"websockets_open": self.websockets_open, "requests_in_flight": sum(self.requests.values()),
                "refused": dict(self.refused), "max_body_bytes": self.max_body_bytes,
                "max_requests_per_client": self.max_requests_per_client, "max_websockets": self.max_websockets,
                "max_websockets_per_client": self.max_websockets_per_client}


class InputLimits:
    """ASGI middleware: body size (413), strict JSON (422), per-address and global connection caps
    (``limits``: a :class:`Limits`; counters live there so that the app can show them)."""

    def __init__(self, app, limits: Limits | None = None):
        self.app = app
        self.limits = limits if limits is not None else Limits()

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind == "http":
            await self._http(scope, receive, send)
        elif kind == "websocket":
            await self._websocket(scope, receive, send)
        else:
            await self.app(scope, receive, send)

    # -- http ------------------------------------------------------------------------------

    async def _http(self, scope, receive, send):
        host = _client_host(scope)
        if self.limits.requests[host] >= self.limits.max_requests_per_client:
            self.limits.refused["requests_per_client"] += 1
            start, body = _json_response(429, f"too many concurrent requests from {host} (at most "
                                              f"{self.limits.max_requests_per_client})")
            await send(start)
            await send(body)
            return
        self.limits.requests[host] += 1
        try:
            await self._http_request(scope, receive, send)
        finally:
            self.limits.requests[host] -= 1
            if self.limits.requests[host] <= 0:
                del self.limits.requests[host]

    async def _http_request(self, scope, receive, send):
        limit = self.limits.max_body_bytes
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = -1
                if n > limit:
                    return await self._too_large(send, f"request body of {n} bytes is larger than the limit of "
                                                       f"{limit} bytes")
                break
        if scope.get("method") in ("GET", "HEAD", "OPTIONS", "DELETE") and not any(
                k in (b"content-length", b"transfer-encoding") for k, _ in scope.get("headers", ())):
            return await self.app(scope, receive, send)
        # read the whole body (it is small by then), check it, hand it on
        chunks, size = [], 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            b = msg.get("body", b"")
            size += len(b)
            if size > limit:
                return await self._too_large(send, f"request body larger than the limit of {limit} bytes")
            chunks.append(b)
            if not msg.get("more_body", False):
                break
        body = b"".join(chunks)
        if body and _is_json(scope):
            try:
                strict_json_loads(body)
            except JsonInputError as e:
                self.limits.refused["json"] += 1
                start, out = _json_response(422, [{"loc": ["body"], "msg": str(e), "type": "json_invalid"}])
                await send(start)
                await send(out)
                return
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()  # then wait for the disconnect like the server would

        await self.app(scope, replay, send)

    async def _too_large(self, send, detail: str):
        self.limits.refused["body_too_large"] += 1
        start, body = _json_response(413, detail)
        start["headers"].append((b"connection", b"close"))
        await send(start)
        await send(body)

    # -- websockets ------------------------------------------------------------------------

    async def _websocket(self, scope, receive, send):
        host = _client_host(scope)
        why = None
        if self.limits.websockets_open >= self.limits.max_websockets:
            why = (503, f"too many websocket clients (at most {self.limits.max_websockets})", "websockets")
        elif self.limits.websockets[host] >= self.limits.max_websockets_per_client:
            why = (429, f"too many websockets from {host} (at most {self.limits.max_websockets_per_client})",
                   "websockets_per_client")
        if why is not None:
            status, detail, reason = why
            self.limits.refused[reason] += 1
            await self._deny(scope, receive, send, status, detail)
            return
        self.limits.websockets[host] += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.limits.websockets[host] -= 1
            if self.limits.websockets[host] <= 0:
                del self.limits.websockets[host]

    @staticmethod
    async def _deny(scope, receive, send, status: int, detail: str):
        msg = await receive()
        if msg.get("type") != "websocket.connect":
            return
        if "websocket.http.response" in (scope.get("extensions") or {}):
            start, body = _json_response(status, detail)
            start["type"], body["type"] = "websocket.http.response.start", "websocket.http.response.body"
            await send(start)
            await send(body)
        else:
            await send({"type": "websocket.close", "code": 1013, "reason": detail[:120]})


__all__ = ["InputLimits", "Limits", "JsonInputError", "strict_json_loads", "safe_errors", "validation_error_handler"]
