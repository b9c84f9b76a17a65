"""Concurrent writers (threads, two engines) and crash safety (a writer process dies before commit),
on both backends."""
import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from storage import open_store

REPO = Path(__file__).resolve().parents[2]


def test_concurrent_writers_keep_numbering(store, rig_id, db):
    other = open_store(db)  # a second engine on the same database: another "process" as far as the database is concerned
    n_each, errors = 15, []
    barrier = threading.Barrier(3)

    def writer(st, tag):
        try:
            barrier.wait()
            for k in range(n_each):
                st.add_version(rig_id, "gravity", 0, {"gravity_C_m_s2": [0.0, 9.81, k * 1e-3]}, {}, None, tag, str(k),
                               activate=(k % 3 == 0))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=writer, args=(st, tag)) for st, tag in
               ((store, "t1"), (store, "t2"), (other, "t3"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    other.close()
    assert errors == []
    h = store.history(rig_id, "gravity", 0)
    assert sorted(v.number for v in h) == list(range(1, 3 * n_each + 1))
    for tag in ("t1", "t2", "t3"):  # each writer's own versions are numbered in its order
        mine = [v for v in h if v.author == tag]
        assert [v.note for v in sorted(mine, key=lambda v: v.number)] == [str(k) for k in range(n_each)]
    assert sum(v.active for v in h) == 1
    assert store.generation(rig_id) == 3 * len(range(0, n_each, 3))


CHILD = textwrap.dedent("""
    import json, os, sys, time
    from sqlalchemy import event
    from storage import open_store
    db, mode = sys.argv[1], sys.argv[2]
    st = open_store(db)
    def before_commit(conn):
        if mode == "exit":
            os._exit(1)                     # dies inside the transaction, before COMMIT
        print("in-transaction", flush=True)  # parent kills us with SIGKILL now
        time.sleep(60)
    event.listen(st.engine, "commit", before_commit)
    big = {"imu.noise.accel_white_m_s2_rtHz": 0.03}
    st.add_version("bench", "noise", 0, big, {"blob": "x" * 200000}, None, "crash", "never", activate=True)
    print("committed?!", flush=True)
""")


@pytest.mark.parametrize("mode", ["exit", "kill"])
def test_crash_before_commit_leaves_previous_state(store, rig_id, db, backend, db_dump, mode):
    store.add_version(rig_id, "noise", 0, {"imu.noise.accel_white_m_s2_rtHz": 0.02}, {}, None, "a", "", activate=True)
    store.close()
    before = db_dump()
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, db, mode], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    if mode == "kill":
        line = proc.stdout.readline()
        assert line.strip() == "in-transaction", proc.stderr.read()
        os.kill(proc.pid, signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert "committed" not in out, err
    assert proc.returncode == (1 if mode == "exit" else -signal.SIGKILL), err
    if backend == "sqlite":
        con = sqlite3.connect(db)
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        con.close()
    assert db_dump() == before
    st = open_store(db)
    try:
        assert st.active(rig_id, "noise").params == {"imu.noise.accel_white_m_s2_rtHz": 0.02}
        assert st.generation(rig_id) == 1
        v = st.add_version(rig_id, "noise", 0, {"imu.noise.accel_white_m_s2_rtHz": 0.025}, {}, None, "a", "")
        assert v.number == 2  # the dead writer left no number behind
        assert json.loads(json.dumps(st.active_rig_doc(rig_id)))["imu"]["noise"]["accel_white_m_s2_rtHz"] == 0.02
    finally:
        st.close()
