"""``oitrack serve --estimate-time-offset``: the online camera time offset in ``/api/status``, the
pose messages (REST and websocket) and the console's plot (a signed-in headless Chromium)."""
from __future__ import annotations

import math

import pytest

from tests.server.conftest import LiveServer, make_settings, wait_for


@pytest.fixture(scope="module")
def td_server(tmp_path_factory):
    s = LiveServer(make_settings(tmp_path_factory.mktemp("tdsrv"), estimate_time_offset=True)).start()
    yield s
    s.stop()


def _tracking_status(srv):
    def ok():
        st = srv.get("/api/status").json()
        return st if st["filter"]["status"] == "tracking" and st["filter"]["time_offset"] else None
    return wait_for(ok, 60, 0.1, "tracking with a time offset")


def test_status_and_pose_carry_the_time_offset(td_server):
    st = _tracking_status(td_server)
    td = st["filter"]["time_offset"]
    n_cam = st["rig"]["cameras"]
    assert td["estimated"] is True and td["shared"] is True
    for key in ("offset_s", "std_s", "rig_offset_s", "residual_s"):
        assert len(td[key]) == n_cam
    assert td["rig_offset_s"] == [0.0] * n_cam  # the built-in rig: no latency, the simulator none
    sd = td["std_s"][0]
    assert 0.0 < sd <= 0.003 * (1 + 1e-6)  # at most the prior (3 ms)
    assert abs(td["offset_s"][0]) <= td["bound_s"] and 0.015 < td["bound_s"] < 0.025  # one measured 50 Hz frame
    assert td["clipped"] >= 0 and td["at_bound"] in (True, False)
    assert set(st["filter"]["health"]["time_offset"]) == set(td)  # the tracker's health, as it is
    pose = td_server.get("/api/pose").json()
    assert len(pose["time_offset_s"]) == 1 and math.isfinite(pose["time_offset_s"][0])
    assert 0.0 < pose["time_offset_std_s"][0] <= 0.003 * (1 + 1e-6)
    with td_server.ws("/ws/pose") as ws:
        msgs = ws.objects(3, type="pose")
    assert all(len(m["time_offset_s"]) == 1 for m in msgs)


def test_absent_without_the_option(shared_server):
    shared_server.wait_pose()
    st = shared_server.get("/api/status").json()
    assert st["filter"]["time_offset"] is None and "time_offset" not in st["filter"]["health"]
    assert shared_server.get("/api/pose").json()["time_offset_s"] is None


@pytest.mark.browser
def test_console_plots_the_time_offset(browser, td_server):
    _tracking_status(td_server)
    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(td_server.login_link("browser-viewer-td", "viewer"))
    page.wait_for_url(td_server.url + "/")
    page.wait_for_function("!document.getElementById('fig-td').hidden", timeout=30000)
    page.wait_for_function("document.getElementById('f-td').textContent.endsWith(' ms')", timeout=30000)
    text = page.text_content("#f-td")
    value, sd = (float(x) for x in text.removesuffix(" ms").split(" \u00b1 "))
    assert abs(value) <= 20.0 and 0.0 < sd <= 3.0  # ms
    # the plot drew its purple line and band (not only the 'waiting' text)
    coloured = """() => {
        const c = document.getElementById('plot-td');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && d[i] > 120 && d[i + 2] > 150 && d[i + 1] < 200) n++;
        return n; }"""
    page.wait_for_function(f"({coloured})() > 50", timeout=30000)
    assert not errors, errors
    ctx.close()
