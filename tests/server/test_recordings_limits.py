"""Recordings are bounded (issue #13, "Unbounded growth": no size/duration cap, no free-space check,
no delete): they stop themselves at a limit, need free space to start, can be deleted, and a
retention setting removes old ones."""
from __future__ import annotations

import os
import time

from tests.server.conftest import wait_for


def _status(srv) -> dict:
    return srv.get("/api/status").json()


def test_a_recording_stops_itself_at_its_size_limit(live_server):
    srv = live_server(recording_max_bytes=64 * 1024)
    srv.wait_pose()
    r = srv.post("/api/recordings/start", json={"name": "capped"})
    assert r.status_code == 201, r.text
    wait_for(lambda: not _status(srv)["recording"]["active"], 30, what="the recording to stop itself")
    last = _status(srv)["recording"]["last"]
    assert "size limit" in last["stopped_because"] and last["sidecar"]["complete"]
    size = srv.get("/api/recordings/capped").json()["size_bytes"]
    assert 64 * 1024 <= size < 64 * 1024 + 40_000  # the limit, plus what arrived before the next check
    assert srv.post("/api/recordings/stop").status_code == 409  # nothing to stop


def test_a_recording_needs_free_space(live_server):
    srv = live_server(recordings_min_free_bytes=1 << 49)  # 512 TiB: more than any test machine has
    srv.wait_pose()
    r = srv.post("/api/recordings/start", json={"name": "nospace"})
    assert r.status_code == 409 and "free disk space" in r.json()["detail"]
    assert not _status(srv)["recording"]["active"]
    assert srv.get("/api/recordings/nospace").status_code == 404  # nothing left behind


def test_delete_a_recording(live_server):
    srv = live_server()
    srv.wait_pose()
    assert srv.post("/api/recordings/start", json={"name": "gone"}).status_code == 201
    r = srv.http.delete("/api/recordings/gone")
    assert r.status_code == 409 and "being recorded" in r.json()["detail"]
    wait_for(lambda: _status(srv)["recording"]["bytes"] > 1000, 20, what="bytes")
    assert srv.post("/api/recordings/stop").status_code == 200
    r = srv.http.delete("/api/recordings/gone")
    assert r.status_code == 200 and sorted(r.json()["deleted"]) == ["gone.bin", "gone.json"]
    assert srv.get("/api/recordings/gone").status_code == 404
    assert srv.http.delete("/api/recordings/gone").status_code == 404
    assert srv.http.delete("/api/recordings/..%2Fx").status_code in (404, 422)


def test_retention_removes_old_recordings_but_never_the_active_one(live_server, tmp_path):
    rec = tmp_path / "recordings"
    rec.mkdir()
    old = time.time() - 3 * 86400
    for name in ("old-a", "old-b", "new"):
        (rec / f"{name}.bin").write_bytes(b"\x00" * 1000)
        (rec / f"{name}.json").write_text("{}")
    for name in ("old-a", "old-b"):
        os.utime(rec / f"{name}.bin", (old, old))
    srv = live_server(recordings_keep_days=1.0, recordings_max_total_bytes=1_000_000)
    ids = {r["id"] for r in srv.get("/api/recordings").json()}
    assert ids == {"new"}  # applied at start: the two older than a day are gone
    assert not (rec / "old-a.json").exists()
    srv.wait_pose()
    assert srv.post("/api/recordings/start", json={"name": "live"}).status_code == 201
    wait_for(lambda: _status(srv)["recording"]["bytes"] > 1000, 20, what="bytes")
    assert srv.post("/api/recordings/stop").status_code == 200
    assert {r["id"] for r in srv.get("/api/recordings").json()} == {"new", "live"}
    assert _status(srv)["counters"]["recordings_deleted"] == 2
