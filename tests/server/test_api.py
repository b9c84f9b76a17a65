"""REST and websocket interfaces of the running console (real app under uvicorn, simulator on a pty,
real RIEKF tracker). Read-only tests share one server."""
from __future__ import annotations

import json

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus

from tests.server.conftest import wait_for

IMU_DT = 1.0 / 250.0


def _poses(ws, n: int, timeout: float = 10.0) -> list[dict]:
    return ws.objects(n, "pose", timeout)


def test_pose_fields_and_covariance(shared_server):
    p = shared_server.wait_pose()
    for key in ("t_s", "p_C", "q_BC", "v_C", "a_b_B_m_s2", "w_b_B_rad_s", "P_pose", "status", "markers_used",
                "age_ms", "nis", "nis_dof", "nis_bound", "filter", "lag_ms", "sigma_p_m", "sigma_theta_rad"):
        assert key in p, key
    P = np.array(p["P_pose"])
    assert P.shape == (6, 6)
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
    assert np.linalg.eigvalsh(P).min() > -1e-12 * np.abs(P).max()  # a covariance: PSD
    np.testing.assert_allclose(p["sigma_p_m"], np.sqrt(np.diag(P)[:3]), rtol=1e-12)
    np.testing.assert_allclose(p["sigma_theta_rad"], np.sqrt(np.diag(P)[3:]), rtol=1e-12)
    assert np.linalg.norm(p["q_BC"]) == pytest.approx(1.0, abs=1e-9)
    assert len(p["p_C"]) == 3 and len(p["v_C"]) == 3
    assert p["status"] in ("initialising", "tracking", "coasting", "lost", "stale")
    assert p["filter"] == "riekf" and p["age_ms"] >= 0
    # the simulator's unit is in front of the reference camera (z along the optical axis)
    assert 0.2 < p["p_C"][2] < 3.0


def test_history_since_and_paging(shared_server):
    srv = shared_server
    p = srv.wait_pose()
    t0 = p["t_s"]
    wait_for(lambda: srv.get("/api/pose").json()["t_s"] > t0 + 0.2, what="0.2 s of estimates")
    h = srv.get("/api/pose/history", params={"since": t0 - 1e-9, "limit": 20000}).json()
    t = np.array(h["t_s"])
    assert h["count"] == len(t) > 40 and not h["more"]
    assert t[0] == pytest.approx(t0) and np.all(t > t0 - 1e-9)
    np.testing.assert_allclose(np.diff(t), IMU_DT, atol=1e-6)  # every estimate, in order, no gap
    assert np.array(h["p_C"]).shape == (len(t), 3) and np.array(h["q_BC"]).shape == (len(t), 4)
    assert h["P_pose"] is None
    # paging: limit cuts from the old end, `more` says so, since=last continues without overlap
    a = srv.get("/api/pose/history", params={"since": t0, "limit": 5, "cov": True}).json()
    assert a["count"] == 5 and a["more"]
    assert np.array(a["P_pose"]).shape == (5, 6, 6)
    b = srv.get("/api/pose/history", params={"since": a["t_s"][-1], "limit": 5}).json()
    np.testing.assert_allclose(b["t_s"], t[6:11])
    np.testing.assert_allclose(a["t_s"], t[1:6])
    # nothing after the newest estimate held
    empty = srv.get("/api/pose/history", params={"since": 1e9}).json()
    assert empty["count"] == 0 and empty["t_s"] == []


@pytest.mark.parametrize("params,field", [({}, "since"), ({"since": "abc"}, "since"), ({"since": "nan"}, "since"),
                                          ({"since": 0, "limit": 0}, "limit"),
                                          ({"since": 0, "limit": 10**6}, "limit")])
def test_history_rejects_bad_queries(shared_server, params, field):
    r = shared_server.get("/api/pose/history", params=params)
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert any(field in e["loc"] for e in detail) and all(e["msg"] for e in detail)


def test_status_counters_move(shared_server):
    srv = shared_server
    srv.wait_pose()
    a = srv.get("/api/status").json()
    wait_for(lambda: srv.get("/api/status").json()["device"]["frames"]["imu"] > a["device"]["frames"]["imu"] + 50,
             what="IMU frames")
    b = srv.get("/api/status").json()
    d = b["device"]
    assert d["mode"] == "simulator" and d["connected"] and d["url"].startswith("/dev/")
    assert d["frames"]["camera"] > a["device"]["frames"]["camera"]
    assert b["counters"]["estimates"] > a["counters"]["estimates"]
    assert set(d["dropped"]) == {"cobs", "crc", "unknown_type", "bad_length", "incomplete"}
    assert d["seq_gaps"]["imu"] == 0 and d["dropped_slow_consumer"] == 0
    # rates are measured on the device clock: the simulator's are exact
    assert b["rates"]["imu_hz"] == pytest.approx(250.0, rel=0.02)  # measured against now: a stalled reader dips it
    assert b["rates"]["camera_hz_by_index"] == {"0": pytest.approx(50.0), "1": pytest.approx(50.0)}
    assert b["rates"]["estimate_hz"] == pytest.approx(250.0, rel=0.01)
    assert b["filter"]["name"] == "riekf" and b["filter"]["status"] == "tracking"
    assert b["filter"]["nis_bound"] is not None and b["lag_ms"]["n"] > 0 and b["lag_ms"]["p50"] >= 0
    assert b["rig"]["name"] and b["rig"]["origin"] == "builtin" and b["simulator"]["scenario"] == "freehand"
    assert b["recording"]["active"] is False


def test_ws_pose_every_estimate_then_lower_rate(shared_server):
    srv = shared_server
    srv.wait_pose()
    with srv.ws("/ws/pose") as ws:
        full = _poses(ws, 60)
        t = np.array([m["t_s"] for m in full])
        np.testing.assert_allclose(np.diff(t), IMU_DT, atol=1e-6)  # 250 Hz: every estimate
        assert np.diff([m["seq"] for m in full]).tolist() == [1] * 59
        np.testing.assert_allclose(np.array(full[0]["P_pose"]).shape, (6, 6))
        # lower the rate by message: acknowledged, then 25 Hz of device time
        ws.send(json.dumps({"rate_hz": 25}))
        while (m := ws.recv_obj(timeout=5))["type"] != "ack":
            pass
        assert m["rate_hz"] == 25
        slow = _poses(ws, 26)
        ts = np.array([m["t_s"] for m in slow])
        assert (len(ts) - 1) / (ts[-1] - ts[0]) == pytest.approx(25.0, rel=0.05)
        # back to every estimate
        ws.send(json.dumps({"rate_hz": None}))
        while ws.recv_obj(timeout=5)["type"] != "ack":
            pass
        again = _poses(ws, 20)
        np.testing.assert_allclose(np.diff([m["t_s"] for m in again]), IMU_DT, atol=1e-6)


def test_ws_pose_rate_from_query(shared_server):
    srv = shared_server
    srv.wait_pose()
    with srv.ws("/ws/pose?rate_hz=10") as ws:
        ms = _poses(ws, 11)
    ts = np.array([m["t_s"] for m in ms])
    assert (len(ts) - 1) / (ts[-1] - ts[0]) == pytest.approx(10.0, rel=0.05)


@pytest.mark.parametrize("query", ["rate_hz=abc", "rate_hz=-5", "rate_hz=5000", "rate_hz=inf"])
def test_ws_pose_bad_query_is_a_422_handshake(shared_server, query):
    with pytest.raises(InvalidStatus) as e:
        shared_server.ws(f"/ws/pose?{query}")
    resp = e.value.response
    assert resp.status_code == 422
    assert "rate_hz" in json.loads(resp.body)["detail"]


def test_ws_pose_bad_messages_get_an_error_and_the_stream_goes_on(shared_server):
    srv = shared_server
    srv.wait_pose()
    with srv.ws("/ws/pose?rate_hz=50") as ws:
        for bad in ("not json", json.dumps([1, 2]), json.dumps({"rate": 5}), json.dumps({"rate_hz": "fast"}),
                    json.dumps({"rate_hz": -1})):
            ws.send(bad)
            while (m := ws.recv_obj(timeout=5))["type"] in ("pose", "status"):
                pass
            assert m["type"] == "error" and m["detail"]
        assert len(_poses(ws, 3)) == 3


def test_ws_frames_streams_decoded_frames(shared_server):
    srv = shared_server
    srv.wait_pose()
    with srv.ws("/ws/frames?types=camera") as ws:
        ms = [ws.recv_obj(timeout=5) for _ in range(10)]
    assert {m["type"] for m in ms} == {"camera"}
    assert {m["camera"] for m in ms} == {0, 1}
    b = np.array(ms[0]["blobs"])
    assert b.shape == (4, 3)  # x, y (px), size; the simulator's four markers
    with srv.ws("/ws/frames") as ws:
        kinds = {ws.recv_obj(timeout=5)["type"] for _ in range(40)}
    assert {"imu", "camera"} <= kinds
    with pytest.raises(InvalidStatus) as e:
        srv.ws("/ws/frames?types=imu,bogus")
    assert e.value.response.status_code == 422


@pytest.mark.parametrize("path,body,code", [
    ("/api/control/filter", {}, 422),
    ("/api/control/filter", {"name": "kalman"}, 422),
    ("/api/control/filter", {"name": "riekf", "extra": 1}, 422),
    ("/api/control/device", {"action": "explode"}, 422),
    ("/api/control/scenario", {"name": "moonwalk"}, 422),
    ("/api/control/replay", {"id": "../../etc/passwd"}, 422),
    ("/api/control/replay", {"id": "missing", "speed": 0}, 422),
    ("/api/control/replay", {"id": "missing"}, 404),
    ("/api/control/replay/stop", None, 409),
    ("/api/recordings/start", {"name": "bad name!"}, 422),
    ("/api/recordings/stop", None, 409),
])
def test_bad_control_inputs_are_4xx_with_a_message(shared_server, path, body, code):
    r = shared_server.post(path, json=body) if body is not None else shared_server.post(path)
    assert r.status_code == code, r.text
    detail = r.json()["detail"]
    text = detail if isinstance(detail, str) else "; ".join(e["msg"] for e in detail)
    assert len(text) > 5
    if body == {"name": "kalman"}:
        assert "riekf" in text and "optical" in text  # says what would be valid
    # the state is intact afterwards
    st = shared_server.get("/api/status").json()
    assert st["filter"]["name"] == "riekf" and st["device"]["mode"] == "simulator"


def test_malformed_json_body_is_422(shared_server):
    r = shared_server.post("/api/control/filter", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


@pytest.mark.parametrize("path,code", [("/api/recordings/nope", 404), ("/api/recordings/nope/download", 404),
                                       ("/api/recordings/bad%20id", 422), ("/api/recordings/x.json/download", 422),
                                       ("/api/recordings/..%2F..%2Fetc", 404)])
def test_bad_recording_ids(shared_server, path, code):
    r = shared_server.get(path)
    assert r.status_code == code, r.text
    assert r.json()["detail"]


def test_openapi_is_complete(shared_server):
    spec = shared_server.get("/openapi.json").json()
    paths = spec["paths"]
    for p in ("/api/pose", "/api/pose/history", "/api/status", "/api/control/filter", "/api/control/filter/reset",
              "/api/control/device", "/api/control/scenario", "/api/control/replay", "/api/control/replay/stop",
              "/api/recordings", "/api/recordings/start", "/api/recordings/stop", "/api/recordings/{rec_id}",
              "/api/recordings/{rec_id}/download", "/api/calibrations"):
        assert p in paths, p
        for method, op in paths[p].items():
            assert op.get("summary"), (p, method)
            assert "200" in op["responses"] or "201" in op["responses"], (p, method)
    assert paths["/api/pose"]["get"]["responses"]["503"]["content"]["application/json"]["schema"]
    assert "PosePublic" in spec["components"]["schemas"] and "StatusPublic" in spec["components"]["schemas"]
    for p, code in (("/api/control/scenario", "409"), ("/api/recordings/start", "409"),
                    ("/api/recordings/{rec_id}/download", "404"), ("/api/control/filter", "422")):
        assert code in paths[p]["post" if "control" in p or "start" in p else "get"]["responses"], (p, code)
    pose = spec["components"]["schemas"]["PosePublic"]["properties"]
    assert pose["P_pose"]["description"] and pose["q_BC"]["description"]


def test_pages_are_served(shared_server):
    r = shared_server.get("/")
    assert r.status_code == 200 and "oitrack" in r.text and "/web/console.js" in r.text
    for asset in ("/web/console.js", "/web/plots.js", "/web/style.css"):
        assert shared_server.get(asset).status_code == 200
    w = shared_server.get("/wizards")
    assert w.status_code == 200 and "wizard" in w.text.lower()
    assert shared_server.get("/docs").status_code == 200
