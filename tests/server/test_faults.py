"""Faults of a live source: a ``socket://`` device (the virtual Sensor Unit behind TCP, read by real
pyserial) that goes silent, closes the connection, and comes back mid-stream; a fusion thread that fails.

What was seen (issue #13): with the device gone, ``GET /api/pose`` kept answering ``"status":
"tracking"`` with ``age_ms`` 10510 and ``/api/status`` kept the last rates. The freshness contract
(``server.freshness``): not ``tracking`` once the IMU data stops (within the IMU timeout, which comes from
the measured IMU interval and is bounded by the 200 ms contract; measured by ``bench/freshness.py``),
a ``status`` message on the pose websocket at once, rates that fall to 0, and a reported recovery.
"""
from __future__ import annotations

import threading

import pytest

from server.freshness import CONTRACT_S
from sim.sensor_unit import SensorUnitSim
from sim.socket_stream import SocketStreamer
from tests.server.conftest import LiveServer, components, make_settings, wait_for


class StatusLog:
    """Collects the ``status`` messages of a pose websocket in a thread (poses are only counted)."""

    def __init__(self, srv):
        self.ws = srv.ws("/ws/pose")
        self.status: list[dict] = []
        self.poses = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                m = self.ws.recv_obj(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - closed at the end
                return
            if m["type"] == "status":
                self.status.append(m)
            elif m["type"] == "pose":
                self.poses += 1

    def close(self):
        self._stop.set()
        self.ws.close()
        self._t.join(5)


@pytest.fixture
def device():
    dev = SocketStreamer(SensorUnitSim(None, "freehand", seed=3)).start()
    yield dev
    dev.stop()


def _pose(srv) -> dict:
    r = srv.get("/api/pose")
    assert r.status_code == 200, r.text
    return r.json()


def _tracking(srv) -> bool:
    p = srv.get("/api/pose")
    return p.status_code == 200 and p.json()["status"] == "tracking" and p.json()["fresh"]


def test_silent_closed_and_reopened_device(live_server, device):
    srv = live_server(device=device.url)
    wait_for(lambda: _tracking(srv), 30, what="tracking on the socket device")
    log = StatusLog(srv)
    try:
        wait_for(lambda: log.status, 10, what="the first status message")
        # the first message says how things stand: fresh here, unless a stall of a loaded machine made the
        # data late at that moment -- then the next change message must bring it back to fresh
        first = log.status[0]
        assert first["state"] in ("fresh", "stale") and first["fresh"] == (first["state"] == "fresh")
        wait_for(lambda: log.status[-1]["fresh"] and log.status[-1]["state"] == "fresh", 30, what="a fresh status")
        st = srv.get("/api/status").json()
        fr = st["freshness"]
        assert fr["state"] == "fresh" and fr["timeouts_from"] == "measured"
        # the IMU timeout follows the measured 4 ms interval and leaves room within the 200 ms contract
        assert fr["timeouts_ms"]["imu"] <= CONTRACT_S * 1e3 - 40 and fr["timeouts_ms"]["imu"] >= 50
        assert st["rates"]["imu_hz"] == pytest.approx(250, rel=0.05)
        assert st["threads"]["acquisition"]["alive"] and st["threads"]["fusion"]["alive"]

        # 1. connected but silent: a lost device (not "tracking" with a growing age_ms)
        device.silence()
        # (under load another reason may come first for a moment, e.g. fusion behind a starved reader)
        p = wait_for(lambda: (q := _pose(srv))["reason_code"] == "no_imu" and q, 10, 0.005, "no IMU data")
        assert p["fresh"] is False and p["status"] in ("stale", "lost")
        assert "no IMU data" in p["reason"]
        wait_for(lambda: any(m["reason_code"] == "no_imu" for m in log.status), 10, what="a status message")
        m = next(m for m in log.status if m["reason_code"] == "no_imu")
        assert m["fresh"] is False and m["status"] == "stale" and m["imu_age_ms"] > m["imu_timeout_ms"]
        # rates are measured against now: they fall to 0 within the 2 s window
        # (each rate has its own window end: wait for all three, not for the IMU's alone)
        wait_for(lambda: all(srv.get("/api/status").json()["rates"][k] == 0.0
                             for k in ("imu_hz", "estimate_hz", "camera_hz")), 10, what="rates 0")
        st = srv.get("/api/status").json()
        assert st["device"]["connected"] and st["freshness"]["state"] == "lost"  # silent > 1 s: lost
        assert _pose(srv)["status"] == "lost"

        # 2. data again: automatic recovery, reported
        n_status = len(log.status)
        device.resume()
        wait_for(lambda: _tracking(srv), 30, what="tracking again after the silence")
        wait_for(lambda: any(m["fresh"] for m in log.status[n_status:]), 10, what="the recovery message")
        rec = next(m for m in log.status[n_status:] if m["fresh"])
        assert rec["recovered_after_ms"] > 1000 and "recovered" in rec["reason"]
        st = srv.get("/api/status").json()
        assert st["counters"]["recoveries"] >= 1 and st["freshness"]["last_recovery"]["from"] == "no_imu"

        # 3. the connection closes and the device refuses new ones: lost, "device disconnected"
        device.disconnect()
        p = wait_for(lambda: (q := _pose(srv))["status"] != "tracking" and q, 10, 0.005, "a non-tracking pose")
        assert p["status"] in ("stale", "lost")
        wait_for(lambda: _pose(srv)["reason_code"] == "device_disconnected", 10, what="device disconnected")
        assert _pose(srv)["status"] == "lost" and not srv.get("/api/status").json()["device"]["connected"]
        wait_for(lambda: any(m["reason_code"] == "device_disconnected" for m in log.status), 10,
                 what="the disconnection on the websocket")

        # 4. re-opened mid-stream: the reader reconnects (back-off), tracking comes back
        device.reopen()
        wait_for(lambda: _tracking(srv), 40, what="tracking after the device came back")
        st = srv.get("/api/status").json()
        assert st["device"]["reconnects"] >= 1 and st["freshness"]["state"] == "fresh"
        assert st["counters"]["recoveries"] >= 2
        assert log.poses > 0
    finally:
        log.close()


class _FailingOnce:
    """A real serial source whose frame hand-over fails a few times (a bug outside the per-frame handler)."""

    def __init__(self, src, failures: int):
        self._src = src
        self.failures = failures

    def __getattr__(self, name):
        return getattr(self._src, name)

    def __setattr__(self, name, value):
        if name in ("_src", "failures"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._src, name, value)

    def get_frames(self, *a, **kw):
        frames = self._src.get_frames(*a, **kw)
        if frames and self.failures > 0:
            self.failures -= 1
            raise RuntimeError("injected fault in the fusion loop")
        return frames


def test_fusion_thread_failure_is_caught_counted_and_restarted(tmp_path, device):
    # what was seen: an exception in _fusion_loop ended fusion while /api/status still said running
    from dataclasses import replace

    base = components()
    comps = replace(base, make_source=lambda url, baud: _FailingOnce(base.make_source(url, baud), 2))
    srv = LiveServer(make_settings(tmp_path, device=device.url), comps).start()
    try:
        wait_for(lambda: srv.get("/api/status").json()["threads"]["fusion"]["restarts"] >= 2, 30,
                 what="two fusion restarts")
        fus = srv.get("/api/status").json()["threads"]["fusion"]
        assert fus["errors"] >= 2 and "injected fault" in fus["last_error"] and fus["last_error_utc"]
        wait_for(lambda: _tracking(srv), 30, what="tracking after the restarts")
        assert srv.get("/api/status").json()["threads"]["fusion"]["alive"]
    finally:
        srv.stop()


def test_fusion_stopped_is_reported_as_lost(tmp_path, device):
    from dataclasses import replace

    base = components()
    failing: list = []

    def make(url, baud):
        s = _FailingOnce(base.make_source(url, baud), 0)
        failing.append(s)
        return s

    srv = LiveServer(make_settings(tmp_path, device=device.url), replace(base, make_source=make)).start()
    try:
        wait_for(lambda: _tracking(srv), 30, what="tracking")
        rt = srv.runtime
        rt._fusion.backoff_min_s = rt._fusion.backoff_max_s = 3.0  # a long back-off to look at
        failing[-1].failures = 1
        p = wait_for(lambda: (q := _pose(srv))["reason_code"] == "fusion_stopped" and q, 10, 0.005,
                     "fusion stopped")
        assert p["status"] == "lost" and "injected fault" in p["reason"]
        assert srv.get("/api/status").json()["threads"]["fusion"]["alive"] is False
        wait_for(lambda: _tracking(srv), 30, what="tracking after the restart")
    finally:
        srv.stop()


def test_rates_and_timeouts_follow_the_device_not_the_rig(live_server):
    # cameras at 12.5 Hz (the hello and the frames say so) on a console whose rig says 50 Hz
    from sim.options import SimOptions

    dev = SocketStreamer(SensorUnitSim(None, "freehand", seed=3, options=SimOptions(cam_rate_hz=12.5))).start()
    try:
        srv = live_server(device=dev.url)
        wait_for(lambda: srv.get("/api/status").json()["rates"]["device_camera_hz"] == 12, 30,
                 what="the device's hello")  # a u16 on the wire: 12.5 Hz is announced as 12
        wait_for(lambda: srv.get("/api/status").json()["rates"]["camera_hz_by_index"].get("0", 0)
                 == pytest.approx(12.5, rel=0.02), 30, what="the measured camera rate")
        st = srv.get("/api/status").json()
        assert st["rates"]["rig_camera_hz"] == 50.0
        assert any(m.startswith("camera: the device says 12") and "rig says 50" in m for m in st["rates"]["mismatch"])
        to = st["freshness"]["timeouts_ms"]
        assert to["camera"] == pytest.approx(5 * 80.0, rel=0.05)  # 5 measured exposure intervals, not 5 x 20 ms
        assert to["imu"] == pytest.approx(25 * 4.0, rel=0.05)
    finally:
        dev.stop()
