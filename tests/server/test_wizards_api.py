"""The calibration wizards' API against the real console (uvicorn, simulator on a pty, SQLite store).

The simulator runs 4x faster than real time (``PtyStreamer(speed=4)`` through the
console's injectable components) and the wizards get test-sized options, so that a
whole calibration takes seconds. Results are checked against what the simulator
was built from: it makes its raw IMU counts and blobs from the console's own rig
(plus in-run biases and noise), so a calibration from its data must agree with
that rig within the result's own uncertainty.
"""
from __future__ import annotations

import dataclasses
import json
import threading

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from tests.server.conftest import LiveServer, make_settings, wait_for

SPEED = 4.0  # simulator pace: 4 s of device time per second


def fast_components(speed: float = SPEED):
    """The console's real components with the simulator streaming ``speed`` times faster than real time."""
    from server.components import default_components
    from sim.pty_stream import PtyStreamer
    from sim.sensor_unit import SensorUnitSim

    comps = default_components()
    return dataclasses.replace(comps, make_simulator=lambda rig, scenario, seed: PtyStreamer(
        SensorUnitSim(rig, scenario, seed), realtime=True, speed=speed))


def start_wizard_server(tmp_path, speed: float = SPEED, **kw) -> LiveServer:
    db = tmp_path / "calib.db"
    s = LiveServer(make_settings(tmp_path, db=db, storage_poll_s=0.2, **kw), fast_components(speed)).start()
    s.db = db
    # the device opens once the filter kernels are loaded (warming up): the tests start on the simulator
    try:
        wait_for(lambda: s.runtime.mode == "simulator", 60, 0.02, "the simulator to start")
    except BaseException:
        s.stop()
        raise
    return s


def session(srv, sid: str) -> dict:
    r = srv.get(f"/api/wizards/sessions/{sid}")
    assert r.status_code == 200, r.text
    return r.json()


def wait_session(srv, sid: str, pred, timeout: float = 60.0, what: str = "session condition") -> dict:
    return wait_for(lambda: (lambda d: d if pred(d) else None)(session(srv, sid)), timeout, 0.1, what)


def compute_and_wait(srv, sid: str, timeout: float = 60.0) -> dict:
    r = srv.post(f"/api/wizards/sessions/{sid}/compute")
    assert r.status_code == 202, r.text
    assert r.json()["state"] == "computing" and r.json()["job"]["status"] == "running"
    return wait_session(srv, sid, lambda d: d["state"] != "computing", timeout, "the compute job")


def store_history(db, kind: str) -> list:
    from storage import open_store

    with open_store(db) as st:
        name = st.list_rigs()[0].name
        return st.history(name, kind)


@pytest.fixture(scope="module")
def wiz_server(tmp_path_factory):
    s = start_wizard_server(tmp_path_factory.mktemp("wiz"))
    yield s
    s.stop()


def _cancel_open(srv) -> None:
    for d in srv.get("/api/wizards/sessions").json()["items"]:
        if d["state"] not in ("accepted", "rejected", "cancelled"):
            srv.post(f"/api/wizards/sessions/{d['id']}/cancel")


# ------------------------------------------------------------------------------------------ catalog, errors


def test_catalog_lists_every_kind_with_bounds(wiz_server):
    from rig.fields import KINDS

    d = wiz_server.get("/api/wizards").json()
    kinds = {k["kind"]: k for k in d["kinds"]}
    assert set(kinds) == set(KINDS)
    assert d["simulated"] and d["mode"] == "simulator" and d["database"].endswith("calib.db") and d["rig"]
    cam = kinds["camera"]
    assert cam["index_name"] == "camera" and cam["index_choices"] == [0, 1] and cam["default_index"] == 0
    assert kinds["stereo"]["index_choices"] == [1] and kinds["accel"]["index_name"] is None
    assert kinds["marker_body"]["scenarios"] == ["static_orientations", "calibration_motion"]
    mv = next(o for o in cam["options"] if o["name"] == "min_views")
    assert mv["min"] >= 4 and mv["default"] == 15 and mv["type"] == "int"
    assert all(s["instructions"] for k in kinds.values() for s in k["steps"])
    assert "/api/wizards/sessions" in wiz_server.get("/openapi.json").json()["paths"]


@pytest.mark.parametrize("body, loc", [
    ({"kind": "lens"}, "kind"),
    ({"kind": "camera", "index": 2}, "index"),  # the rig has cameras 0 and 1
    ({"kind": "stereo", "index": 0}, "index"),  # stereo is camera i >= 1 w.r.t. camera 0
    ({"kind": "accel", "index": 1}, "index"),
    ({"kind": "camera", "options": {"min_views": 2}}, "options"),  # below what determines the intrinsics
    ({"kind": "camera", "options": {"min_views": 8.5}}, "options"),
    ({"kind": "camera", "options": {"min_views": True}}, "options"),
    ({"kind": "camera", "options": {"distortion": "fisheye"}}, "options"),
    ({"kind": "accel", "options": {"min_views": 8}}, "options"),  # not an accel option
    ({"kind": "camera", "options": {"min_views": 20, "target_views": 10}}, "options"),
    ({"kind": "camera", "extra": 1}, "extra"),
])
def test_start_refuses_bad_input_with_422(wiz_server, body, loc):
    r = wiz_server.post("/api/wizards/sessions", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, list) and loc in detail[0]["loc"] and detail[0]["msg"]
    assert not [d for d in wiz_server.get("/api/wizards/sessions").json()["items"] if d["state"] == "collecting"]


def test_unknown_sessions_and_bad_requests(wiz_server):
    srv = wiz_server
    assert srv.get("/api/wizards/sessions/accel-000000").status_code == 404
    assert srv.post("/api/wizards/sessions/accel-000000/compute").status_code == 404
    assert srv.get("/api/wizards/sessions/not%20an%20id").status_code == 422
    assert srv.get("/api/wizards/history", params={"kind": "lens"}).status_code == 422
    with pytest.raises(InvalidStatus) as e:
        connect(f"{srv.ws_url}/ws/wizards/accel-000000")
    assert e.value.response.status_code == 404


def test_refusals_before_enough_data_and_state_errors(wiz_server):
    srv = wiz_server
    r = srv.post("/api/wizards/sessions", json={"kind": "camera", "index": 1, "options": {"min_views": 8}})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        assert r.json()["state"] == "collecting" and r.json()["index"] == 1
        # a second session of the same kind: 409 naming the open one
        r2 = srv.post("/api/wizards/sessions", json={"kind": "camera"})
        assert r2.status_code == 409 and sid in r2.json()["detail"]
        # another kind that needs another simulator scenario: refused while this one collects
        r3 = srv.post("/api/wizards/sessions", json={"kind": "accel"})
        assert r3.status_code == 409 and "calibration_target" in r3.json()["detail"]
        # not enough views yet: compute is refused with the wizard's reason, the session keeps collecting
        r = srv.post(f"/api/wizards/sessions/{sid}/compute")
        assert r.status_code == 409 and "too few views" in r.json()["detail"]
        assert session(srv, sid)["progress"]["reason"].startswith("too few views")
        # a single-step wizard has no next step; nothing to review, accept or reject yet
        r = srv.post(f"/api/wizards/sessions/{sid}/advance", json={})
        assert r.status_code == 409 and "last step" in r.json()["detail"]
        assert srv.get(f"/api/wizards/sessions/{sid}/review").status_code == 409
        r = srv.post(f"/api/wizards/sessions/{sid}/accept", json={"author": "test"})
        assert r.status_code == 409 and "nothing to accept" in r.json()["detail"]
        assert srv.post(f"/api/wizards/sessions/{sid}/reject").status_code == 409
        assert srv.post(f"/api/wizards/sessions/{sid}/accept", json={"bogus": 1}).status_code == 422
        assert srv.post(f"/api/wizards/sessions/{sid}/accept", json={"against": "x"}).status_code == 422
        assert srv.post(f"/api/wizards/sessions/{sid}/accept", json={}).status_code == 409
    finally:
        r = srv.post(f"/api/wizards/sessions/{sid}/cancel")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert srv.post(f"/api/wizards/sessions/{sid}/cancel").status_code == 409
    assert srv.get(f"/api/wizards/sessions/{sid}").json()["state"] == "cancelled"  # still readable


# ------------------------------------------------------------------------------------------ end to end


def test_accel_wizard_end_to_end_saves_a_version_the_console_uses(wiz_server):
    from calib_wizard.algorithms.accel import compare_calibrations

    srv = wiz_server
    rig = srv.runtime.rig
    before = srv.get("/api/status").json()["simulator"]["scenario"]
    # a full bar at 80 % of the sphere: the wizard's minimum (9 orientations, spread 0.04) comes long before the
    # fit is determined (it refuses up to about 65-70 % coverage of the tumbling scenario)
    r = srv.post("/api/wizards/sessions", json={"kind": "accel", "options": {"target_coverage": 0.8}})
    assert r.status_code == 201, r.text
    d = r.json()
    sid = d["id"]
    try:
        # on the simulator the wizard switches to the tumbling scenario, and says so
        assert d["source"]["simulated"] and d["source"]["scenario"] == "tumbling"
        assert "tumbling" in d["source"]["message"]
        assert srv.get("/api/status").json()["simulator"]["scenario"] == "tumbling"
        # live progress over the websocket: the snapshot changes as frames come in (once the simulator plays
        # the new scenario: the frames of the move to it are skipped)
        wait_session(srv, sid, lambda d: d["live"]["items_fed"] > 0, 60, "frames of the tumbling scenario")
        with connect(f"{srv.ws_url}/ws/wizards/{sid}?rate_hz=10") as ws:
            msgs = [json.loads(ws.recv(timeout=10)) for _ in range(3)]
        assert [m["id"] for m in msgs] == [sid] * 3
        assert msgs[0]["version"] < msgs[1]["version"] < msgs[2]["version"]
        assert msgs[0]["progress"]["imu_samples"] < msgs[2]["progress"]["imu_samples"]
        # too early to compute: refused with the wizard's reason
        early = session(srv, sid)
        if not early["progress"]["ready"]:
            r = srv.post(f"/api/wizards/sessions/{sid}/compute")
            assert r.status_code == 409 and early["progress"]["reason"].split(":")[0] in r.json()["detail"]
        # the bar fills as gravity sweeps the sphere (its full bar is the wizard's target coverage)
        full = wait_session(srv, sid, lambda d: d["progress"]["fraction"] >= 1.0, 60, "full sphere coverage")
        p = full["progress"]
        assert p["ready"] and p["fraction"] > early["progress"]["fraction"]
        fb = p["feedback"]
        assert fb["sphere_coverage"] >= 0.8 and len(fb["directions_B"]) > 20
        assert np.allclose(np.linalg.norm(fb["directions_B"], axis=1), 1.0)
        assert p["residual"]["unit"] == "m/s^2" and p["residual"]["value"] > 0
        assert full["live"]["dropped"] == 0 and p["blobs_seen"] == {"0": 4, "1": 4}
        done = compute_and_wait(srv, sid)
        assert done["state"] == "review" and done["job"]["status"] == "done", done["job"]
        rv = srv.get(f"/api/wizards/sessions/{sid}/review").json()
        assert set(rv["fields"]) == {"imu.accel_A", "imu.accel_bias_m_s2"} and rv["index"] == 0
        assert rv["active_version"] is None  # nothing stored yet: the rig's own values are the active ones
        imu = rig.imu
        np.testing.assert_allclose(rv["current"]["imu.accel_A"], imu.accel_A, atol=1e-12)
        A, b = np.array(rv["fields"]["imu.accel_A"]), np.array(rv["fields"]["imu.accel_bias_m_s2"])
        for dd in rv["diff"]:
            new, old = np.array(dd["new"]), np.array(dd["old"])
            assert dd["max_abs_change"] == pytest.approx(np.abs(new - old).max(), rel=1e-9)
        q = rv["quality"]
        # the simulator's raw counts come from this rig's calibration, plus in-run biases of the
        # order of the thesis IMU's turn-on bias (<= 0.05 m/s^2) and white noise
        dA, db_ = compare_calibrations(A, b, imu.accel_A, imu.accel_bias_m_s2)
        assert dA < 4 * q["std_A_max"] + 5e-4
        assert db_ < 4 * np.sqrt(3) * q["std_bias_m_s2_max"] + 0.06
        assert 0 < q["residual_rms_m_s2"] < 0.2
        # accept: a new active version in the SQLite file, with note; the author is the principal (the
        # fixture's admin token), not a text field (an "author" sent is ignored)
        n_before = len(store_history(srv.db, "accel"))
        r = srv.post(f"/api/wizards/sessions/{sid}/accept", json={"author": "tester", "note": "tumbling run"})
        assert r.status_code == 200, r.text
        acc = r.json()
        assert acc["session"]["state"] == "accepted" and acc["version"]["number"] == n_before + 1
        hist = store_history(srv.db, "accel")
        assert len(hist) == n_before + 1
        v = hist[-1]
        assert v.active and v.author == "test-admin" and v.note == "tumbling run" and v.id == acc["version"]["id"]
        np.testing.assert_allclose(v.params["imu.accel_A"], A, atol=0)
        assert v.quality["residual_rms_m_s2"] == pytest.approx(q["residual_rms_m_s2"])
        h = srv.get(acc["history_url"]).json()
        assert h["items"][0]["id"] == v.id and h["items"][0]["active"]
        # the console picks it up: its rig comes from the store's new generation, with the new values
        gen = acc["version"]["generation"]
        wait_for(lambda: srv.get("/api/status").json()["rig"]["origin"].endswith(f"@{gen}"), 15,
                 what="the console to reload the calibration")
        np.testing.assert_allclose(srv.runtime.rig.imu.accel_A, A, atol=1e-12)
        np.testing.assert_allclose(srv.runtime.rig.imu.accel_bias_m_s2, b, atol=1e-12)
        # the session is over: the scenario that played before is back
        assert srv.get("/api/status").json()["simulator"]["scenario"] == before
        assert srv.post(f"/api/wizards/sessions/{sid}/accept", json={"author": "tester"}).status_code == 409
    finally:
        _cancel_open(srv)


def test_camera_wizard_reject_leaves_the_store_unchanged(wiz_server):
    srv = wiz_server
    rig = srv.runtime.rig
    opts = {"min_views": 8, "target_views": 10, "distortion": "none"}
    r = srv.post("/api/wizards/sessions", json={"kind": "camera", "index": 0, "options": opts})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        src = r.json()["source"]
        assert src["scenario"] == "calibration_target" and r.json()["options"]["min_views"] == 8
        # the inertial filter would try to initialise on the target at every exposure (slower than real
        # time): the optical tracker runs meanwhile, and the filter comes back when the session ends
        assert src["filter"] == "optical" and src["filter_before"] == "riekf" and "optical" in src["message"]
        assert srv.get("/api/status").json()["filter"]["name"] == "optical"
        ready = wait_session(srv, sid, lambda d: d["progress"]["ready"], 60, "enough target views")
        fb = ready["progress"]["feedback"]
        assert fb["n_views"] >= 8 and fb["n_tilted"] >= 3
        assert sum(fb["coverage"]["tilt_hist"]) == fb["coverage"]["n_views"]
        assert np.sum(fb["coverage"]["grid_counts"]) == 4 * fb["coverage"]["n_views"]  # 4 LEDs per view
        assert ready["live"]["items_skipped_settling"] > 0  # the move to the target is not taken as views
        res = ready["progress"]["residual"]
        assert res["unit"] == "px" and 0 <= res["value"] < 1.0  # the rig's intrinsics are the simulator's
        done = compute_and_wait(srv, sid)
        assert done["state"] == "review", done["job"]
        rv = srv.get(f"/api/wizards/sessions/{sid}/review").json()
        K = np.array(rv["fields"]["cameras[0].K"])
        K0 = rig.cameras[0].K
        q = rv["quality"]
        assert q["rms_px"] < 0.5 and q["n_views"] >= 8
        assert abs(K[0, 0] - K0[0, 0]) < 4 * q["std_fx_px"] + 1
        assert abs(K[1, 2] - K0[1, 2]) < 4 * q["std_cy_px"] + 1
        n_before = len(store_history(srv.db, "camera"))
        r = srv.post(f"/api/wizards/sessions/{sid}/reject")
        assert r.status_code == 200 and r.json()["state"] == "rejected" and r.json()["saved"] is None
        assert len(store_history(srv.db, "camera")) == n_before
        assert srv.get("/api/status").json()["filter"]["name"] == "riekf"
        assert srv.post(f"/api/wizards/sessions/{sid}/accept", json={"author": "x"}).status_code == 409
    finally:
        _cancel_open(srv)


def test_gyro_live_residual_agrees_with_the_fitted_bias(wiz_server):
    """The live 'uncorrected bias' (mean calibrated rate over every rest sample, computed by the console
    from the wizard's rest periods) and the bias the gyro calibration fits (least squares over the same
    periods; no g-sensitivity with only 3 orientations) estimate the same vector."""
    srv = wiz_server
    opts = {"min_orientations": 3, "target_static_s": 10}
    sid = srv.post("/api/wizards/sessions", json={"kind": "gyro", "options": opts}).json()["id"]
    try:
        d = wait_session(srv, sid, lambda d: d["progress"]["fraction"] >= 1 and (d["progress"]["residual"] or {})
                         .get("n", 0) >= 3, 60, "three rest periods")
        assert d["source"]["scenario"] == "static_orientations" and d["progress"]["feedback"]["n_intervals"] >= 3
        done = compute_and_wait(srv, sid)
        assert done["state"] == "review", done["job"]
        res = done["progress"]["residual"]  # the last snapshot before computing: the same rest periods
        rv = srv.get(f"/api/wizards/sessions/{sid}/review").json()
        b = np.array(rv["fields"]["imu.gyro_bias_rad_s"])
        b0 = srv.runtime.rig.imu.gyro_bias_rad_s
        q = rv["quality"]
        assert not q["g_sensitivity_estimated"] and q["n_intervals"] == res["n"]
        np.testing.assert_allclose(b - b0, res["vector"], atol=3 * q["std_bias_rad_s_max"])
        _stale_review_then_accept_by_the_principal(srv, sid, rv)
    finally:
        _cancel_open(srv)


def _stale_review_then_accept_by_the_principal(srv, sid: str, rv: dict) -> None:
    """Another version activated meanwhile (another console, the command line): accept refused with 409
    naming it, nothing stored; after computing again against it, accepted, authored by the principal."""
    from storage import open_store

    assert rv["active_version"] is None and not rv["stale"]
    with open_store(srv.db) as st:
        rig_name = st.list_rigs()[0].name
        other = st.add_version(rig_name, "gyro", 0, rv["fields"], {}, None, "someone-else", "from the CLI",
                               activate=True)
        n = len(st.history(rig_name, "gyro"))
    rv2 = srv.get(f"/api/wizards/sessions/{sid}/review").json()
    assert rv2["stale"] and rv2["active_version"] is None and rv2["active_now"]["id"] == other.id
    cal = srv.client("calibrator")
    r = cal.post(f"/api/wizards/sessions/{sid}/accept", json={"note": "stale"})
    assert r.status_code == 409, r.text
    assert f"version {other.number} (id {other.id}, by someone-else" in r.json()["detail"]
    assert "stale review" in r.json()["detail"]
    # the client's idea of what it reviewed must be the session's
    r = cal.post(f"/api/wizards/sessions/{sid}/accept", json={"against": other.id})
    assert r.status_code == 409 and "reload" in r.json()["detail"]
    assert len(store_history(srv.db, "gyro")) == n  # nothing stored
    assert srv.client("operator").post(f"/api/wizards/sessions/{sid}/accept", json={}).status_code == 403
    # review again: now against the version active now, and accepted by the calibrator's token
    assert cal.post(f"/api/wizards/sessions/{sid}/resume").status_code == 200
    done = compute_and_wait(srv, sid)
    assert done["state"] == "review", done["job"]
    rv3 = srv.get(f"/api/wizards/sessions/{sid}/review").json()
    assert rv3["active_version"]["id"] == other.id and not rv3["stale"]
    r = cal.post(f"/api/wizards/sessions/{sid}/accept", json={"note": "again", "against": other.id})
    assert r.status_code == 200, r.text
    hist = store_history(srv.db, "gyro")
    assert len(hist) == n + 1 and hist[-1].author == "test-calibrator" and hist[-1].active
    rows = srv.get("/api/audit", params={"action": "wizards.accept", "limit": 10}).json()["items"]
    assert [(x["actor"], x["role"], x["outcome"].split(":")[0]) for x in rows[:4]] == [
        ("test-calibrator", "calibrator", "ok 200"), ("test-operator", "operator", "denied 403"),
        ("test-calibrator", "calibrator", "refused 409"), ("test-calibrator", "calibrator", "refused 409")]
    assert rows[0]["target"] == f"session_id={sid}" and rows[0]["client"].startswith("127.0.0.1:")


def test_two_step_wizard_advance_switches_the_scenario(wiz_server):
    srv = wiz_server
    r = srv.post("/api/wizards/sessions", json={"kind": "marker_body"})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        assert srv.get("/api/status").json()["simulator"]["scenario"] == "static_orientations"
        assert session(srv, sid)["progress"]["step"] == "static"
        r = srv.post(f"/api/wizards/sessions/{sid}/advance", json={"force": False})
        assert r.status_code == 409 and "static orientations" in r.json()["detail"]
        r = srv.post(f"/api/wizards/sessions/{sid}/advance", json={"force": True})
        assert r.status_code == 200, r.text
        d = r.json()["session"]
        assert d["progress"]["step"] == "motion" and d["progress"]["step_index"] == 1
        assert d["source"]["scenario"] == "calibration_motion"
        assert srv.get("/api/status").json()["simulator"]["scenario"] == "calibration_motion"
        r = srv.post(f"/api/wizards/sessions/{sid}/compute")
        assert r.status_code == 409 and "motion step too short" in r.json()["detail"]
        # the websocket sends the ended session once more and closes
        with connect(f"{srv.ws_url}/ws/wizards/{sid}") as ws:
            json.loads(ws.recv(timeout=10))
            srv.post(f"/api/wizards/sessions/{sid}/cancel")
            states = []
            try:
                while True:
                    states.append(json.loads(ws.recv(timeout=10))["state"])
            except Exception:  # noqa: BLE001 - the server closed the socket
                pass
        assert states and states[-1] == "cancelled"
        assert srv.get("/api/status").json()["simulator"]["scenario"] != "calibration_motion"
    finally:
        _cancel_open(srv)


def test_without_a_database_results_cannot_be_saved(tmp_path):
    # the simulator starts in free-hand motion: the noise wizard switches it to rest, and the session skips,
    # by device time, every frame made before the rest began (tests/server/test_wizard_switch.py)
    srv = LiveServer(make_settings(tmp_path), fast_components()).start()
    try:
        d = srv.get("/api/wizards").json()
        assert d["database"] is None and d["rig"] is None
        sid = srv.post("/api/wizards/sessions", json={"kind": "noise", "options": {"min_duration_s": 10}}).json()["id"]
        assert srv.get("/api/status").json()["simulator"]["scenario"] == "static"
        wait_session(srv, sid, lambda d: d["progress"]["ready"], 60, "10 s at rest")
        done = compute_and_wait(srv, sid)
        assert done["state"] == "review", done["job"]
        rv = srv.get(f"/api/wizards/sessions/{sid}/review").json()
        # the white-noise densities of the simulated IMU are the rig's (the simulator's noise model)
        noise = srv.runtime.rig.imu.noise
        got = rv["fields"]["imu.noise.gyro_white_rad_s_rtHz"]
        assert got == pytest.approx(noise.gyro_white_rad_s_rtHz, rel=0.25)
        r = srv.post(f"/api/wizards/sessions/{sid}/accept", json={"author": "tester"})
        assert r.status_code == 503 and "--db" in r.json()["detail"]
        assert srv.get("/api/wizards/history").json()["items"] == []
        # a session still collecting when the console stops: its threads are joined, its taps removed
        r = srv.post("/api/wizards/sessions", json={"kind": "gyro"})
        assert r.status_code == 201, r.text
        assert any(c["peer"].startswith("wizard:gyro") for c in srv.get("/api/status").json()["clients"]["frames"])
    finally:
        srv.stop()
    assert not [t.name for t in threading.enumerate() if t.name.startswith("oitrack-wizard-")]
