"""The console page shows the OpenIGTLink server and its clients (Debian's headless Chromium)."""
from __future__ import annotations

import os
import shutil

import pytest

from tests.server.igtl.igtl_client import RawClient

pytestmark = pytest.mark.browser


def test_console_page_lists_openigtlink_clients(browser, igtl_srv, tmp_path):
    stalled = RawClient(igtl_srv.igtl_port, read=False, rcvbuf=4096)
    reader = RawClient(igtl_srv.igtl_port)
    try:
        page = browser.new_page(viewport={"width": 1440, "height": 1400})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(igtl_srv.url + "/")
        page.wait_for_function(f"document.getElementById('igtl-addr').textContent === '127.0.0.1:{igtl_srv.igtl_port}'",
                               timeout=15000)
        page.wait_for_function("document.querySelectorAll('#igtl-clients tr').length >= 2", timeout=15000)
        assert "ToolToTracker" in page.text_content("#igtl-transforms")
        assert page.text_content("#igtl-state").startswith("STREAMING")
        # the reader's row: version 1, a measured rate near the IMU rate; the stalled one loses messages
        rp, sp = reader.sock.getsockname()[1], stalled.sock.getsockname()[1]
        row = f"Array.from(document.querySelectorAll('#igtl-clients tr')).find(r => r.cells[0].textContent.endsWith(':{{p}}'))"
        page.wait_for_function(f"(() => {{ const r = {row.format(p=rp)}; return r && parseFloat(r.cells[3].textContent) > 150; }})()",
                               timeout=30000)
        page.wait_for_function(f"(() => {{ const r = {row.format(p=sp)}; return r && parseInt(r.cells[6].textContent) > 0; }})()",
                               timeout=90000)
        assert page.evaluate(f"{row.format(p=rp)}.cells[1].textContent") == "v1"
        assert page.evaluate(f"{row.format(p=rp)}.cells[6].textContent") == "0"
        shot = tmp_path / "console-igtl.png"
        page.locator("#card-igtl").screenshot(path=str(shot))
        assert shot.stat().st_size > 5_000
        if os.environ.get("OITRACK_SCREENSHOT_DIR"):
            shutil.copy(shot, os.environ["OITRACK_SCREENSHOT_DIR"])
        assert not errors, errors
    finally:
        stalled.close()
        reader.close()
