"""The camera time-offset wizard in a real browser against the real console, on a simulator whose
camera frames show the scene 9 ms before their stamps (4x real time, SQLite store).

From the list to a saved version: the live rate-match estimate and its uncertainty on the page
(stat and trace), compute (the filter-likelihood refinement), the review of both cameras' fields,
accept; then, through the API and the store: one active version per camera, the console's rig
carries the offset and its tracker now fits every frame in at its exposure (out of sequence).
"""
from __future__ import annotations

import dataclasses

import pytest

from tests.server.conftest import LiveServer, make_settings, wait_for
from tests.server.test_wizards_api import session, store_history

pytestmark = pytest.mark.browser
TD_S = 0.009


def latency_server(tmp_path, td_s: float = TD_S, speed: float = 4.0) -> LiveServer:
    from server.components import default_components
    from sim.options import SimOptions
    from sim.pty_stream import PtyStreamer
    from sim.sensor_unit import SensorUnitSim

    comps = dataclasses.replace(default_components(), make_simulator=lambda rig, scenario, seed: PtyStreamer(
        SensorUnitSim(rig, scenario, seed, SimOptions(cam_time_offset_s=td_s)), realtime=True, speed=speed))
    db = tmp_path / "calib.db"
    s = LiveServer(make_settings(tmp_path, db=db, storage_poll_s=0.2), comps).start()
    s.db = db
    return s


def _text(page, sel: str) -> str:
    return page.text_content(sel) or ""


def test_time_offset_wizard_from_waving_to_a_compensating_console(browser, tmp_path):
    srv = latency_server(tmp_path)
    try:
        page = browser.new_page(viewport={"width": 1440, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        # signed in through the one-time link (as `oitrack serve` prints it), as a calibrator
        page.goto(srv.login_link("latency-tester", "calibrator").replace("/login#", "/login?next=%2Fwizards#"))
        page.wait_for_url(srv.url + "/wizards")
        page.wait_for_selector("#start-time_offset")
        assert "cameras[{i}].time_offset_s" in _text(page, "#kind-time_offset")
        page.click("#kind-time_offset summary")
        page.fill("#opt-time_offset-min_motion_s", "4")
        page.fill("#opt-time_offset-target_motion_s", "6")
        page.click("#start-time_offset")
        page.wait_for_function("document.getElementById('s-state').textContent === 'collecting'", timeout=15000)
        assert "calibration_motion" in _text(page, "#s-source") and "Wave the tool" in _text(page, "#s-steptitle")
        sid = page.evaluate("location.hash").split("/")[-1]
        # the live estimate and its uncertainty appear and the trace is drawn
        page.wait_for_function("document.getElementById('s-stats').textContent.includes('ms') && "
                               "!document.querySelector('#s-stats .stat .v').textContent.startsWith('-')",
                               timeout=90000)
        d = wait_for(lambda: (lambda x: x if x["progress"]["ready"] else None)(session(srv, sid)), 120, 0.2,
                     "enough motion to compute")
        fb = d["progress"]["feedback"]
        assert abs(fb["estimate_ms"] - 1e3 * TD_S) < 4 * fb["sigma_ms"] + 0.5, fb
        # the motion the match saw: how much of the scenario's rest and ramp (1 s + 2 s) it holds depends on
        # when the wizard started, so no fixed level; at rest there would be no estimate at all. The
        # "slow motion" warning is shown exactly when the reported angular acceleration is below 2 rad/s^2.
        acc = fb["angular_accel_rms_rad_s2"]
        assert fb["motion_s"] >= 4 and acc > 0.3, fb
        assert (acc < 2.0) == any("slow motion" in w for w in d["progress"]["warnings"]), (acc, d["progress"])
        # the trace of the estimate with its band (drawn once two estimates came in)
        page.wait_for_function("""() => { const c = document.getElementById('fig-offset');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
            for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && d[i + 2] > d[i] + 40) n++; return n > 100; }""",
                               timeout=60000)
        page.wait_for_function("!document.getElementById('btn-compute').disabled", timeout=30000)
        page.click("#btn-compute")
        page.wait_for_function("document.getElementById('s-state').textContent === 'review'", timeout=180000)
        page.wait_for_selector("#q-sigma_ms")
        diff = _text(page, "#r-diff")
        assert "cameras[0].time_offset_s" in diff and "cameras[1].time_offset_s" in diff
        rv = session(srv, sid)["review"]
        est, sd = rv["fields"]["cameras[0].time_offset_s"], rv["quality"]["sigma_ms"][0] / 1e3
        assert rv["indices"] == [0, 1] and rv["fields"]["cameras[1].time_offset_s"] == est
        assert sd < 0.5e-3 and abs(est - TD_S) < 4 * sd + 1e-4, (est, sd)
        page.screenshot(path=str(tmp_path / "wizard-time-offset-review.png"), full_page=True)
        assert "saved as latency-tester (calibrator)" in _text(page, "#r-author")
        page.click("#btn-accept")
        page.wait_for_function("document.getElementById('s-state').textContent === 'accepted'", timeout=20000)
        page.wait_for_function("document.getElementById('saved').textContent.includes('time_offset[1]')",
                               timeout=20000)
        page.wait_for_function("document.getElementById('saved-console').textContent.includes('now uses')",
                               timeout=20000)
        for i in (0, 1):
            h = store_history(srv.db, "time_offset")
            v = [x for x in h if x.index == i]
            assert len(v) == 1 and v[0].active and v[0].author == "latency-tester"
        # the console runs on the new rig: every frame is now moved back to its exposure and fitted in late
        wait_for(lambda: all(c.time_offset_s == est for c in srv.runtime.rig.cameras), 20, 0.1, "the new rig")
        n0 = srv.runtime.tracker_health()["health"].get("out_of_sequence_applied", 0)
        wait_for(lambda: srv.runtime.tracker_health()["health"].get("out_of_sequence_applied", 0) > n0 + 20, 30, 0.2,
                 "frames fitted in at their exposure")
        assert not errors, errors
    finally:
        srv.stop()
