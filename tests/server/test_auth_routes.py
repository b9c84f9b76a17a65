"""Access control over the whole route table: every route declares a role, and every cell of
(route x no credential / each role / cross-origin / foreign Host) is what that role implies.

The routes come from ``app.routes`` (``bench.auth_matrix.entries``), not from a hand-written list,
so a route someone adds without a role fails here."""
from __future__ import annotations

import os

import pytest
from fastapi import APIRouter

from bench.auth_matrix import CALLERS, ROLES, declared, entries, markdown, matrix, routes
from tests.server.conftest import LiveServer, make_settings

RANK = {r: i for i, r in enumerate(ROLES, start=1)}


def test_every_route_and_websocket_declares_its_least_role(tmp_path):
    from server.app import create_app

    app = create_app(make_settings(tmp_path))
    try:
        assert len(routes(app)) >= 40
        missing = [getattr(r, "path", r) for r in routes(app) if declared(r) is None]
        assert not missing, f"routes without an explicit role (use server.auth's Require* aliases): {missing}"
        kinds = {(e.kind, e.role) for e in entries(app)}
        assert ("ws", "viewer") in kinds and ("http", "admin") in kinds and ("http", None) in kinds
        # the check itself fails on a route added without a role
        extra = APIRouter()

        @extra.post("/api/open-door")
        def open_door() -> dict:
            return {}

        @extra.websocket("/ws/open-door")
        async def open_ws(ws) -> None:
            pass

        app.include_router(extra)
        missing = [r.path for r in routes(app) if declared(r) is None]
        assert missing == ["/api/open-door", "/ws/open-door"]
    finally:
        app.state.auth.close()


def _expected(e, caller: str, code: int) -> bool:
    if caller == "foreign-host":
        return code == 400
    if caller == "cross-origin":
        return code == 403
    if e.role is None:  # public: the sign-in screen and its assets
        return code not in (401, 403)
    if caller == "none":
        return code == (303 if e.page else 401)
    if RANK[caller] < RANK[e.role]:
        return code == 403
    return code not in (401, 403)


@pytest.mark.slow
def test_route_table_no_credential_each_role_cross_origin_foreign_host(tmp_path):
    srv = LiveServer(make_settings(tmp_path, db=tmp_path / "calib.db", viser_port=0)).start()
    try:
        srv.wait_pose()
        rows = matrix(srv)
    finally:
        srv.stop()
    table = markdown(rows)
    (tmp_path / "auth-table.md").write_text(table)
    if os.environ.get("OITRACK_AUTH_TABLE"):
        with open(os.environ["OITRACK_AUTH_TABLE"], "w") as f:
            f.write(table)
    wrong = [(f"{e.method} {e.path}", c, e.codes[c]) for e in rows for c in CALLERS if not _expected(e, c, e.codes[c])]
    assert not wrong, f"cells that do not follow the declared role: {wrong}\n{table}"
    paths = {e.path for e in rows}
    assert {"/api/pose", "/ws/pose", "/ws/frames", "/api/control/filter", "/api/wizards/sessions/{session_id}/accept",
            "/api/audit", "/view3d", "/view3d/", "/docs", "/openapi.json", "/login"} <= paths
    assert len(rows) >= 40
