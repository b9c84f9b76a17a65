"""The access-control table: every route and websocket of the app x each kind of caller.

Walks ``app.routes`` of a real console (uvicorn, built-in simulator; nothing hand-listed), asks
each route with no credential, with a token of each role, cross-origin (admin token, ``Origin:
http://evil.example``) and with a foreign Host (admin token, ``Host: evil.example``), and writes
the status codes as a markdown table. A route's declared least role comes from its
:class:`server.auth.RoleRequirement` (``route_requirements``); mounts carry ``min_role``.

Requests are harmless by construction: path parameters name nothing that exists (404 after
the check) and bodies are ``{}`` (422 where fields are required), so a code other than 401/403
means the caller got past access control. Websockets: 101 accepted, else the handshake's
denial status.

Run: ``python -m bench.auth_matrix [--out table.md]``; ``tests/server/test_auth_routes.py``
runs :func:`matrix` and checks every cell against the declared role.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import argparse
import socket
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from fastapi.routing import APIWebSocketRoute, iter_route_contexts
from starlette.routing import Mount

ROLES = ("viewer", "operator", "calibrator", "admin")
CALLERS = ("none",) + ROLES + ("cross-origin", "foreign-host")
EVIL_ORIGIN = "http://evil.example"
EVIL_HOST = "evil.example"
SAMPLE_PARAMS = {"session_id": "accel-000000", "rec_id": "no-such-recording", "token_id": "999999",
                 "version_id": "999999"}


@dataclass
class Entry:
    kind: str  # http or ws
    method: str
    path: str  # template
    url: str  # with sample parameters
    role: str | None  # declared least role; None: public
    page: bool = False
    codes: dict[str, int] = field(default_factory=dict)


def routes(app) -> list:
    """The app's effective routes (FastAPI's ``iter_route_contexts``: routers included under their
    prefixes, with their router-level dependencies)."""
    return list(iter_route_contexts(app.routes))


def _kind(route):
    return getattr(route, "original_route", route)


def declared(route) -> tuple[str | None, bool] | None:
    """``(least role or None for public, page)`` declared by a route; None: nothing declared."""
    from server.auth import route_requirements

    if isinstance(_kind(route), Mount):
        r = getattr(route.app, "min_role", None)
        return (r.name, False) if r is not None else None
    reqs = route_requirements(route)
    if not reqs:
        return None
    roles = [q.role for q in reqs if q.role is not None]
    return (max(roles).name if roles else None, any(q.page for q in reqs))


def entries(app) -> list[Entry]:
    """One entry per (method, route) of the app, plus a protected and a public asset of each mount."""
    out = []
    for route in routes(app):
        d = declared(route)
        role, page = d if d is not None else ("UNDECLARED", False)
        if isinstance(_kind(route), Mount):
            public = sorted(getattr(route.app, "public", ()))
            out.append(Entry("http", "GET", f"{route.path}/<asset>", f"{route.path}/console.js", role))
            if public:
                out.append(Entry("http", "GET", f"{route.path}/<public asset>", f"{route.path}/{public[0]}", None))
            continue
        url = route.path_format
        for k, v in SAMPLE_PARAMS.items():
            url = url.replace("{" + k + "}", v)
        if isinstance(_kind(route), APIWebSocketRoute):
            out.append(Entry("ws", "WS", route.path_format, url, role))
            continue
        methods = sorted(m for m in getattr(route, "methods", None) or {"GET"} if m != "HEAD")
        for m in methods:
            out.append(Entry("http", m, route.path_format, url, role, page))
    return out


def _http(client, e: Entry, headers: dict) -> int:
    client.cookies.clear()  # only the credential under test (sign-out answers with a cookie deletion)
    kw = {"json": {}} if e.method in ("POST", "PUT", "PATCH") else {}
    return client.request(e.method, e.url, headers=headers, **kw).status_code


def _ws(port: int, e: Entry, headers: dict, host: str = "127.0.0.1") -> int:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    sock = socket.create_connection(("127.0.0.1", port), timeout=20)
    try:
        with connect(f"ws://{host}:{port}{e.url}", sock=sock, additional_headers=headers, open_timeout=20):
            return 101
    except InvalidStatus as exc:
        return exc.response.status_code
    finally:
        sock.close()


def matrix(srv) -> list[Entry]:
    """Fill every entry's ``codes`` against a started :class:`tests.server.conftest.LiveServer`-like
    server (``url``, ``port``, ``token_for(role)``, ``app``)."""
    import httpx

    out = entries(srv.app)
    admin = {"Authorization": f"Bearer {srv.token_for('admin')}"}
    client = httpx.Client(base_url=srv.url, timeout=20.0, follow_redirects=False)  # keeps its connection
    for e in out:
        for caller in CALLERS:
            if caller == "none":
                h = {}
            elif caller in ROLES:
                h = {"Authorization": f"Bearer {srv.token_for(caller)}"}
            elif caller == "cross-origin":
                h = dict(admin, Origin=EVIL_ORIGIN)
            else:
                h = dict(admin)
            if e.kind == "ws":
                e.codes[caller] = _ws(srv.port, e, h, EVIL_HOST if caller == "foreign-host" else "127.0.0.1")
            else:
                if caller == "foreign-host":
                    h["Host"] = EVIL_HOST
                e.codes[caller] = _http(client, e, h)
    client.close()
    return out


def markdown(rows: list[Entry]) -> str:
    head = "| route | least role | " + " | ".join(CALLERS) + " |\n|---|---|" + "---|" * len(CALLERS) + "\n"
    body = "".join(
        f"| `{e.method} {e.path}` | {e.role or 'public'}{' (page)' if e.page else ''} | "
        + " | ".join(str(e.codes.get(c, "")) for c in CALLERS) + " |\n" for e in rows)
    return head + body


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="write the markdown table here too")
    args = p.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.server.conftest import LiveServer, make_settings

    tmp = Path(tempfile.mkdtemp(prefix="oitrack-authmatrix-"))
    srv = LiveServer(make_settings(tmp, db=tmp / "calib.db", viser_port=0)).start()
    try:
        srv.wait_pose()
        table = markdown(matrix(srv))
    finally:
        srv.stop()
    print(table)
    if args.out:
        Path(args.out).write_text(table, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
