"""The wizards page in a real browser (Debian's headless Chromium through Playwright): the accelerometer
and the camera wizards walked from the list to a saved version against the simulator (4x real time).

Screenshots go to ``tmp_path`` and, when ``OITRACK_SCREENSHOT_DIR`` is set, are copied there.
"""
from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from tests.server.test_wizards_api import start_wizard_server, store_history

pytestmark = pytest.mark.browser


def _shot(page, tmp_path, name: str) -> None:
    path = tmp_path / f"wizard-{name}.png"
    page.screenshot(path=str(path), full_page=True)
    assert path.stat().st_size > 20_000
    out = os.environ.get("OITRACK_SCREENSHOT_DIR")
    if out:
        os.makedirs(out, exist_ok=True)
        shutil.copy(path, out)


def _text(page, sel: str) -> str:
    return page.text_content(sel) or ""


def _coloured_pixels(page, canvas_id: str) -> int:
    return page.evaluate("""(id) => {
        const c = document.querySelector('#' + id);
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && d[i + 2] > d[i] + 60) n++;
        return n; }""", canvas_id)


def _accept(page, author: str, note: str) -> None:
    assert f"saved as {author} (calibrator)" in _text(page, "#r-author")
    page.fill("#in-note", note)
    page.click("#btn-accept")
    page.wait_for_function("document.getElementById('s-state').textContent === 'accepted'", timeout=20000)
    page.wait_for_function("document.getElementById('saved-console').textContent.includes('now uses')",
                           timeout=20000)
    page.wait_for_function(f"document.getElementById('history').textContent.includes({author!r})", timeout=20000)


def test_accel_and_camera_wizards_from_start_to_saved_version(browser, tmp_path):
    srv = start_wizard_server(tmp_path)
    try:
        page = browser.new_page(viewport={"width": 1440, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        # signed in through the one-time link (as `oitrack serve` prints it), as a calibrator
        page.goto(srv.login_link("browser-tester", "calibrator").replace("/login#", "/login?next=%2Fwizards#"))
        page.wait_for_url(srv.url + "/wizards")
        page.wait_for_selector("#start-accel")
        assert "browser-tester (calibrator)" in _text(page, "#who")
        from server.wizards.catalog import WIZARD_INFO
        assert page.locator(".card.kind").count() == len(WIZARD_INFO)  # every kind, the pivot ones too
        assert "simulator" in _text(page, "#list-source") and "calib.db" in _text(page, "#list-db")
        _shot(page, tmp_path, "list")

        # --- accelerometer: start, refusal while the orientations are too few, compute, review, accept
        page.click("#kind-accel summary")
        page.fill("#opt-accel-target_coverage", "0.8")  # a full bar well past where the fit is determined
        page.click("#start-accel")
        page.wait_for_function("document.getElementById('s-state').textContent === 'collecting'", timeout=15000)
        assert "tumbling" in _text(page, "#s-source")
        page.wait_for_function("document.getElementById('s-reason').textContent.startsWith('Cannot compute yet')",
                               timeout=15000)
        assert page.is_disabled("#btn-compute")
        page.wait_for_function("document.getElementById('blobs-0') && "
                               "document.getElementById('blobs-0').textContent.includes('4 blobs')", timeout=15000)
        page.wait_for_function("Number(document.getElementById('s-imu').textContent) > 1500", timeout=20000)
        assert _coloured_pixels(page, "fig-sphere") > 50  # the gravity directions so far
        _shot(page, tmp_path, "accel-collecting")
        page.wait_for_function("document.getElementById('s-fraction').textContent === '100 %'", timeout=60000)
        assert not page.is_disabled("#btn-compute")
        _shot(page, tmp_path, "accel-ready")
        page.click("#btn-compute")
        page.wait_for_function("document.getElementById('s-state').textContent === 'review'", timeout=60000)
        page.wait_for_selector("#q-residual_rms_m_s2")
        page.wait_for_function("document.getElementById('r-against').textContent.includes('no stored version')",
                               timeout=15000)  # filled in by the review request
        assert "imu.accel_A" in _text(page, "#r-diff")
        _shot(page, tmp_path, "accel-review")
        _accept(page, "browser-tester", "accelerometer from the page")
        assert "version 1 of accel" in _text(page, "#saved")
        _shot(page, tmp_path, "accel-saved")
        acc = store_history(srv.db, "accel")
        assert len(acc) == 1 and acc[0].active and acc[0].author == "browser-tester"
        # the audit row of the accept names the signed-in principal, its role and the outcome
        row = srv.get("/api/audit", params={"action": "wizards.accept"}).json()["items"][0]
        assert (row["actor"], row["role"], row["outcome"]) == ("browser-tester", "calibrator", "ok 200")
        assert row["client"].startswith("127.0.0.1:") and row["target"].startswith("session_id=accel-")
        np.testing.assert_allclose(srv.runtime.rig.imu.accel_A, acc[0].params["imu.accel_A"], atol=1e-12)

        # --- camera 1 intrinsics with test-sized options from the page's option form
        page.click("text=back to the wizards")
        page.wait_for_selector("#start-camera")
        page.select_option("#idx-camera", "1")
        page.click("#kind-camera summary")
        page.fill("#opt-camera-min_views", "8")
        page.fill("#opt-camera-target_views", "12")
        page.click("#start-camera")
        page.wait_for_function("document.getElementById('s-state').textContent === 'collecting'", timeout=15000)
        assert "calibration_target" in _text(page, "#s-source") and "optical" in _text(page, "#s-source")
        assert "camera 1" in _text(page, "#s-target")
        page.wait_for_function("document.getElementById('s-reason').textContent.includes('too few views')",
                               timeout=15000)
        page.wait_for_function("document.querySelector('#s-stats .stat .v') && "
                               "parseInt(document.querySelector('#s-stats .stat .v').textContent) >= 3",
                               timeout=60000)
        assert _coloured_pixels(page, "fig-coverage") > 500 and _coloured_pixels(page, "fig-tilt") > 100
        assert "too few views" in _text(page, "#s-reason") and page.is_disabled("#btn-compute")
        _shot(page, tmp_path, "camera-collecting")
        page.wait_for_function("!document.getElementById('btn-compute').disabled", timeout=60000)
        page.click("#btn-compute")
        page.wait_for_function("document.getElementById('s-state').textContent === 'review'", timeout=60000)
        page.wait_for_selector("#q-rms_px")
        assert float(_text(page, "#q-rms_px").split()[0]) < 0.5
        assert "cameras[1].K" in _text(page, "#r-diff")
        _shot(page, tmp_path, "camera-review")
        _accept(page, "browser-tester", "camera 1 from the page")
        assert "version 1 of camera[1]" in _text(page, "#saved")
        _shot(page, tmp_path, "camera-saved")
        cam = store_history(srv.db, "camera")
        assert len(cam) == 1 and cam[0].index == 1 and cam[0].active
        np.testing.assert_allclose(srv.runtime.rig.cameras[1].K, cam[0].params["cameras[1].K"], atol=1e-9)
        assert srv.get("/api/status").json()["filter"]["name"] == "riekf"  # the camera wizard gave it back
        assert not errors, errors
    finally:
        srv.stop()
