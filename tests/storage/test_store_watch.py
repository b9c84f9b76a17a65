"""RigWatcher.wait: activations made by another process are pushed (PostgreSQL NOTIFY) or polled
(SQLite); an unreachable database is a status, not an exception, and the watcher reconnects."""
import threading
import time

import numpy as np
import pytest
from sqlalchemy import event

from storage import open_store


def _grav(store, rig, gz, activate=True):
    return store.add_version(rig, "gravity", 0, {"gravity_C_m_s2": [0.0, 9.81, gz]}, {}, None, "a", "",
                             activate=activate)


def _wait_rig(watcher, timeout=20.0, stop=None):
    """Call ``watcher.wait`` until it returns a rig (bounded generously: machines differ 4x)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rig = watcher.wait(0.5, stop)
        if rig is not None:
            return rig
    raise AssertionError(f"no calibration change within {timeout} s: {watcher.status()}")


def test_wait_picks_up_another_writers_activation(store, rig_id, db, backend):
    # poll_s huge: on PostgreSQL only the NOTIFY can wake the watcher; SQLite polls every 50 ms
    poll_s = 3600.0 if backend == "postgresql" else 0.05
    with store.watch(rig_id, poll_s=poll_s) as w:
        assert np.allclose(w.current().gravity_C_m_s2, [0, 9.81, 0])
        assert w.status()["mode"] == ("notify" if backend == "postgresql" else "poll")
        writer = open_store(db)  # another engine: as another console or the CLI would be
        try:
            w.wait(0.2)  # first call: connects / polls; nothing changed
            _grav(writer, rig_id, 0.05)
            new = _wait_rig(w)
            assert np.allclose(new.gravity_C_m_s2, [0, 9.81, 0.05]) and w.generation == 1
            st = w.status()
            assert st["connected"] and st["last_error"] is None and st["last_change"]["generation"] == 1
            if backend == "postgresql":
                assert st["notifications"] == 1
            # two activations in a row: the watcher ends on the newest
            _grav(writer, rig_id, 0.06)
            _grav(writer, rig_id, 0.07)
            new = _wait_rig(w)
            if w.generation != 3:
                new = _wait_rig(w)
            assert np.allclose(new.gravity_C_m_s2, [0, 9.81, 0.07]) and w.generation == 3
        finally:
            writer.close()


@pytest.mark.parametrize("backend", ["postgresql"])
def test_notifications_only_for_committed_changes_of_our_rig(store, rig_id, db, rig_doc):
    other_rig = store.add_rig("other", rig_doc)
    with store.watch(rig_id, poll_s=3600.0) as w:
        w.wait(0.2)
        writer = open_store(db)
        try:
            # a commit that fails: rolled back, so the server never delivers its NOTIFY
            def boom(conn):
                raise RuntimeError("disk on fire")
            event.listen(writer.engine, "commit", boom)
            with pytest.raises(RuntimeError):
                _grav(writer, rig_id, 0.5)
            event.remove(writer.engine, "commit", boom)
            # another rig's activation is delivered (after the failed one, in commit order) but
            # is not ours: no change
            _grav(writer, other_rig, 0.1)
            deadline = time.monotonic() + 20
            while w.status()["notifications"] < 1 and time.monotonic() < deadline:
                assert w.wait(0.5) is None
            assert w.status()["notifications"] == 1 and w.generation == 0
            _grav(writer, rig_id, 0.2)
            assert np.allclose(_wait_rig(w).gravity_C_m_s2, [0, 9.81, 0.2])
            assert w.status()["notifications"] == 2
        finally:
            writer.close()


def test_outage_is_reported_and_the_watcher_reconnects(pg_cluster, pg_console_database, rig_doc):
    """The consoles' role is locked out of the database (connections ended, logins refused) while
    another site, still connected, activates a version: the watcher says it is disconnected,
    raises nothing, and once let back in catches up on the change it missed."""
    role, url, admin_url = pg_console_database
    console = open_store(url)
    admin = open_store(admin_url)
    try:
        rig_id = console.add_rig("bench", rig_doc)
        w = console.watch(rig_id, poll_s=3600.0, retry_min_s=0.05, retry_max_s=0.2)
        w.current()
        w.wait(0.2)
        assert w.status()["connected"]
        assert pg_cluster.set_login(role, False) >= 1  # at least the listening connection was ended
        deadline = time.monotonic() + 20
        while w.status()["connected"] and time.monotonic() < deadline:
            assert w.wait(0.2) is None
        st = w.status()
        assert not st["connected"] and st["outages"] == 1 and "unavailable" in st["last_error"]
        _grav(admin, rig_id, 0.3)  # made while the console cannot see the database
        for _ in range(3):  # still away: reports, never raises
            assert w.wait(0.1) is None and not w.status()["connected"]
        pg_cluster.set_login(role, True)
        new = _wait_rig(w)
        assert np.allclose(new.gravity_C_m_s2, [0, 9.81, 0.3])
        st = w.status()
        assert st["connected"] and st["last_error"] is None and st["reconnects"] == 1 and st["outages"] == 1
        # and pushes work again on the new connection
        _grav(admin, rig_id, 0.4)
        assert np.allclose(_wait_rig(w).gravity_C_m_s2, [0, 9.81, 0.4])
        w.close()
    finally:
        pg_cluster.set_login(role, True)
        console.close()
        admin.close()


def test_wait_returns_at_once_when_stopped(store, rig_id):
    stop = threading.Event()
    stop.set()
    with store.watch(rig_id, poll_s=3600.0) as w:
        assert w.wait(3600.0, stop) is None  # returns (the test's own timeout would fail it otherwise)
