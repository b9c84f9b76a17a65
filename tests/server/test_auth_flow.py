"""Sign-in, session cookie, CSRF and Origin defences, revocation, --no-auth, the audit rows and the
3D view behind the console: the real app under uvicorn with real HTTP clients and websockets."""
from __future__ import annotations

import json
import re

import httpx
import pytest
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from tests.server.conftest import wait_for


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    from tests.server.conftest import LiveServer, make_settings

    tmp = tmp_path_factory.mktemp("auth")
    s = LiveServer(make_settings(tmp, db=tmp / "calib.db", viser_port=0)).start()
    yield s
    s.stop()


def _code(link: str) -> str:
    return link.split("#code=", 1)[1]


def _status(exc: InvalidStatus) -> int:
    return exc.response.status_code


def test_login_link_gives_a_strict_httponly_cookie_once_and_sign_out_ends_it(srv):
    link = srv.login_link("alice", "operator")
    assert "#code=" in link  # the code rides in the fragment: browsers never send it, so no log has it
    assert srv.client(None).get("/login").status_code == 200
    own = {"Origin": srv.url}
    with httpx.Client(base_url=srv.url, timeout=10) as b:
        r = b.post("/api/auth/login", json={"code": _code(link)}, headers=own)
        assert r.status_code == 200 and r.json()["name"] == "alice" and r.json()["role"] == "operator"
        cookie = r.headers["set-cookie"]
        name = f"oitrack_session_{srv.port}"
        assert cookie.startswith(f"{name}=ois_") and "HttpOnly" in cookie and "SameSite=strict" in cookie
        assert "Path=/" in cookie and "Secure" not in cookie  # plain HTTP on loopback
        # one time only
        again = httpx.post(f"{srv.url}/api/auth/login", json={"code": _code(link)}, headers=own)
        assert again.status_code == 401 and "used already" in again.json()["detail"]
        me = b.get("/api/auth/me").json()
        assert (me["name"], me["role"], me["via"], me["auth"]) == ("alice", "operator", "session", True)
        assert me["roles"] == {"viewer": True, "operator": True, "calibrator": False, "admin": False}
        # CSRF: a state change with the cookie but neither Origin nor Sec-Fetch-Site is refused ...
        r = b.post("/api/control/filter/reset")
        assert r.status_code == 403 and "without Origin" in r.json()["detail"]
        # ... a same-origin one works, another origin (another port of localhost included) does not
        assert b.post("/api/control/filter/reset", headers=own).status_code == 200
        assert b.post("/api/control/filter/reset", headers={"Sec-Fetch-Site": "same-origin"}).status_code == 200
        for other in ("http://evil.example", f"http://127.0.0.1:{srv.port + 1}", "null", f"https://127.0.0.1:{srv.port}"):
            r = b.post("/api/control/filter/reset", headers={"Origin": other})
            assert r.status_code == 403 and "cross-origin" in r.json()["detail"], other
        assert b.post("/api/wizards/sessions", json={"kind": "gyro"}, headers=own).status_code == 403  # calibrator
        # the session's websocket (cookie + own Origin) opens; sign-out closes it at once
        hdr = {"Cookie": f"{name}={b.cookies[name]}", "Origin": srv.url}
        ws = connect(f"{srv.ws_url_anon}/ws/pose?rate_hz=10", additional_headers=hdr)
        assert json.loads(ws.recv(timeout=10))["type"] in ("pose", "status")  # status: the freshness contract
        with pytest.raises(InvalidStatus) as e:
            connect(f"{srv.ws_url_anon}/ws/pose", additional_headers=dict(hdr, Origin="http://evil.example"))
        assert _status(e.value) == 403
        r = b.post("/api/auth/logout", headers=own)
        assert r.status_code == 200 and r.json()["signed_out"]
        assert name not in b.cookies  # cleared
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
        ws.close()
        # the old cookie value is dead
        r = httpx.get(f"{srv.url}/api/auth/me", headers={"Cookie": hdr["Cookie"]})
        assert r.status_code == 401 and "sign in again" in r.json()["detail"]
    rows = srv.get("/api/audit", params={"limit": 50}).json()["items"]
    mine = [(x["action"], x["outcome"].split(":")[0]) for x in rows if x["actor"] == "alice"]
    assert ("auth.logout", "ok 200") in mine and ("auth.login", "ok 200") in mine
    assert ("control.reset_filter", "ok 200") in mine and ("wizards.start_session", "denied 403") in mine
    refused = [x for x in rows if x["detail"].get("origin") == "http://evil.example"]
    assert refused and refused[0]["outcome"].startswith("denied 403: cross-origin")


def test_pasted_token_signs_in_and_pages_redirect_to_the_sign_in_screen(srv):
    anon = srv.client(None)
    r = anon.get("/wizards", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login?next=%2Fwizards"
    assert anon.get("/web/console.js").status_code == 401 and anon.get("/web/login.js").status_code == 200
    r = anon.post("/api/auth/login", json={"token": "oit_not-a-token-at-all"}, headers={"Origin": srv.url})
    assert r.status_code == 401
    assert anon.post("/api/auth/login", json={}, headers={"Origin": srv.url}).status_code == 422
    with httpx.Client(base_url=srv.url, timeout=10) as b:
        r = b.post("/api/auth/login", json={"token": srv.token_for("viewer")}, headers={"Origin": srv.url})
        assert r.status_code == 200 and r.json()["role"] == "viewer"
        assert b.get("/wizards", follow_redirects=False).status_code == 200
        assert b.get("/api/recordings").status_code == 403  # operator's
        assert "needs the operator role; test-viewer is a viewer" in b.get("/api/recordings").json()["detail"]


def test_bad_credentials_are_401_and_basic_carries_a_token(srv):
    for h in ({"Authorization": "Bearer oit_revoked-or-never-was"}, {"Authorization": "Basic !!!"},
              {"Authorization": "Digest x"}):
        r = srv.client(None, **h).get("/api/status")
        assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
    # a bad Authorization header is not rescued by a cookie
    r = httpx.get(f"{srv.url}/api/status", auth=("anyone", srv.token_for("viewer")))
    assert r.status_code == 200  # curl -u :TOKEN
    with pytest.raises(InvalidStatus) as e:
        connect(f"{srv.ws_url_anon}/ws/frames")
    assert _status(e.value) == 401
    with pytest.raises(InvalidStatus) as e:
        connect(f"ws://x:{srv.token_for('viewer')}@127.0.0.1:{srv.port}/ws/wizards/accel-000000")
    assert _status(e.value) == 404  # past access control: the session does not exist


def test_revoked_or_expired_tokens_are_refused_and_their_websockets_closed(srv):
    admin = srv.http
    r = admin.post("/api/auth/tokens", json={"name": "bot", "role": "viewer", "label": "display"})
    assert r.status_code == 201, r.text
    tok, tid = r.json()["token"], r.json()["info"]["id"]
    assert tok.startswith("oit_") and r.json()["info"]["role"] == "viewer"
    assert tok not in json.dumps(admin.get("/api/auth/tokens").json())  # listed without the secret
    bot = srv.client(None, Authorization=f"Bearer {tok}")
    assert bot.get("/api/pose/history", params={"since": 0, "limit": 1}).status_code == 200
    ws = connect(f"ws://bot:{tok}@127.0.0.1:{srv.port}/ws/pose?rate_hz=10")
    ws.recv(timeout=10)
    assert admin.post(f"/api/auth/tokens/{tid}/revoke").json()["valid"] is False
    assert bot.get("/api/status").status_code == 401
    with pytest.raises(ConnectionClosed) as closed:
        while True:
            ws.recv(timeout=10)
    assert closed.value.rcvd.code == 1008
    ws.close()
    # revoked from another process (the command line: its own store object, no in-process signal):
    # the console refuses it once its cache entry is older than CRED_CACHE_S, and closes the
    # websocket at its next check (WS_RECHECK_S)
    from storage.auth import open_auth_store

    tok2, info2 = srv.auth.store.create_token("bot", None, label="second", by="tests")
    ws = connect(f"ws://bot:{tok2}@127.0.0.1:{srv.port}/ws/pose?rate_hz=5")
    ws.recv(timeout=10)
    with open_auth_store(srv.app.state.settings.db) as other:
        other.revoke(info2.id, "someone (cli)")
    c2 = srv.client(None, Authorization=f"Bearer {tok2}")
    wait_for(lambda: c2.get("/api/status").status_code == 401, 10, 0.1, "the revocation to take effect")
    with pytest.raises(ConnectionClosed):
        while True:
            ws.recv(timeout=15)
    ws.close()
    # an expired token
    tok3, _ = srv.auth.store.create_token("bot", None, label="short", expires_s=0.5, by="tests")
    c3 = srv.client(None, Authorization=f"Bearer {tok3}")
    wait_for(lambda: c3.get("/api/status").status_code == 401, 15, 0.1, "the token to expire")


def test_admin_api_for_tokens_login_links_and_the_audit_log(srv):
    admin = srv.http
    assert admin.post("/api/auth/tokens", json={"name": "bot", "role": "admin"}).status_code == 409  # role kept
    assert admin.post("/api/auth/tokens", json={"name": "bad name!", "role": "viewer"}).status_code == 409
    assert admin.post("/api/auth/tokens", json={"name": "x", "role": "root"}).status_code == 422
    assert admin.post("/api/auth/tokens/999999/revoke").status_code == 404
    r = admin.post("/api/auth/login-links", json={"name": "carol", "role": "calibrator"})
    assert r.status_code == 201 and re.fullmatch(rf"{srv.url}/login#code=oil_[\w-]+", r.json()["url"])
    with httpx.Client(base_url=srv.url, timeout=10) as b:
        me = b.post("/api/auth/login", json={"code": _code(r.json()["url"])}, headers={"Origin": srv.url}).json()
        assert (me["name"], me["role"]) == ("carol", "calibrator")
    names = {p["name"]: p["role"] for p in admin.get("/api/auth/principals").json()}
    assert names["carol"] == "calibrator" and names["test-admin"] == "admin"
    rows = admin.get("/api/audit", params={"limit": 30}).json()["items"]
    assert rows == sorted(rows, key=lambda x: -x["id"])
    made = [x for x in rows if x["action"] == "auth.create_login_link"]
    assert made and made[0]["actor"] == "test-admin" and made[0]["role"] == "admin"
    assert made[0]["target"] == "login link for carol" and made[0]["outcome"] == "ok 201"
    page = admin.get("/api/audit", params={"limit": 5, "before_id": rows[-1]["id"]}).json()["items"]
    assert page and max(x["id"] for x in page) < rows[-1]["id"]
    for secret_field in ("token", "code"):  # bodies are kept with secrets masked
        assert all(x["detail"].get("body", {}).get(secret_field) in (None, "***") for x in rows)


def test_view3d_through_the_console_needs_the_credential(srv):
    view = srv.app.state.view3d
    assert view is not None and view.host == "127.0.0.1"
    anon = srv.client(None)
    assert anon.get("/view3d/", follow_redirects=False).status_code == 303
    r = srv.get("/view3d/")
    assert r.status_code == 200 and "<html" in r.text.lower()
    import viser

    proto = f"viser-v{viser.__version__}"
    with pytest.raises(InvalidStatus) as e:
        connect(f"{srv.ws_url_anon}/view3d", subprotocols=[proto])
    assert _status(e.value) == 401
    with connect(f"{srv.ws_url_for('viewer')}/view3d", subprotocols=[proto], max_size=None) as ws:
        assert ws.subprotocol == proto
        first = ws.recv(timeout=20)
        assert isinstance(first, bytes) and len(first) > 100  # viser's msgpack scene messages, relayed


def test_no_auth_mode_is_open_on_loopback_only_and_says_so(live_server, tmp_path):
    from pydantic import ValidationError

    from server.settings import Settings

    s = live_server(no_auth=True)
    anon = s.client(None)
    me = anon.get("/api/auth/me").json()
    assert me["auth"] is False and me["name"] == "no-auth" and me["role"] == "admin"
    assert anon.post("/api/control/filter/reset").status_code == 200
    assert anon.post("/api/control/filter/reset", headers={"Origin": "http://evil.example"}).status_code == 403
    assert anon.get("/api/status", headers={"Host": "evil.example"}).status_code == 400
    with pytest.raises(ValidationError, match="--no-auth is refused on a non-loopback host"):
        Settings(host="0.0.0.0", no_auth=True, insecure_http=True)


def test_a_calibrator_activates_a_stored_version_as_the_principal(srv):
    from storage import open_store

    with open_store(srv.app.state.settings.db) as st:
        name = st.list_rigs()[0].name
        g = st.active_rig_doc(name)["gravity_C_m_s2"]
        v1 = st.add_version(name, "gravity", 0, {"gravity_C_m_s2": g}, {}, None, "cli-user", "", activate=True)
        v2 = st.add_version(name, "gravity", 0, {"gravity_C_m_s2": g}, {}, None, "cli-user", "", activate=True)
    assert srv.client("operator").post(f"/api/calibrations/{v1.id}/activate").status_code == 403
    r = srv.client("calibrator").post(f"/api/calibrations/{v1.id}/activate")
    assert r.status_code == 200 and r.json()["active"] and r.json()["id"] == v1.id, r.text
    assert srv.client("calibrator").post("/api/calibrations/999999/activate").status_code == 404
    with open_store(srv.app.state.settings.db) as st:
        assert st.active(name, "gravity").id == v1.id
        act = [a for a in st.audit(limit=20) if a.action == "activate" and a.version_id == v1.id][-1]
        assert act.actor == "test-calibrator" and act.detail["previous_version_id"] == v2.id
    row = srv.get("/api/audit", params={"action": "calibrations.activate"}).json()["items"]
    assert [(x["actor"], x["target"], x["outcome"]) for x in row[:2]] == [
        ("test-calibrator", "version 999999", row[0]["outcome"]), ("test-calibrator", f"version {v1.id}", "ok 200")]
    assert row[0]["outcome"].startswith("refused 404")


def test_a_calibrator_imports_a_rig_document_as_the_principal(srv):
    from storage import open_store

    with open_store(srv.app.state.settings.db) as st:
        name = st.list_rigs()[0].name
        doc = st.active_rig_doc(name)
    g = list(doc["gravity_C_m_s2"])
    doc["gravity_C_m_s2"] = [g[0] + 0.01, g[1], g[2]]
    assert srv.client("operator").post("/api/calibrations/import", json={"document": doc}).status_code == 403
    r = srv.client("calibrator").post("/api/calibrations/import", json={"document": doc, "note": "from a file"})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["rig"] == name and not body["created_rig"]
    assert [(v["kind"], v["author"]) for v in body["versions"]] == [("gravity", "test-calibrator")]
    bad = dict(doc, name=doc["name"])
    bad["cameras"] = [dict(c, width=c["width"] + 2) for c in doc["cameras"]]  # not a versioned field
    r = srv.client("calibrator").post("/api/calibrations/import", json={"document": bad})
    assert r.status_code == 409 and "not versioned calibration fields" in r.json()["detail"]
