"""The OpenIGTLink server of a running console (real app under uvicorn, simulator on a pty, real
sockets): pyigtl's client and a plain-socket client receive the estimates; versions, metadata,
queries, TDATA, STATUS, slow and reconnecting clients; the console page's OpenIGTLink card."""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import pyigtl

from fusion import so3
from server.igtl import messages as m
from server.igtl.server import IgtlItem
from server.igtl.transforms import BodyEstimate, named_transforms
from tests.server.conftest import LiveServer, make_settings, wait_for
from tests.server.igtl.conftest import NAME, estimates_matching, time_stamps_follow_device_time, tracking as _tracking
from tests.server.igtl.igtl_client import RawClient


def _history_at(srv, t_s: float):
    h = srv.runtime.history.since(t_s - 1e-7, 1)
    assert len(h["t_s"]) == 1 and abs(h["t_s"][0] - t_s) < 1e-6, f"no estimate at device time {t_s}"
    return {k: v[0] for k, v in h.items()}


def _matches(M_mm, row, tol_mm=0.01) -> bool:
    R = so3.quat_to_rot(row["q_BC"])
    return bool(np.allclose(M_mm[:3, 3], row["p_C"] * 1e3, atol=tol_mm) and np.allclose(M_mm[:3, :3], R, atol=2e-6))


def _igtl(srv) -> dict:
    return srv.get("/api/status").json()["igtl"]


def _client_info(srv, peer_port: int) -> dict | None:
    for c in _igtl(srv)["clients"]:
        if c["peer"].endswith(f":{peer_port}"):
            return c
    return None


def test_pyigtl_client_receives_version_1_transforms_of_the_estimates(igtl_srv):
    c = pyigtl.OpenIGTLinkClient("127.0.0.1", igtl_srv.igtl_port)
    try:
        msg = c.wait_for_message(NAME, timeout=30)
        assert msg is not None, "no TRANSFORM from the console"
        assert msg.header_version == 1 and msg.metadata == {}
        M = np.asarray(msg.matrix, dtype=float)
        assert so3.is_rotation(M[:3, :3], tol=1e-5)
        # the very pose of one estimate of the console, in mm: search the history for it
        hit = estimates_matching(igtl_srv, M)
        assert len(hit) == 1, f"{len(hit)} estimates match the received transform"
        assert abs(msg.timestamp - time.time()) < 30.0  # UTC seconds, as PLUS sends them
    finally:
        c.stop()


def test_version_2_with_metadata_after_the_client_speaks_version_2(igtl_srv):
    c = RawClient(igtl_srv.igtl_port)
    try:
        wait_for(lambda: c.messages("TRANSFORM"), 20, what="a TRANSFORM")
        first = c.messages()[0]
        assert first.header_version == 1 and first.message_type == "STATUS"  # the current state, on connecting
        q = m.HeaderOnlyMessage("GET_STATUS")
        q.header_version = 2
        c.send(q)
        def _v2():
            v = [x for x in c.messages("TRANSFORM") if x.header_version == 2]
            return v if len(v) >= 25 else None

        v2 = wait_for(_v2, 20, what="25 version-2 TRANSFORMs")
        # after the first version-2 message nothing is version 1 any more
        k = next(i for i, x in enumerate(c.messages()) if x.header_version == 2)
        assert all(x.header_version == 2 for x in c.messages()[k:])
        for msg in v2[:5]:
            md = msg.metadata
            assert md["TransformStatus"] == "OK" and md["TransformValid"] == "1" and md["TrackingStatus"] == "tracking"
            row = _history_at(igtl_srv, float(md["DeviceTime_s"]))
            assert _matches(msg.matrix, row)
            P = np.array([float(x) for x in md["PoseCovariance"].split()]).reshape(6, 6)
            S = np.diag([1e3] * 3 + [1.0] * 3)
            h = igtl_srv.runtime.history.since(float(md["DeviceTime_s"]) - 1e-7, 1)
            assert np.allclose(P, S @ h["P_pose"][0] @ S, rtol=1e-5, atol=1e-12)
            assert np.all(np.linalg.eigvalsh(P) > 0)
        # time stamps: the device instants on the host clock (differences = device-time differences)
        t_dev = np.array([float(x.metadata["DeviceTime_s"]) for x in v2])
        t_ts = np.array([x.timestamp for x in v2])
        assert np.all(np.diff(t_dev) > 0)
        assert np.median(np.diff(t_dev)) == pytest.approx(0.004)  # every estimate (250 Hz), not decimated
        time_stamps_follow_device_time(t_ts, t_dev)
        st = wait_for(lambda: [x for x in c.messages("STATUS") if x.header_version == 2], 10, what="the STATUS answer")
        assert st[0].device_name == "Tracker" and st[0].code == m.Code.OK
    finally:
        c.close()


def test_queries_are_answered(igtl_srv):
    c = RawClient(igtl_srv.igtl_port)
    try:
        wait_for(lambda: c.messages("TRANSFORM"), 20, what="a TRANSFORM")
        peer = c.sock.getsockname()[1]
        c.send(m.HeaderOnlyMessage("GET_TRANS", device_name="NoSuchTransform"))
        nf = wait_for(lambda: c.messages("STATUS", "NoSuchTransform"), 10, what="NOT_FOUND")
        assert nf[0].code == m.Code.NOT_FOUND and NAME in nf[0].status_string
        c.send(m.HeaderOnlyMessage("GET_TRANS", device_name=NAME))
        c.send(m.HeaderOnlyMessage("GET_STATUS"))
        c.send(m.HeaderOnlyMessage("GET_IMAGE", device_name="US"))
        bad = bytearray(m.HeaderOnlyMessage("GET_STATUS", device_name="Tampered").pack())
        bad[57] ^= 0xFF  # the last byte of the CRC
        c.sock.sendall(bytes(bad))
        wait_for(lambda: c.messages("STATUS", "US") and c.messages("STATUS", "Tampered"), 10, what="answers")
        assert c.messages("STATUS", "US")[0].code == m.Code.ILLEGAL_INSTRUCTION
        assert c.messages("STATUS", "Tampered")[0].code == m.Code.CHECKSUM_ERROR
        info = wait_for(lambda: (lambda i: i if i and i["answered_by_type"].get("GET_STATUS") else None)(
            _client_info(igtl_srv, peer)), 10, what="counters")
        assert info["answered_by_type"] == {"GET_TRANS": 2, "GET_STATUS": 1, "GET_IMAGE": 1}
        assert info["received_by_type"]["GET_STATUS"] == 2 and info["bad_messages"] == 1
        st = [x for x in c.messages("STATUS", "Tracker")]
        assert st and st[-1].code == m.Code.OK
    finally:
        c.close()


def test_tdata_at_the_requested_rate_until_stopped(igtl_srv):
    c = RawClient(igtl_srv.igtl_port)
    try:
        wait_for(lambda: c.messages("TRANSFORM"), 20, what="a TRANSFORM")
        c.send(m.StartTrackingDataMessage(100, "Tracker", device_name="test"))
        td = wait_for(lambda: (lambda v: v if len(v) >= 12 else None)(c.messages("TDATA")), 30, what="12 TDATA")
        rts = c.messages("RTS_TDATA")
        assert rts and rts[0].status == 0
        # valid transforms only (the default): an estimate that is not tracking (a loaded machine's
        # fusion thread may fall behind for a moment) gives an empty TDATA, never a stale element
        full = [msg for msg in td if msg.elements]
        assert len(full) >= len(td) // 2, [msg.device_name for msg in td]
        for msg in td:
            assert msg.device_name == f"TDATA_{len(msg.elements)}Elem"
        for msg in full:
            assert [n for n, _ in msg.elements] == [NAME]
            assert so3.is_rotation(msg.elements[0][1][:3, :3], tol=1e-5)
        dt = np.diff([x.timestamp for x in td])
        # every 100 ms of device time (the 250 Hz stream: +-4 ms), whatever the host's timing; the time
        # stamps are device instants on the host clock, whose mapping may step by a millisecond or two
        # when it learns a smaller delay (sensor.clock_map), so a few intervals may be off by that
        assert abs(np.median(dt) - 0.1) < 0.0045 and np.mean(np.abs(dt - 0.1) < 0.0045) >= 0.75, dt
        assert np.all(np.abs(dt - 0.1) < 0.02), dt
        c.send(m.HeaderOnlyMessage("STP_TDATA", device_name="test"))
        wait_for(lambda: len(c.messages("RTS_TDATA")) >= 2, 10, what="the answer to STP_TDATA")
        n_td = len(c.messages("TDATA"))
        all_msgs = c.messages()
        k = [i for i, x in enumerate(all_msgs) if x.message_type == "RTS_TDATA"][1]
        assert not [x for x in all_msgs[k:] if x.message_type == "TDATA"]  # nothing after the answer
        n_tr = len(c.messages("TRANSFORM"))
        wait_for(lambda: len(c.messages("TRANSFORM")) > n_tr + 125, 20, what="half a second more")
        assert len(c.messages("TDATA")) == n_td
    finally:
        c.close()


def test_a_client_that_never_reads_loses_its_own_messages_only(igtl_srv):
    stalled = RawClient(igtl_srv.igtl_port, read=False, rcvbuf=4096)
    reader = RawClient(igtl_srv.igtl_port)
    try:
        sp, rp = stalled.sock.getsockname()[1], reader.sock.getsockname()[1]
        wait_for(lambda: (_client_info(igtl_srv, sp) or {}).get("dropped", 0) > 50, 90, 0.2,
                 "the stalled client to lose messages")
        a = _client_info(igtl_srv, sp)
        b = _client_info(igtl_srv, rp)
        assert b["dropped"] == 0 and b["transform_rate_hz"] > 0, b
        assert a["queued"] <= _igtl(igtl_srv)["queue_len"]
        # the reader got every TRANSFORM the server sent it (none lost in between)
        b = wait_for(lambda: (lambda i: i if i["sent_by_type"].get("TRANSFORM") == len(reader.messages("TRANSFORM"))
                               else None)(_client_info(igtl_srv, rp)), 20, what="the reader to catch up")
        assert _igtl(igtl_srv)["dropped_total"] >= a["dropped"]
    finally:
        stalled.close()
        reader.close()


def test_disconnect_and_reconnect(igtl_srv):
    before = _igtl(igtl_srv)["clients_total"]
    c = RawClient(igtl_srv.igtl_port)
    wait_for(lambda: c.messages("TRANSFORM"), 20, what="a TRANSFORM")
    port = c.sock.getsockname()[1]
    c.close()
    wait_for(lambda: _client_info(igtl_srv, port) is None, 10, what="the server to forget the client")
    c2 = RawClient(igtl_srv.igtl_port)
    try:
        wait_for(lambda: len(c2.messages("TRANSFORM")) > 10, 20, what="transforms after reconnecting")
        st = _igtl(igtl_srv)
        assert st["clients_total"] == before + 2
        assert st["transforms"] == [NAME] and st["bodies"]["Tool"]["code"] == m.Code.OK
        assert st["device_status"]["code"] == m.Code.OK
    finally:
        c2.close()


def test_status_page_fields(igtl_srv):
    c = pyigtl.OpenIGTLinkClient("127.0.0.1", igtl_srv.igtl_port)
    try:
        st = wait_for(lambda: (lambda s: s if s["clients"] and s["clients"][0]["transform_rate_hz"] > 0 else None)(
            _igtl(igtl_srv)), 20, 0.2, "a measured rate")
        cl = st["clients"][0]
        assert st["host"] == "127.0.0.1" and st["port"] == igtl_srv.igtl_port and st["send_valid_transforms_only"]
        assert cl["header_version"] == 1 and cl["tdata"] == {"active": False, "resolution_ms": None}
        assert cl["sent_by_type"]["TRANSFORM"] > 0 and cl["sent_by_type"]["STATUS"] >= 2
        # at most the IMU rate of the thesis rig (250 Hz; every estimate, fewer when some are stale under
        # load), measured over ~2 s (a little above 250 when a delayed batch lands inside the window)
        assert 0 < cl["transform_rate_hz"] < 400 and cl["rate_hz"] >= cl["transform_rate_hz"]
    finally:
        c.stop()


@pytest.mark.browser
def test_console_page_lists_openigtlink_clients(browser, igtl_srv, tmp_path):
    stalled = RawClient(igtl_srv.igtl_port, read=False, rcvbuf=4096)
    reader = RawClient(igtl_srv.igtl_port)
    try:
        page = browser.new_page(viewport={"width": 1440, "height": 1400})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(igtl_srv.login_link("browser-viewer", "viewer"))  # signs in, then the console
        page.wait_for_url(igtl_srv.url + "/")
        page.wait_for_function(f"document.getElementById('igtl-addr').textContent === '127.0.0.1:{igtl_srv.igtl_port}'",
                               timeout=15000)
        page.wait_for_function("document.querySelectorAll('#igtl-clients tr').length >= 2", timeout=15000)
        assert "ToolToTracker" in page.text_content("#igtl-transforms")
        page.wait_for_function("document.getElementById('igtl-state').textContent.startsWith('STREAMING')",
                               timeout=30000)
        # the reader's row: version 1, a measured rate; the stalled one loses messages
        rp, sp = reader.sock.getsockname()[1], stalled.sock.getsockname()[1]
        row = "Array.from(document.querySelectorAll('#igtl-clients tr')).find(r => r.cells[0].textContent.endsWith(':{p}'))"
        page.wait_for_function(f"(() => {{ const r = {row.format(p=rp)}; return r && parseFloat(r.cells[3].textContent) > 0; }})()",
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


# ---------------------------------------------------------------------------- device state


def test_device_stop_and_start_are_announced(live_server):
    srv = live_server(igtl_port=0)
    wait_for(lambda: _tracking(srv), 60, 0.1, "tracking")
    c = RawClient(srv.runtime.igtl.port)
    try:
        wait_for(lambda: c.messages("TRANSFORM"), 20, what="a TRANSFORM")
        assert srv.post("/api/control/device", json={"action": "stop"}).status_code == 200
        wait_for(lambda: [x for x in c.messages("STATUS", "Tracker") if x.code == m.Code.DISABLED], 10,
                 what="Tracker DISABLED")
        wait_for(lambda: [x for x in c.messages("STATUS", "Tool") if x.code == m.Code.DISABLED], 10,
                 what="Tool DISABLED")
        n = len(c.messages("TRANSFORM"))
        c.send(m.HeaderOnlyMessage("GET_TRANS", device_name=NAME))
        ans = wait_for(lambda: c.messages("STATUS", NAME), 10, what="the answer")
        assert ans[0].code == m.Code.DISABLED  # no last pose handed out
        assert len(c.messages("TRANSFORM")) == n
        assert srv.post("/api/control/device", json={"action": "start"}).status_code == 200
        wait_for(lambda: c.messages("STATUS", "Tracker")[-1].code == m.Code.OK, 30, what="Tracker OK again")
        wait_for(lambda: len(c.messages("TRANSFORM")) > n + 10, 60, what="transforms again")
        tool = [x.code for x in c.messages("STATUS", "Tool")]
        assert tool[-1] == m.Code.OK
    finally:
        c.close()


def test_data_that_stops_is_a_time_out_not_a_pose(tmp_path):
    """The device stays connected but sends nothing (its stream ends): no current pose."""
    from server.components import default_components
    from sim.pty_stream import PtyStreamer
    from sim.sensor_unit import SensorUnitSim

    comps = dataclasses.replace(default_components(), make_simulator=lambda rig, scenario, seed: PtyStreamer(
        SensorUnitSim(rig, scenario, seed), realtime=True, duration_s=3.0))
    srv = LiveServer(make_settings(tmp_path, igtl_port=0), comps).start()
    try:
        c = RawClient(srv.runtime.igtl.port)
        wait_for(lambda: c.messages("TRANSFORM"), 30, what="a TRANSFORM")

        def silent_for(seconds):  # a TIME_OUT that says the IMU data stopped that long ago
            return [x for x in c.messages("STATUS", "Tracker") if x.code == m.Code.TIME_OUT
                    and x.error_name == "NO_IMU" and (mt := re.search(r"no IMU data for (\d+) ms", x.status_string))
                    and float(mt.group(1)) >= seconds * 1e3]
        # (a loaded machine can stall the fusion thread for a fraction of a second: that is a TIME_OUT
        # too, then OK again; the end of the stream is the one that lasts)
        wait_for(lambda: silent_for(1.5), 40, what="Tracker TIME_OUT for 1.5 s")
        tool = c.messages("STATUS", "Tool")
        assert tool[-1].code == m.Code.TIME_OUT and tool[-1].error_name == "NO_DATA"
        n_tr = len(c.messages("TRANSFORM"))
        c.send(m.HeaderOnlyMessage("GET_TRANS"))
        ans = wait_for(lambda: [x for x in c.messages("STATUS", "Tracker") if "no current pose" in x.status_string],
                       10, what="the answer")
        assert ans[0].code == m.Code.TIME_OUT and len(c.messages("TRANSFORM")) == n_tr
        n = len(c.messages("STATUS", "Tracker"))
        wait_for(lambda: len(c.messages("STATUS", "Tracker")) >= n + 2, 10, what="keep-alive STATUS")
        assert srv.get("/api/status").json()["device"]["connected"]  # connected all along
        c.close()
    finally:
        srv.stop()


def test_shutdown_is_announced(tmp_path):
    srv = LiveServer(make_settings(tmp_path, igtl_port=0)).start()
    c = RawClient(srv.runtime.igtl.port)
    wait_for(lambda: c.messages("STATUS"), 30, what="a STATUS")
    srv.stop()
    assert c.closed.wait(10)
    last = c.messages()[-1]
    assert last.message_type == "STATUS" and last.code == m.Code.SHUT_DOWN
    c.close()


# ---------------------------------------------------------------------------- units of the server


def _item(status: str, send_valid_only: bool) -> IgtlItem:
    b = BodyEstimate("tool", np.array([0.0, 0.0, 0.9]), np.eye(3), np.eye(6) * 1e-8, status)
    return IgtlItem(2.5, 1.7e9, named_transforms([b]), [], send_valid_only)


def test_send_valid_transforms_only():
    assert _item("lost", True).stream(1)[0] == b"" and _item("lost", True).stream(2)[1] == {}
    data, counts = _item("lost", False).stream(2)
    assert counts == {"TRANSFORM": 1}
    f = m.parse_header(data[:58])
    msg = m.decode(f, data[58:])
    assert msg.metadata["TransformStatus"] == "INVALID" and msg.metadata["TrackingStatus"] == "lost"
    assert _item("tracking", True).stream(1)[1] == {"TRANSFORM": 1}
    # TDATA: PLUS sends an empty TDATA when nothing is valid
    td = _item("lost", True).tdata(1)
    f = m.parse_header(td[:58])
    assert f["body_size"] == 0 and f["device_name"] == "TDATA_0Elem"


def test_settings_refuse_a_port_clash(tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="igtl_port and http_port must differ"):
        make_settings(tmp_path, http_port=18944, igtl_port=18944)


def test_serve_refuses_a_busy_igtl_port_in_one_line(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        p = subprocess.run([sys.executable, "-m", "cli.main", "serve", "--http-port", "0", "--viser-port", "off",
                            "--igtl-port", str(port), "--recordings-dir", str(tmp_path)], capture_output=True,
                           text=True, timeout=120)
    assert p.returncode != 0
    lines = [x for x in p.stderr.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and f"cannot listen for OpenIGTLink on 127.0.0.1:{port}" in lines[0], p.stderr


def test_a_non_loopback_openigtlink_address_warns_once(tmp_path, capsys):
    from cli.serve import open_igtl_socket
    from server.igtl.server import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10") and not is_loopback("tracker.local")
    sock = open_igtl_socket(make_settings(tmp_path, igtl_port=0))
    sock.close()
    assert capsys.readouterr().err == ""
    sock = open_igtl_socket(make_settings(tmp_path, igtl_port=0, igtl_host="0.0.0.0"))
    try:
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("warning: OpenIGTLink has no authentication")
        assert f"0.0.0.0:{sock.getsockname()[1]}" in err[0]
    finally:
        sock.close()
    assert open_igtl_socket(make_settings(tmp_path)) is None
