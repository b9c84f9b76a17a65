"""Several bodies through the console's interfaces: ``/api/bodies``, ``/api/pose?body=&relative_to=``,
the pose websocket carrying every body, freshness applied to every body and relative pose, and the
OpenIGTLink transform layer fed by the tracker's estimates (real app under uvicorn, the simulator's
navigation scenario on the navigation rig, the real RIEKF tracker)."""
from __future__ import annotations

from importlib import resources

import numpy as np
import pytest

from fusion import so3
from tests.server.conftest import LiveServer, make_settings, wait_for

NAV_RIG = resources.files("rig").joinpath("data/navigation-rig.json")


@pytest.fixture(scope="module")
def nav_server(tmp_path_factory):
    s = LiveServer(make_settings(tmp_path_factory.mktemp("nav"), rig=NAV_RIG, scenario="navigation",
                                 viser_port=0)).start()
    yield s
    s.stop()


def _all_tracking(srv):
    r = srv.get("/api/bodies")
    if r.status_code != 200:
        return None
    d = r.json()
    ok = all(b["latest"] is not None and b["latest"]["status"] == "tracking" for b in d["bodies"])
    return d if ok else None


def _fresh(srv, path="/api/pose", **params):
    """The first fresh answer of ``path`` (under load a pose may be stale for a moment: fusion behind)."""
    def ok():
        r = srv.get(path, params=params)
        return r.json() if r.status_code == 200 and r.json().get("fresh", True) else None
    return wait_for(ok, 120, 0.05, f"a fresh {path} {params}")


def _stylus_corrected(srv):
    """Every body tracking and the Stylus's quality in (a body that has just started is tracking
    before its first correction, whose residual and NIS it then lacks)."""
    d = _all_tracking(srv)
    s = d and next(b for b in d["bodies"] if b["name"] == "Stylus")["latest"]
    return d if s and s["rms_px"] is not None and s["nis_dof"] > 0 else None


def test_bodies_lists_the_rig_with_each_state(nav_server):
    d = wait_for(lambda: _stylus_corrected(nav_server), 240, 0.1, "every body tracking, the Stylus corrected")
    assert d["reference"] == "Reference"
    by = {b["name"]: b for b in d["bodies"]}
    assert set(by) == {"tool", "Reference", "Stylus"}
    assert by["tool"]["kind"] == "sensor_unit" and by["Stylus"]["kind"] == "tool" and by["Reference"]["reference"]
    assert by["Stylus"]["tip_X_m"] is not None and all(b["tracked"] for b in by.values())
    s = by["Stylus"]["latest"]
    assert s["fresh"] and s["state"] in ("tracking", "partly hidden") and len(s["markers_used"]) == 2
    assert s["rms_px"] is not None and 0 < s["rms_px"] < 3 and 0 < s["rms_mm"] < 3 and s["nis_dof"] > 0
    assert 0.2 < s["p_C"][2] < 3.0 and s["tip_C"]["r95_mm"] > 0
    assert {r["name"] for r in d["relative"]} == {"toolToReference", "StylusToReference"}
    # viewers may read, nobody else
    assert nav_server.client("viewer").get("/api/bodies").status_code == 200
    assert nav_server.client(None).get("/api/bodies").status_code == 401


def test_pose_of_a_body_relative_to_another(nav_server):
    wait_for(lambda: _all_tracking(nav_server), 240, 0.1, "every body tracking")
    srv = nav_server
    default = srv.get("/api/pose").json()  # unchanged: the Sensor Unit in C, plus every body
    assert default["body"] == "tool" and [b["name"] for b in default["bodies"]] == ["tool", "Reference", "Stylus"]
    r = _fresh(srv, body="Stylus", relative_to="Reference")
    assert r["body"] == "Stylus" and r["relative_to"] == "Reference" and r["status"] == "tracking" and r["fresh"]
    assert r["tip"]["r95_mm"] > 0 and np.linalg.norm(r["q"]) == pytest.approx(1.0, abs=1e-9)
    c = _fresh(srv, body="Stylus")
    assert c["relative_to"] is None and c["p_m"] == c["state"]["p_C"] and c["tip"] == c["state"]["tip_C"]
    # relative to a body that is not the rig's reference (computed at the request), and the unit by default
    u = _fresh(srv, body="Stylus", relative_to="tool")
    assert u["relative_to"] == "tool" and u["status"] in ("tracking", "coasting") and u["tip"] is not None
    ref = _fresh(srv, relative_to="Reference")
    assert ref["body"] == "tool" and ref["status"] in ("tracking", "coasting")


def test_relative_pose_composes_the_bodies_in_C(nav_server):
    wait_for(lambda: _all_tracking(nav_server), 240, 0.1, "every body tracking")
    p = _fresh(nav_server)  # one estimate: every body and relative pose at one instant
    by = {b["name"]: b for b in p["bodies"]}
    rel = {r["body"]: r for r in p["relative"]}["Stylus"]
    pS, qS = np.array(by["Stylus"]["p_C"]), np.array(by["Stylus"]["q_XC"])
    pR, qR = np.array(by["Reference"]["p_C"]), np.array(by["Reference"]["q_XC"])
    R_RC = so3.quat_to_rot(qR)
    np.testing.assert_allclose(rel["p_R"], R_RC.T @ (pS - pR), atol=1e-12)
    np.testing.assert_allclose(so3.quat_to_rot(np.array(rel["q_XR"])), R_RC.T @ so3.quat_to_rot(qS), atol=1e-12)
    tip_X = np.array(nav_server.get("/api/bodies").json()["bodies"][2]["tip_X_m"])
    np.testing.assert_allclose(rel["tip_R"]["p_m"], R_RC.T @ (pS + so3.quat_to_rot(qS) @ tip_X - pR), atol=1e-12)


@pytest.mark.parametrize("params, code, text", [
    ({"body": "Nope"}, 404, "no body 'Nope'"),
    ({"relative_to": "Nope"}, 404, "no body 'Nope'"),
    ({"body": "Stylus", "relative_to": "Stylus"}, 422, "relative to itself"),
    ({"body": "x" * 65}, 422, ""),
    ({"body": ""}, 422, ""),
])
def test_bad_body_names_are_clear_errors(nav_server, params, code, text):
    r = nav_server.get("/api/pose", params=params)
    assert r.status_code == code
    assert text in str(r.json()["detail"])
    if code == 404:
        assert "bodies: tool, Reference, Stylus" in r.json()["detail"]


def test_the_pose_websocket_carries_every_body(nav_server):
    wait_for(lambda: _all_tracking(nav_server), 240, 0.1, "every body tracking")
    with nav_server.ws("/ws/pose") as ws:
        poses = ws.objects(5, "pose")
    for p in poses:
        assert [b["name"] for b in p["bodies"]] == ["tool", "Reference", "Stylus"]
        assert {r["name"] for r in p["relative"]} == {"toolToReference", "StylusToReference"}
        assert p["reference"] == "Reference"
    ts = [p["t_s"] for p in poses]
    assert all(b["t_s"] == t for p, t in zip(poses, ts) for b in p["bodies"])  # every body at the IMU instant


def test_the_igtl_layer_names_every_body_from_the_estimate(nav_server):
    from server.igtl.transforms import bodies_of, named_transforms, rig_bodies, transform_names

    wait_for(lambda: _all_tracking(nav_server), 240, 0.1, "every body tracking")
    rt = nav_server.runtime
    est = rt.latest.est
    names, ref, tips = rig_bodies(rt.rig)
    tfs = named_transforms(bodies_of(est, rt.rig), ref)
    assert [t.name for t in tfs] == transform_names(names, ref, tips)
    by = {t.name: t for t in tfs}
    for n in ("ToolToTracker", "ReferenceToTracker", "StylusToTracker", "ToolToReference", "StylusToReference",
              "StylusTipToReference", "ToolTipToReference"):
        assert by[n].valid, n
    rel = est.relative_state("Stylus")
    np.testing.assert_allclose(by["StylusToReference"].M_mm[:3, 3], 1e3 * rel.p_R, atol=1e-9)
    np.testing.assert_allclose(by["StylusTipToReference"].M_mm[:3, 3], 1e3 * rel.tip_R.p_F, atol=1e-9)


@pytest.mark.slow
def test_a_silent_device_makes_every_body_and_relative_pose_not_fresh(live_server):
    from rig.io import load_rig
    from sim.sensor_unit import SensorUnitSim
    from sim.socket_stream import SocketStreamer

    dev = SocketStreamer(SensorUnitSim(load_rig(NAV_RIG), "navigation", seed=3)).start()
    try:
        srv = live_server(rig=NAV_RIG, device=dev.url)
        wait_for(lambda: _all_tracking(srv), 240, 0.1, "every body tracking")
        dev.silence()

        # "lost" (1 s without IMU data), not the first "stale": on a loaded machine the console's reader
        # may stall past the 100 ms IMU timeout with the device's last bytes still in the socket, and
        # recover when it reads them (correctly: fresh data arrived), so a first stale can be undone
        def lost():
            d = srv.get("/api/bodies").json()
            return d if all(b["latest"] is not None and b["latest"]["status"] == "lost" for b in d["bodies"]) else None

        d = wait_for(lost, 120, 0.01, "every body lost")
        assert all(not b["latest"]["fresh"] for b in d["bodies"])
        assert all(not r["fresh"] and r["status"] == "lost" for r in d["relative"])
        r = srv.get("/api/pose", params={"body": "Stylus", "relative_to": "Reference"}).json()
        assert not r["fresh"] and r["status"] == "lost" and r["reason"]
        assert not r["state"]["fresh"]
    finally:
        dev.stop()


def test_the_3d_view_draws_every_body_its_tip_and_the_reference(nav_server):
    view = nav_server.app.state.view3d
    wait_for(lambda: _all_tracking(nav_server), 240, 0.1, "every body tracking")
    n = view.updates
    wait_for(lambda: view.updates > n + 3, 240, what="3D view updates")
    assert view.last_error is None and set(view._bodies) == {"Reference", "Stylus"}
    assert set(view._tips) == {"tool", "Stylus"}  # the navigation rig's tips: the unit's and the stylus's
    d = _fresh(nav_server, "/api/bodies")
    by = {b["name"]: b["latest"] for b in d["bodies"]}
    for name in ("Reference", "Stylus"):
        h = view._bodies[name]
        assert h.visible and np.linalg.norm(np.asarray(h.position) - by[name]["p_C"]) < 0.05  # follows the estimate
    tip = view._tips["Stylus"]
    assert tip.visible and np.linalg.norm(np.asarray(tip.position) - by["Stylus"]["tip_C"]["p_m"]) < 0.05
    assert 1e-3 <= tip.scale[0] < 0.05  # the 95 % radius (at least 1 mm)
    assert "bodies: tool" in view.gui_status.content and "Stylus" in view.gui_status.content


@pytest.mark.browser
def test_the_console_shows_a_status_row_per_body(browser, nav_server):
    srv = nav_server
    wait_for(lambda: _all_tracking(srv), 240, 0.1, "every body tracking")
    page = browser.new_context(viewport={"width": 1440, "height": 900}).new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.login_link("browser-viewer", "viewer"))
    page.wait_for_url(srv.url + "/")
    page.wait_for_function("document.querySelectorAll('#bodies-rows tr').length === 3", timeout=30000)
    assert page.is_visible("#card-bodies")
    assert "reference: Reference" in page.text_content("#bodies-ref")
    rows = page.evaluate("""() => [...document.querySelectorAll('#bodies-rows tr')].map(tr => ({
        body: tr.dataset.body, cells: Object.fromEntries([...tr.querySelectorAll('td')].map(td => [td.dataset.f,
        td.textContent]))}))""")
    assert [r["body"] for r in rows] == ["tool", "Reference", "Stylus"]
    page.wait_for_function("""() => [...document.querySelectorAll("#bodies-rows td[data-f='state']")]
        .every(td => ['tracking', 'partly hidden'].includes(td.textContent))""", timeout=30000)
    rows = {r["body"]: r["cells"] for r in page.evaluate("""() => [...document.querySelectorAll('#bodies-rows tr')]
        .map(tr => ({body: tr.dataset.body, cells: Object.fromEntries([...tr.querySelectorAll('td')]
        .map(td => [td.dataset.f, td.textContent]))}))""")}
    assert rows["Stylus"]["markers"].endswith("of 4") and "/" in rows["Stylus"]["rms"]
    assert "\u00b1" in rows["Stylus"]["tip"] and rows["Reference"]["pr"] == "-"  # the reference is R itself
    z_mm = float(rows["Stylus"]["pc"].split(",")[2])
    assert 200 < z_mm < 3000  # in front of the cameras, in mm
    assert rows["Stylus"]["pr"] != "-"
    assert not errors, errors
