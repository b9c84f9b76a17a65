"""Control of the running console: filter, scenario, device, recordings, replay, and a slow client.
Each test has its own server (real app, simulator on a pty, real tracker)."""
from __future__ import annotations

import hashlib
import socket
import threading

import numpy as np
import pytest

from sensor.decoder import decode_bytes
from tests.server.conftest import wait_for

IMU_DT = 1.0 / 250.0


def _status(srv) -> dict:
    return srv.get("/api/status").json()


def test_switch_and_reset_filter(live_server):
    srv = live_server()
    srv.wait_pose()
    for name in ("mekf", "optical", "riekf"):
        r = srv.post("/api/control/filter", json={"name": name})
        assert r.status_code == 200 and r.json()["filter"] == name
        assert _status(srv)["filter"]["name"] == name
        # estimates of the new filter arrive (the optical tracker's at the camera rate)
        wait_for(lambda: srv.get("/api/pose").json().get("filter") == name, 20, what=f"an estimate of {name}")
    with srv.ws("/ws/pose") as ws:
        m = ws.objects(1, "pose")[0]
        assert m["filter"] == "riekf"
    before = _status(srv)["counters"]["tracker_resets"]
    r = srv.post("/api/control/filter/reset")
    assert r.status_code == 200 and _status(srv)["counters"]["tracker_resets"] == before + 1
    wait_for(lambda: srv.get("/api/pose").json().get("status") == "tracking", 20, what="tracking after reset")


def test_choose_scenario(live_server):
    srv = live_server()
    srv.wait_pose()
    r = srv.post("/api/control/scenario", json={"name": "static"})
    assert r.status_code == 200 and r.json()["scenario"] == "static"
    st = _status(srv)
    assert st["simulator"]["scenario"] == "static" and "tumbling" in st["simulator"]["scenarios"]
    # the simulator brings the motion to rest: the estimated velocity goes to (about) zero
    wait_for(lambda: np.linalg.norm(srv.get("/api/pose").json()["v_C"]) < 0.01, 20, 0.1, "the unit at rest")


def test_scenario_on_a_real_device_is_409(live_server):
    srv = live_server(device="loop://")  # a real pyserial URL (no data): not the simulator
    r = srv.post("/api/control/scenario", json={"name": "static"})
    assert r.status_code == 409 and "simulator" in r.json()["detail"]
    r = srv.get("/api/pose")
    assert r.status_code == 503 and "no estimate" in r.json()["detail"]
    st = _status(srv)
    assert st["device"]["mode"] == "device" and st["device"]["url"] == "loop://"
    assert st["simulator"] == {"active": False, "scenario": None, "scenarios": []}


def test_device_stop_start_restart(live_server):
    srv = live_server()
    srv.wait_pose()
    assert srv.post("/api/control/device", json={"action": "stop"}).status_code == 200
    st = _status(srv)
    assert st["device"]["mode"] is None and not st["device"]["connected"]
    names = [t.name for t in threading.enumerate()]
    assert not any(n.startswith("oitrack-serial-reader") or n == "pty-streamer" for n in names), names
    r = srv.get("/api/pose")
    assert r.status_code == 503 and "no device" in r.json()["detail"]
    assert srv.post("/api/control/device", json={"action": "stop"}).status_code == 409
    assert srv.post("/api/recordings/start", json={}).status_code == 409
    assert srv.post("/api/control/device", json={"action": "start"}).status_code == 200
    assert srv.post("/api/control/device", json={"action": "start"}).status_code == 409
    srv.wait_pose()
    wait_for(lambda: _status(srv)["device"]["frames"]["imu"] > 500, 20, what="2 s of frames")
    assert srv.post("/api/control/device", json={"action": "restart"}).status_code == 200
    srv.wait_pose()
    st = _status(srv)
    assert st["device"]["mode"] == "simulator" and st["device"]["connected"]
    assert st["device"]["frames"]["imu"] < 500  # a new source: its counters start over


def test_recording_start_stop_list_download_replay(live_server, tmp_path):
    srv = live_server()
    srv.wait_pose()
    r = srv.post("/api/recordings/start", json={"name": "take-1"})
    assert r.status_code == 201 and r.json()["id"] == "take-1"
    assert srv.post("/api/recordings/start", json={"name": "take-2"}).status_code == 409
    wait_for(lambda: _status(srv)["recording"]["bytes"] > 20_000, 20, what="1 s of recorded bytes")
    assert _status(srv)["recording"]["active"]
    # a recording in progress is listed but not downloadable yet
    assert srv.get("/api/recordings/take-1/download").status_code == 409
    r = srv.post("/api/recordings/stop")
    assert r.status_code == 200
    sidecar = r.json()["sidecar"]
    assert sidecar["complete"] and sidecar["schema"] == "oitrack.recording/1" and sidecar["rig"]["name"]
    assert sidecar["scenario"] == "freehand"
    items = srv.get("/api/recordings").json()
    assert [i["id"] for i in items] == ["take-1"] and items[0]["complete"] and not items[0]["active"]
    d = srv.get("/api/recordings/take-1/download")
    assert d.status_code == 200 and d.headers["content-type"] == "application/octet-stream"
    data = d.content
    assert len(data) == items[0]["size_bytes"] == sidecar["byte_count"]
    assert hashlib.sha256(data).hexdigest() == sidecar["sha256"]
    frames, stats = decode_bytes(data)
    # the wire stream as it came: only the frames cut by start/stop may be damaged
    assert stats.dropped_total <= 2 and stats.seq_gaps["imu"] == 0
    imu_t = np.array([f.t_s for f in frames if f.type == 1])
    assert len(imu_t) > 200
    np.testing.assert_allclose(np.diff(imu_t), IMU_DT, atol=1e-6)
    assert srv.get("/api/recordings/take-1/sidecar").json()["sha256"] == sidecar["sha256"]

    # replay it through the live pipeline, 4x real time
    r = srv.post("/api/control/replay", json={"id": "take-1", "speed": 4.0})
    assert r.status_code == 200, r.text
    assert r.json()["duration_s"] == pytest.approx(imu_t[-1] - imu_t[0], abs=0.05)
    st = _status(srv)
    assert st["device"]["mode"] == "replay" and st["replay"]["id"] == "take-1"
    assert srv.post("/api/recordings/start", json={}).status_code == 409  # record the live device only
    wait_for(lambda: _status(srv)["replay"]["finished"], 20, 0.05, "the replay to finish")
    # every frame of the recording went through the live decoder (the first and last may be cut)
    wait_for(lambda: _status(srv)["device"]["frames"]["imu"] >= len(imu_t) - 1, 5, what="the last frames")
    st = _status(srv)
    assert st["device"]["frames"]["imu"] <= len(imu_t) and st["device"]["dropped_total"] <= 2
    # the replayed stream was tracked: estimates at device times of the recording
    h = srv.get("/api/pose/history", params={"since": imu_t[0] - 1, "limit": 20000}).json()
    assert h["count"] > 0 and imu_t[0] <= h["t_s"][0] and h["t_s"][-1] <= imu_t[-1] + 1e-9
    assert srv.post("/api/control/replay/stop").status_code == 200
    assert _status(srv)["device"]["mode"] == "simulator"
    srv.wait_pose()


def test_slow_client_loses_its_own_messages_only(live_server):
    srv = live_server(ws_queue_len=100)
    srv.wait_pose()
    # a client that never reads, with a tiny receive buffer: the server's buffers for it fill up
    raw = socket.create_connection(("127.0.0.1", srv.port))
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    slow = srv.ws("/ws/pose", sock=raw)
    try:
        with srv.ws("/ws/pose", max_queue=None) as fast:
            def slow_dropping():
                cl = {c["peer"]: c for c in _status(srv)["clients"]["pose"]}
                me = cl.get("%s:%d" % slow.socket.getsockname()[:2])
                return me is not None and me["dropped"] > 50
            got = []
            ok = False
            while not ok:  # read the fast client meanwhile (it must not fall behind)
                got += fast.objects(25, "pose")
                ok = slow_dropping()
                assert len(got) < 250 * 60, "the slow client never lost messages"
            st = _status(srv)
            fast_peer = "%s:%d" % fast.socket.getsockname()[:2]
            mine = next(c for c in st["clients"]["pose"] if c["peer"] == fast_peer)
            assert mine["dropped"] == 0
            assert st["clients"]["pose_dropped_total"] >= 50
            # the fast client got every estimate, in order, without a hole
            t = np.array([m["t_s"] for m in got])
            np.testing.assert_allclose(np.diff(t), IMU_DT, atol=1e-6)
            # and the filter was not held up: nothing lost between acquisition and fusion
            assert st["device"]["dropped_slow_consumer"] == 0
    finally:
        slow.close_socket()


def test_replay_of_the_independent_sample_is_tracked(live_server, shared_dir, tmp_path):
    # a recording made by another simulator (no sidecar) replayed through the live pipeline
    rec_dir = tmp_path / "recordings"
    rec_dir.mkdir()
    (rec_dir / "freehand-20s.bin").write_bytes((shared_dir / "samples" / "freehand-20s.bin").read_bytes())
    srv = live_server()
    items = srv.get("/api/recordings").json()
    assert [i["id"] for i in items] == ["freehand-20s"] and not items[0]["has_sidecar"]
    assert srv.post("/api/control/replay", json={"id": "freehand-20s", "speed": 4.0}).status_code == 200
    wait_for(lambda: _status(srv)["replay"]["finished"], 30, 0.1, "the replay to finish")
    wait_for(lambda: _status(srv)["device"]["queued"] == 0, 10, what="fusion to catch up")
    st = _status(srv)
    assert st["device"]["dropped_total"] == 0 and st["device"]["dropped_slow_consumer"] == 0
    h = srv.get("/api/pose/history", params={"since": 6.0, "limit": 20000}).json()  # after 5 s of settling
    truth = np.loadtxt(shared_dir / "samples" / "freehand-20s.truth.csv", delimiter=",", skiprows=1)
    t = np.array(h["t_s"])
    assert len(t) > 250 * 10
    k = np.searchsorted(truth[:, 0], t)
    np.testing.assert_allclose(truth[k, 0], t, atol=1e-9)  # estimates at the IMU instants
    err = np.linalg.norm(np.array(h["p_C"]) - truth[k, 1:4], axis=1)
    print(f"replayed sample: position RMSE {np.sqrt(np.mean(err ** 2)) * 1e3:.2f} mm")
    assert np.sqrt(np.mean(err ** 2)) < 0.003  # m; the sample's README: about 0.4 mm for an EKF
