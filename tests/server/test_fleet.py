"""Two consoles on one PostgreSQL database (the real app under uvicorn, each with its simulator):
an activation made anywhere (the CLI, the other console) is pushed to both by LISTEN/NOTIFY; a
console that loses the database keeps tracking, says so in /api/status, and reconnects."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from server.settings import Settings
from tests.server.conftest import LiveServer, make_settings, wait_for

REPO = Path(__file__).resolve().parents[2]
POLL_S = 60.0  # the SQLite poll period, set to its maximum: on PostgreSQL only a NOTIFY is fast enough


@pytest.fixture(scope="module")
def fleet(pg_cluster, tmp_path_factory):
    """``(console_a, console_b, role, url, admin_store)``: both consoles as the role ``role``."""
    from storage import open_store

    role, name = "fleetconsole", "fleet"
    pg_cluster.create_role(role)
    url = pg_cluster.create_database(name, owner=role)
    servers = []
    admin = None
    # consoles on one database share the HMAC key of its credentials (a token works on each)
    key_file = tmp_path_factory.mktemp("fleet-key") / "fleet.auth-key"
    try:
        for tag, seed in (("a", 3), ("b", 4)):
            tmp = tmp_path_factory.mktemp(f"console-{tag}")
            servers.append(LiveServer(make_settings(tmp, db=url, storage_poll_s=POLL_S, sim_seed=seed,
                                                    auth_key_file=key_file)).start())
        admin = open_store(pg_cluster.url(name))  # the superuser: "another site", also during an outage
        yield servers[0], servers[1], role, url, admin
    finally:
        pg_cluster.set_login(role, True)
        for s in servers:
            s.stop()
        if admin is not None:
            admin.close()
        pg_cluster.drop_database(name)
        pg_cluster.drop_role(role)


def _storage(srv) -> dict:
    return srv.get("/api/status").json()["storage"]


def _applied_generation(srv) -> int | None:
    applied = _storage(srv)["applied"]
    return applied["generation"] if applied else None


def _new_gravity_version(store, rig, gz):
    return store.add_version(rig, "gravity", 0, {"gravity_C_m_s2": [0.0, 9.81, gz]}, {}, None, "test", "")


def test_settings_accept_a_database_url():
    s = Settings(db="postgresql://oi:secret@db.example:5433/fleet", viser_port=None)
    assert s.db == "postgresql://oi:secret@db.example:5433/fleet" and "secret" not in s.db_display
    with pytest.raises(ValueError, match="unsupported database"):
        Settings(db="mysql://u@h/x", viser_port=None)


def test_both_consoles_on_the_database(fleet):
    a, b, _role, url, _admin = fleet
    for srv in (a, b):
        st = _storage(srv)
        assert st["backend"] == "postgresql" and st["mode"] == "notify" and st["connected"]
        assert st["database"] == url  # no password in this URL; a password would show as ***
        assert st["rig"] == "thesis-reference-rig"
        srv.wait_pose()


def test_cli_activation_reaches_both_consoles(fleet):
    a, b, _role, url, admin = fleet
    rig = _storage(a)["rig"]
    v = _new_gravity_version(admin, rig, 0.021)
    gen = admin.generation(rig) + 1
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "cli.main", "rig", "activate", "--db", url, str(v.id),
                        "--author", "cli"], capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    for srv in (a, b):
        wait_for(lambda: _applied_generation(srv) == gen, 20, 0.02, f"generation {gen} on {srv.url}")
        assert np.allclose(srv.runtime.rig.gravity_C_m_s2, [0.0, 9.81, 0.021])
        assert srv.get("/api/status").json()["rig"]["origin"] == f"db:{rig}@{gen}"
        srv.wait_pose()  # the filter restarted on the new calibration and tracks


def test_activation_on_one_console_reaches_the_other(fleet):
    a, b, _role, _url, _admin = fleet
    rig = _storage(a)["rig"]
    store_a = a.runtime._store  # the console's own store (what its wizards save through)
    v = _new_gravity_version(store_a, rig, 0.032)
    store_a.activate(v.id, author="console a")
    gen = store_a.generation(rig)
    wait_for(lambda: _applied_generation(b) == gen, 20, 0.02, "the other console's pickup")
    assert np.allclose(b.runtime.rig.gravity_C_m_s2, [0.0, 9.81, 0.032])
    assert _storage(b)["notifications"] >= 2
    wait_for(lambda: _applied_generation(a) == gen, 20, 0.02, "the writing console's own pickup")


def test_console_that_loses_the_database_keeps_tracking_and_reconnects(pg_cluster, fleet):
    a, b, role, _url, admin = fleet
    # both consoles tracking and this test's credential verified by each before the outage (a
    # credential verified before keeps working while the database is away; an unknown one is a 503)
    for srv in (a, b):
        srv.wait_pose()
        rig = _storage(srv)["rig"]
    gen_before = admin.generation(rig)
    g_before = np.array(b.runtime.rig.gravity_C_m_s2)
    assert pg_cluster.set_login(role, False) >= 2  # both consoles' connections ended, logins refused
    try:
        for srv in (a, b):
            wait_for(lambda: not _storage(srv)["connected"], 20, 0.05, "the outage in /api/status")
            st = _storage(srv)
            assert st["outages"] >= 1 and "unavailable" in st["last_error"]
        # tracking goes on with the calibration in use
        t0 = b.wait_pose()["t_s"]
        # (a fresh tracking pose half a second on: on a loaded machine one read may catch a moment of
        # "stale", which is the freshness contract working, not the outage)
        later = wait_for(lambda: (p := b.get("/api/pose").json()) and p["t_s"] > t0 + 0.5
                         and p["status"] == "tracking" and p, 20, 0.05, "tracking poses during the outage")
        assert later["fresh"]
        # a read that needs the database says so, with a retry hint
        r = b.get("/api/calibrations")
        assert r.status_code == 503 and "unavailable" in r.json()["detail"] and r.headers["retry-after"]
        # meanwhile another site activates a new calibration
        v = _new_gravity_version(admin, rig, 0.043)
        admin.activate(v.id, author="site 2")
        assert admin.generation(rig) == gen_before + 1
        assert np.allclose(b.runtime.rig.gravity_C_m_s2, g_before)  # not seen yet
    finally:
        pg_cluster.set_login(role, True)
    for srv in (a, b):
        wait_for(lambda: _storage(srv)["connected"], 30, 0.05, "reconnection")
        wait_for(lambda: _applied_generation(srv) == gen_before + 1, 30, 0.05, "the missed activation")
        assert _storage(srv)["reconnects"] >= 1
        assert np.allclose(srv.runtime.rig.gravity_C_m_s2, [0.0, 9.81, 0.043])
        assert srv.get("/api/calibrations").status_code == 200
