"""Principals, tokens and audit rows in a real SQLite file: secrets never stored, HMAC lookup keys
checked with an independent HMAC, one-time codes used once under concurrency, migration of a v1 file."""
from __future__ import annotations

import hashlib
import hmac
import os
import sqlite3
import stat
import threading
from datetime import datetime, timezone

import pytest
from sqlalchemy import MetaData, create_engine, insert

from storage import StaleActiveError, StoreError, open_store
from storage.auth import Role, key_file_for, load_or_create_key, open_auth_store
from tests.storage.conftest import dump_db


@pytest.fixture()
def auth(db, backend, tmp_path):
    """On both backends (a PostgreSQL URL needs its key file given: consoles of a fleet share it)."""
    st = open_auth_store(db, tmp_path / "fleet.auth-key" if backend == "postgresql" else None)
    yield st
    st.close()


sqlite_only = pytest.mark.parametrize("backend", ["sqlite"])  # reads the SQLite file or its key file directly


def test_roles_are_ordered_and_parsed():
    assert Role.viewer < Role.operator < Role.calibrator < Role.admin
    assert Role.parse(" Calibrator ") is Role.calibrator
    with pytest.raises(StoreError, match="unknown role 'root'"):
        Role.parse("root")


@sqlite_only
def test_only_hmacs_of_secrets_are_stored(auth, db_path):
    secret, info = auth.create_token("alice", "operator", label="laptop", by="setup")
    code, _ = auth.create_token("alice", None, kind="login", expires_s=60, by="setup")
    session, _ = auth.create_token("alice", None, kind="session", expires_s=60, by="alice")
    dump = "\n".join(map(str, dump_db(db_path)))
    for s in (secret, code, session):
        assert s not in dump and s.split("_", 1)[1] not in dump
    key = key_file_for(db_path).read_bytes()
    assert len(key) == 32 and stat.S_IMODE(os.stat(key_file_for(db_path)).st_mode) == 0o600
    want = hmac.new(key, secret.encode(), hashlib.sha256).hexdigest()  # independent of storage.auth
    con = sqlite3.connect(db_path)
    try:
        assert con.execute("SELECT lookup_key FROM tokens WHERE id = ?", (info.id,)).fetchone()[0] == want
    finally:
        con.close()
    assert secret.startswith("oit_") and code.startswith("oil_") and session.startswith("ois_")
    assert len(secret) >= 4 + 43  # 32 random bytes, urlsafe base64


def test_verify_kinds_revocation_expiry_and_principal_roles(auth):
    secret, info = auth.create_token("bot", "viewer", by="setup")
    cred = auth.verify(secret)
    assert (cred.name, cred.role, cred.kind, cred.token_id) == ("bot", Role.viewer, "api", info.id)
    assert auth.verify(secret, ("session",)) is None  # an API token is not a session
    assert auth.verify(secret[:-1] + ("A" if secret[-1] != "A" else "B")) is None
    assert auth.verify("") is None and auth.verify("x" * 500) is None
    with pytest.raises(StoreError, match="exists with role viewer, not admin"):
        auth.create_token("bot", "admin", by="setup")
    with pytest.raises(StoreError, match="give --role"):
        auth.create_token("nobody", None, by="setup")
    with pytest.raises(StoreError, match="principal name"):
        auth.create_token("bad name", "viewer", by="setup")
    s2, _ = auth.create_token("bot", None, by="setup")  # the principal keeps its role
    assert auth.verify(s2).role is Role.viewer
    assert auth.revoke(info.id, "admin").revoked_utc is not None
    assert auth.verify(secret) is None and auth.verify(s2) is not None and not auth.still_valid(info.id)
    assert auth.revoke(info.id, "admin").revoked_utc is not None  # idempotent
    assert [t.id for t in auth.list_tokens()] == [auth.verify(s2).token_id]
    ids = auth.revoke_principal("bot", "admin")
    assert auth.verify(s2) is None and auth.verify(s2, ("api",)) is None and len(ids) >= 1
    actions = [a.action for a in auth.audit(limit=20)]
    assert actions.count("revoke_token") >= 2 and "create_principal" in actions and "create_token" in actions


def test_expired_tokens_do_not_verify(auth):
    from datetime import timedelta

    from sqlalchemy import update

    from storage import schema as s

    secret, info = auth.create_token("eve", "viewer", expires_s=3600, by="setup")
    assert auth.verify(secret) is not None
    with auth.engine.begin() as c:  # an hour later, without waiting an hour
        c.execute(update(s.tokens).where(s.tokens.c.id == info.id)
                  .values(expires_utc=datetime.now(timezone.utc) - timedelta(seconds=1)))
    assert auth.verify(secret) is None and not auth.get_token(info.id).valid


def test_a_login_code_works_once_even_when_raced(auth):
    code, _ = auth.create_token("carol", "calibrator", kind="login", expires_s=600, by="setup")
    assert auth.verify(code) is None  # not usable as a bearer token
    wins: list = []
    barrier = threading.Barrier(6)

    def use():
        barrier.wait()
        wins.append(auth.consume_login(code))

    threads = [threading.Thread(target=use) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    good = [w for w in wins if w is not None]
    assert len(wins) == 6 and len(good) == 1 and good[0].name == "carol" and good[0].role is Role.calibrator
    assert auth.consume_login(code) is None


def test_the_key_file_is_required_and_checked(tmp_path, db_path):  # SQLite: the key file beside it
    open_auth_store(db_path).close()
    other_key = tmp_path / "other.key"
    with open_auth_store(db_path) as a:
        secret, _ = a.create_token("x", "viewer", by="t")
    with open_auth_store(db_path, other_key) as b:  # another key: the same database signs nobody in
        assert b.verify(secret) is None
    key_file_for(db_path).write_bytes(b"short")
    with pytest.raises(StoreError, match="damaged"):
        load_or_create_key(key_file_for(db_path))
    with pytest.raises(StoreError, match="explicit auth key file"):
        open_auth_store("postgresql://u@127.0.0.1:1/x")


def test_a_version_1_database_migrates_and_keeps_its_audit_rows(db_path, rig_doc):
    from storage import migrations
    from storage.schema import NAMING, define_tables_v1, schema_version

    engine = create_engine(f"sqlite:///{db_path}")
    md = MetaData(naming_convention=NAMING)
    t = define_tables_v1(md)
    with engine.begin() as c:  # a database written by the oitrack of migration 1
        md.create_all(c)
        c.execute(insert(schema_version).values(version=1, name=migrations.MIGRATIONS[0][1],
                                                applied_utc=datetime.now(timezone.utc)))
        c.execute(insert(t["audit_log"]).values(utc=datetime.now(timezone.utc), actor="old", action="add_rig",
                                                rig_id=None, version_id=None, detail={}))
    engine.dispose()
    with open_store(db_path) as st:
        assert st.schema_version == migrations.LATEST >= 2
        old = st.audit()[0]
        assert (old.actor, old.action, old.role, old.client, old.outcome) == ("old", "add_rig", None, None, None)
    with open_auth_store(db_path) as a:
        a.create_token("new", "admin", by="t")
        a.audit_request(actor="new", action="control.reset_filter", target=None, outcome="ok 200", principal_id=1,
                        role="admin", client="127.0.0.1:5", detail={"method": "POST"})
        rows = a.audit(limit=10)
        assert rows[0].client == "127.0.0.1:5" and rows[0].outcome == "ok 200" and rows[-1].actor == "old"
        assert [r.action for r in a.audit(action="control")] == ["control.reset_filter"]


def test_add_version_with_an_expected_active_version_refuses_a_stale_one(db, rig_doc):
    db_path = db
    with open_store(db_path) as st:
        rig = st.add_rig("r", rig_doc)
        g = {"gravity_C_m_s2": [0, 9.81, 0]}
        v1 = st.add_version(rig, "gravity", 0, g, {}, None, "a", "", activate=True, expect_active=None)
        before = dump_db(db_path)
        with pytest.raises(StaleActiveError, match=rf"version 1 \(id {v1.id}, by a, activated .* is active now"):
            st.add_version(rig, "gravity", 0, g, {}, None, "b", "", activate=True, expect_active=None)
        assert dump_db(db_path) == before  # nothing written
        v2 = st.add_version(rig, "gravity", 0, g, {}, None, "b", "", activate=True, expect_active=v1.id)
        assert v2.active and st.active(rig, "gravity").id == v2.id
        gen, doc, active = st.active_snapshot(rig)
        assert active == {("gravity", 0): v2.id} and gen == st.generation(rig) and doc["name"]
