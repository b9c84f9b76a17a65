"""``oitrack token create|list|revoke`` and ``oitrack audit`` on a real SQLite file; the token works
against the real console (its store is the same file)."""
from __future__ import annotations

import json

from cli.main import main


def _run(capsys, *argv):
    rc = main(list(map(str, argv)))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_create_prints_only_the_token_list_revoke_and_audit(tmp_path, capsys):
    db = tmp_path / "c.db"
    rc, out, err = _run(capsys, "token", "create", "--db", db, "--role", "calibrator", "--name", "alice",
                        "--expires", "30", "--label", "laptop")
    assert rc == 0 and len(out.splitlines()) == 1 and out.startswith("oit_") and err == ""
    secret = out.strip()
    from storage.auth import open_auth_store

    with open_auth_store(db) as st:
        cred = st.verify(secret)
        assert cred.name == "alice" and cred.role.name == "calibrator" and cred.expires_utc is not None
    rc, out, _ = _run(capsys, "token", "list", "--db", db)
    assert rc == 0 and "alice" in out and "calibrator" in out and "laptop" in out and secret not in out
    rc, out, _ = _run(capsys, "token", "list", "--db", db, "--json")
    items = json.loads(out)
    assert [(i["principal"], i["role"], i["valid"]) for i in items] == [("alice", "calibrator", True)]
    # errors are one line, exit 2
    for argv, msg in ((("--role", "viewer", "--name", "alice"), "exists with role calibrator"),
                      (("--name", "bob"), "give --role"), (("--role", "admin", "--name", "x y"), "principal name"),
                      (("--role", "admin", "--name", "x", "--expires", "0"), "--expires must be a positive")):
        rc, out, err = _run(capsys, "token", "create", "--db", db, *argv)
        assert rc == 2 and out == "" and msg in err and len(err.strip().splitlines()) == 1, err
    rc, _, err = _run(capsys, "token", "revoke", "--db", db)
    assert rc == 2 and "give a token ID or --name" in err
    rc, out, _ = _run(capsys, "token", "revoke", "--db", db, items[0]["id"])
    assert rc == 0 and "revoked token" in out
    with open_auth_store(db) as st:
        assert st.verify(secret) is None
    rc, out, _ = _run(capsys, "token", "list", "--db", db)
    assert "alice" not in out
    rc, out, _ = _run(capsys, "token", "list", "--db", db, "--all")
    assert "revoked" in out
    _run(capsys, "token", "create", "--db", db, "--name", "alice")
    rc, out, _ = _run(capsys, "token", "revoke", "--db", db, "--name", "alice")
    assert rc == 0 and "revoked 1 token(s) of alice" in out
    rc, out, _ = _run(capsys, "audit", "--db", db)
    lines = out.strip().splitlines()
    assert rc == 0 and len(lines) == 5 and "(cli): revoke_token every token of alice -> ok" in lines[0]
    assert "create_principal alice" in lines[-1]
    rc, out, _ = _run(capsys, "audit", "--db", db, "--json", "--limit", "2", "--action", "revoke_token")
    rows = json.loads(out)
    assert len(rows) == 2 and all(r["action"] == "revoke_token" for r in rows) and rows[0]["id"] > rows[1]["id"]


def test_a_cli_token_opens_the_console(tmp_path, capsys):
    import httpx

    from tests.server.conftest import LiveServer, make_settings

    db = tmp_path / "c.db"
    _, out, _ = _run(capsys, "token", "create", "--db", db, "--role", "viewer", "--name", "wall-display")
    token = out.strip()
    srv = LiveServer(make_settings(tmp_path, db=db)).start()
    try:
        h = {"Authorization": f"Bearer {token}"}
        assert httpx.get(f"{srv.url}/api/status", headers=h, timeout=10).status_code == 200
        r = httpx.post(f"{srv.url}/api/control/filter/reset", headers=h, timeout=10)
        assert r.status_code == 403 and "needs the operator role" in r.json()["detail"]
    finally:
        srv.stop()
    rc, out, _ = _run(capsys, "audit", "--db", db, "--actor", "wall-display")
    assert rc == 0 and "wall-display (viewer) from 127.0.0.1:" in out and "-> denied 403" in out
