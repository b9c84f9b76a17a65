"""The console page in a real browser (Debian's headless Chromium through Playwright)."""
from __future__ import annotations

import os
import shutil

import pytest

from tests.server.conftest import LiveServer, make_settings

pytestmark = pytest.mark.browser


def test_console_page_shows_live_numbers(browser, tmp_path):
    srv = LiveServer(make_settings(tmp_path, viser_port=0)).start()
    try:
        srv.wait_pose()
        page = browser.new_page(viewport={"width": 1440, "height": 900})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(srv.url + "/")
        page.wait_for_function("document.getElementById('px').textContent !== '-'", timeout=15000)
        first = page.text_content("#px")
        page.wait_for_function(f"document.getElementById('px').textContent !== {first!r}", timeout=15000)
        assert float(page.text_content("#pz")) > 200.0  # mm, in front of the camera
        page.wait_for_function("document.getElementById('f-status').textContent === 'tracking'", timeout=15000)
        page.wait_for_function("document.getElementById('f-rates').textContent.startsWith('250.0')", timeout=15000)
        page.wait_for_function("document.getElementById('conn').textContent.includes('connected')", timeout=15000)
        # the plots have drawn something (not only the 'waiting' text): many coloured pixels
        page.wait_for_timeout(500)  # lets a few frames of plots accumulate (not an assertion on time)
        coloured = page.evaluate("""() => {
            const c = document.getElementById('plot-pos');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && (d[i] > 150) !== (d[i + 2] > 150)) n++;
            return n; }""")
        assert coloured > 100
        # links: 3D view on the viser port, wizards, API docs
        view_port = srv.get("/api/status").json()["view3d_port"]
        assert page.get_attribute("#link-3d", "href").endswith(f":{view_port}/")
        assert page.get_attribute("a[href='/wizards']", "href") == "/wizards"
        # a control from the page: switch the filter
        page.select_option("#sel-filter", "mekf")
        page.wait_for_function("document.getElementById('f-name').textContent === 'mekf'", timeout=15000)
        # the device stops: no pose comes, the websocket's status message says so on the page
        assert srv.post("/api/control/device", json={"action": "stop"}).status_code == 200
        page.wait_for_function("document.getElementById('track').textContent.includes('no device is running')",
                               timeout=15000)
        assert srv.post("/api/control/device", json={"action": "start"}).status_code == 200
        page.wait_for_function("document.getElementById('f-status').textContent === 'tracking'", timeout=30000)
        shot = tmp_path / "console.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 20_000
        if os.environ.get("OITRACK_SCREENSHOT_DIR"):
            shutil.copy(shot, os.environ["OITRACK_SCREENSHOT_DIR"])
        assert not errors, errors
    finally:
        srv.stop()
