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
        ctx = browser.new_context(viewport={"width": 1440, "height": 900})
        page = ctx.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        # signed out: the console sends the browser to the sign-in screen; the one-time link signs it in
        page.goto(srv.url + "/")
        page.wait_for_url("**/login?next=%2F")
        page.goto(srv.login_link("browser-operator", "operator"))
        page.wait_for_url(srv.url + "/")
        page.wait_for_function("document.getElementById('who') && "
                               "document.getElementById('who').textContent.includes('browser-operator (operator)')",
                               timeout=15000)
        assert "#code=" not in page.url and page.is_visible("#btn-reset") and page.is_visible("#card-rec")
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
        # links: the 3D view through the console (same origin, same sign-in), wizards, API docs
        assert page.get_attribute("#link-3d", "href") == "/view3d/"
        view = ctx.new_page()  # same browser session: the cookie opens viser's client and its socket
        sockets: list[str] = []
        view.on("websocket", lambda ws: sockets.append(ws.url))
        view.goto(srv.url + "/view3d/")
        view.wait_for_function("document.body.innerText.includes('tracking')", timeout=30000)  # viser's status line
        assert sockets == [f"{srv.ws_url_anon}/view3d"] and "Reset filter" not in view.inner_text("body")
        view.close()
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
        # sign out: back to the sign-in screen, and the console is closed to this browser again
        page.click("#btn-signout")
        page.wait_for_url("**/login")
        page.goto(srv.url + "/")
        page.wait_for_url("**/login?next=%2F")
        # a viewer sees the numbers but not the controls (the API refuses them anyway)
        page.goto(srv.login_link("browser-viewer", "viewer"))
        page.wait_for_url(srv.url + "/")
        page.wait_for_function("document.getElementById('px').textContent !== '-'", timeout=15000)
        assert not page.is_visible("#btn-reset") and not page.is_visible("#card-rec")
        assert not page.is_visible("#sel-filter") and page.is_visible("#card-pose")
        status = page.evaluate("""async () => (await fetch('/api/control/filter/reset', {method: 'POST'})).status""")
        assert status == 403
        assert not errors, errors
    finally:
        srv.stop()


def test_api_docs_render_offline(browser, shared_server):
    """/docs and /redoc from local assets: every request outside the console is refused (offline)."""
    srv = shared_server
    ctx = browser.new_context()
    outside: list[str] = []
    origin = srv.url

    def route(r):
        if r.request.url.startswith(origin):
            r.continue_()
        else:
            outside.append(r.request.url)
            r.abort()

    ctx.route("**/*", route)
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(srv.login_link("browser-docs", "viewer"))  # the docs need the viewer role, like every page
        page.wait_for_url(srv.url + "/")
        page.goto(srv.url + "/docs")
        page.wait_for_selector(".opblock", timeout=30000)  # Swagger UI drew the operations
        n_ops = page.locator(".opblock").count()
        assert n_ops >= 20, n_ops
        assert page.locator("text=Latest pose estimate").count() >= 1
        page.goto(srv.url + "/redoc")
        page.wait_for_selector("h2:has-text('Latest pose estimate')", timeout=30000)  # ReDoc drew them too
        assert not outside, outside
        assert not errors, errors
    finally:
        ctx.close()
