"""Lifecycle: clean shutdown (no thread, port or pty left), the 3D view, calibrations from a real
SQLite store picked up while running, and the ``oitrack serve`` command."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import numpy as np
import pytest

from tests.server.conftest import LiveServer, make_settings, wait_for


def _fds() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            out.add(os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:
            pass
    return out


def _port_free(port: int) -> bool:
    """Nobody listens on ``port``: a server can bind it (SO_REUSEADDR, as every server does: closed
    connections may linger in TIME_WAIT, which is not a port left behind)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def test_clean_shutdown_leaves_nothing_behind(tmp_path):
    threads_before = set(threading.enumerate())
    fds_before = _fds()
    srv = LiveServer(make_settings(tmp_path, viser_port=0)).start()
    srv.wait_pose()
    st = srv.get("/api/status").json()
    pty, view_port = st["device"]["url"], st["view3d_port"]
    assert view_port and httpx.get(f"http://127.0.0.1:{view_port}/", timeout=5).status_code == 200
    assert srv.post("/api/recordings/start", json={"name": "at-shutdown"}).status_code == 201
    names = {t.name for t in threading.enumerate()}
    assert {"oitrack-fusion", "pty-streamer", "oitrack-recorder", "oitrack-view3d"} <= names
    assert any(n.startswith("oitrack-serial-reader") for n in names)
    ws = srv.ws("/ws/pose")  # a client still connected at shutdown
    ws.recv_obj(timeout=5)
    srv.stop()
    with pytest.raises(Exception):  # the server closed it (going away)
        while True:
            ws.recv_obj(timeout=5)
    ws.close()  # ends the client's own reader thread
    wait_for(lambda: set(threading.enumerate()) <= threads_before, 10, 0.05, "every thread to end")
    wait_for(lambda: _port_free(srv.port) and _port_free(view_port), 10, 0.05, "the ports to be free")
    wait_for(lambda: not any(p.startswith("/dev/pts/") or p == "/dev/ptmx" for p in _fds() - fds_before), 5,
             what="the pty to be closed")
    assert pty not in _fds()
    # the recording running at shutdown was finished properly
    side = json.loads((tmp_path / "recordings" / "at-shutdown.json").read_text())
    assert side["complete"] and side["byte_count"] == (tmp_path / "recordings" / "at-shutdown.bin").stat().st_size


def test_view3d_draws_the_estimate(tmp_path):
    srv = LiveServer(make_settings(tmp_path, viser_port=0)).start()
    try:
        srv.wait_pose()
        view = srv.app.state.view3d
        wait_for(lambda: view.updates > 10, 30, what="3D view updates")
        assert view.last_error is None
        p = np.array(srv.get("/api/pose").json()["p_C"])
        assert np.linalg.norm(np.asarray(view._unit.position) - p) < 0.05  # follows the estimate
        assert view._ellipsoid.visible and min(view._ellipsoid.scale) > 0
        assert "tracking" in view.gui_status.content
        assert set(view._rays) == {0, 1}
        # live plots carry the history (uPlot data: x then the series)
        wait_for(lambda: len(view.gui_rates.data[0]) >= 3, 30, what="the rates plot")  # 2 placeholder zeros
        assert np.allclose(view.gui_rates.data[1][-1], 250.0, rtol=0.02)  # IMU frames per device second (against now)
        wait_for(lambda: len(view.gui_nis.data[0]) > 10, 30, what="the NIS plot")
        t, nis, bound = view.gui_nis.data
        from scipy.stats import chi2

        # the bound drawn is the chi-square 95 % quantile of the NIS's degrees of freedom (2 per blob)
        assert len(t) > 10 and min(abs(np.nanmax(bound) - chi2.ppf(0.95, d)) for d in range(2, 65, 2)) < 1e-9
        # read-only: no control widget reaches the runtime (controls are on the console page, behind
        # the operator role), and viser listens on loopback only
        assert not any(hasattr(view, a) for a in ("gui_filter", "gui_reset", "gui_scenario"))
        assert view.host == "127.0.0.1"
        n = view.updates
        wait_for(lambda: view.updates > n + 5, 60, what="more view updates")
    finally:
        srv.stop()


def test_ellipsoid_axes_match_the_covariance():
    from fusion import so3
    from server.view3d import ellipsoid_axes

    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 3))
    P = A @ A.T * 1e-6
    wxyz, axes = ellipsoid_axes(P, n_sigma=3.0)
    R = so3.quat_to_rot(wxyz)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # P = R diag((axes/3)^2) R^T
    np.testing.assert_allclose(R @ np.diag((axes / 3.0) ** 2) @ R.T, P, atol=1e-15)


def test_calibration_activated_in_the_store_is_picked_up(tmp_path):
    from storage import open_store

    db = tmp_path / "oitrack.db"
    srv = LiveServer(make_settings(tmp_path, db=db, storage_poll_s=0.1)).start()
    try:
        srv.wait_pose()
        st = srv.get("/api/status").json()
        rig_name = st["rig"]["name"]
        assert st["rig"]["origin"] == f"db:{rig_name}@0"  # a fresh database got the built-in rig
        cal = srv.get("/api/calibrations").json()
        assert cal["rig"] == rig_name and cal["items"] == [] and cal["database"] == str(db)
        # another process (here: another store object) activates a new gyroscope calibration
        store = open_store(db)
        doc = store.active_rig_doc(rig_name)
        bias = np.asarray(doc["imu"]["gyro_bias_rad_s"]) + 1e-3
        v = store.add_version(rig_name, "gyro", None, {
            "imu.gyro_bias_rad_s": bias.tolist(),
            "imu.gyro_g_sensitivity_rad_s_per_m_s2": doc["imu"]["gyro_g_sensitivity_rad_s_per_m_s2"]},
            {"rms": 0.1}, None, "test", "hot reload", activate=True)
        gen = store.generation(rig_name)
        store.close()
        wait_for(lambda: srv.get("/api/status").json()["rig"]["origin"] == f"db:{rig_name}@{gen}", 10,
                 what="the new calibration to be used")
        st = srv.get("/api/status").json()
        assert st["counters"]["rig_reloads"] == 1
        np.testing.assert_allclose(srv.runtime.rig.imu.gyro_bias_rad_s, bias)
        cal = srv.get("/api/calibrations").json()
        assert [i["id"] for i in cal["items"]] == [v.id] and cal["items"][0]["active"]
        assert cal["active_generation"] == gen
        # the tracker restarted on the new rig (it initialises again) and tracks again
        seq = srv.get("/api/pose").json()["seq"]
        wait_for(lambda: (p := srv.get("/api/pose").json())["seq"] > seq + 250 and p["status"] == "tracking", 20,
                 what="tracking on the new rig")
        assert srv.runtime.tracker_health()["health"]["initialisations"] == 1
        # a recording is indexed in the store
        assert srv.post("/api/recordings/start", json={"name": "indexed"}).status_code == 201
        wait_for(lambda: srv.get("/api/status").json()["recording"]["bytes"] > 1000, 10, what="bytes")
        assert srv.post("/api/recordings/stop").status_code == 200
        with open_store(db) as store:
            recs = store.list_recordings()
        assert [r.path.endswith("indexed.bin") for r in recs] == [True] and recs[0].complete
    finally:
        srv.stop()


def test_oitrack_serve_prints_urls_and_stops_cleanly_on_ctrl_c(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "serve", "--http-port", "0", "--viser-port", "off",
                             "--recordings-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=env, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        lines = []
        port = code = None
        deadline = time.monotonic() + 60
        while code is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"console\s+http://127\.0\.0\.1:(\d+)/", line)
            port = int(m.group(1)) if m else port
            m = re.search(r"sign in\s+http://127\.0\.0\.1:(\d+)/login#code=(\S+)", line)
            code = m.group(2) if m else None
        assert port and code, "".join(lines)
        assert any("built-in simulator" in ln for ln in lines)
        base = f"http://127.0.0.1:{port}"
        assert httpx.get(f"{base}/api/pose", timeout=5).status_code == 401  # no credential
        # the printed one-time link signs a browser in (a session cookie), once
        with httpx.Client(base_url=base, timeout=5) as browser:
            r = browser.post("/api/auth/login", json={"code": code}, headers={"Origin": base})
            assert r.status_code == 200 and r.json()["role"] == "admin", r.text
            assert browser.post("/api/auth/login", json={"code": code}, headers={"Origin": base}).status_code == 401
            wait_for(lambda: browser.get("/api/pose").status_code == 200, 30, 0.1, "a pose from the CLI console")
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, out
        assert "stopped" in out and "Traceback" not in out
        assert _port_free(port)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("args,message", [
    (["--filter", "kalman"], "filter: unknown filter 'kalman'"),
    (["--rig", "/nonexistent/rig.json"], "rig file not found"),
    (["--http-port", "99999"], "http_port"),
])
def test_oitrack_serve_bad_arguments_are_one_line(args, message):
    p = subprocess.run([sys.executable, "-m", "cli.main", "serve", *args], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2
    err = p.stderr.strip()
    assert message in err and len(err.splitlines()) == 1
