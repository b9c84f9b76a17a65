"""Wizard sessions are bounded (issue #13, "Unbounded growth": an open session buffered every frame
forever): in data held (device time, frames), in time (idle, age), and they free their data when
they end."""
from __future__ import annotations

import pytest

from bench.wizard_memory import session_memory, sim_frames
from calib_wizard.steps import make_wizard
from rig.io import default_rig
from server.hub import Channel
from server.wizards.catalog import WIZARD_INFO
from server.wizards.session import SessionLimits, WizardSession
from tests.server.conftest import wait_for
from tests.server.test_wizards_api import start_wizard_server


def _session(kind: str, limits: SessionLimits) -> WizardSession:
    info = WIZARD_INFO[kind]
    wizard = make_wizard(kind, default_rig(), **dict(info.defaults))
    channel = Channel("frames", lambda f: "", lambda f: f.t_s)  # not attached to a loop: a plain object
    return WizardSession(f"{kind}-000000", info, wizard, index=None, options=dict(info.defaults),
                         frame_channel=channel, active_state=lambda: ({}, None), limits=limits)


def test_a_session_stops_collecting_at_its_data_limit_and_says_so():
    s = _session("gyro", SessionLimits(max_data_s=12.0))
    try:
        fed = 0
        for frames in sim_frames(30.0):  # 30 s of the simulator's frames
            for i in range(0, len(frames), 250):
                s._feed(frames[i:i + 250])
            fed += len(frames)
        d = s.wizard.data()
        assert d.duration_s <= 12.0 + 1e-9 and d.duration_s > 10.0
        assert s.items_fed < 0.5 * fed and s.full and "wizard_max_data_s" in s.full
        assert any("limit of data" in n for n in s.notes)
        s.refresh()  # what the feeder thread does a few times a second
        assert s.snapshot()["live"]["full"] == s.full  # the page is told
    finally:
        s.close()


def test_the_item_limit_bounds_a_faster_device_too():
    s = _session("gyro", SessionLimits(max_items=2000))
    try:
        for frames in sim_frames(20.0):
            s._feed(frames)
        assert s.items_fed == 2000 and s.full
    finally:
        s.close()


@pytest.mark.slow
def test_memory_of_a_session_is_bounded_per_frame():
    # 20 s of frames fed fast (python -m bench.wizard_memory 10 measures 10 minutes)
    r = session_memory("gyro", 20 / 60)
    assert r["held_frames"] == r["frames"] and r["full"] is None
    assert r["bytes_per_frame"] < 400  # ~210 B over 10 min: IMU rows of 56 B, camera observations the rest
    capped = session_memory("gyro", 20 / 60, SessionLimits(max_data_s=5.0))
    assert capped["held_frames"] < 0.3 * capped["frames"] and capped["bytes"] < 0.5 * r["bytes"]


@pytest.mark.slow
def test_idle_and_old_sessions_are_cancelled_and_the_simulator_restored(tmp_path):
    srv = start_wizard_server(tmp_path, wizard_idle_s=2.0)
    try:
        wz = srv.app.state.wizards
        r = srv.post("/api/wizards/sessions", json={"kind": "accel"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert srv.get("/api/status").json()["simulator"]["scenario"] != "freehand"  # switched for the wizard
        s = wz.sessions[sid]  # read in-process: a GET would count as someone looking
        wait_for(lambda: s.state == "cancelled", 60, what="the idle session to be cancelled")
        assert any("nobody looked at it" in n for n in s.notes)
        wait_for(lambda: srv.get("/api/status").json()["simulator"]["scenario"] == "freehand", 20,
                 what="the scenario to come back")
        assert s.wizard.data().n_imu == 0  # an ended session holds no data
        # a session someone watches stays open; one that is too old does not
        wz.settings = wz.settings.model_copy(update={"wizard_idle_s": 3600.0, "wizard_max_age_s": 3.0})
        sid = srv.post("/api/wizards/sessions", json={"kind": "gyro"}).json()["id"]
        wait_for(lambda: srv.get(f"/api/wizards/sessions/{sid}").json()["state"] == "cancelled", 60,
                 what="the old session to be cancelled")
        assert any("open for more than" in n for n in srv.get(f"/api/wizards/sessions/{sid}").json()["notes"])
    finally:
        srv.stop()


def test_an_option_beyond_the_data_limit_is_refused(tmp_path):
    srv = start_wizard_server(tmp_path, wizard_max_data_s=600.0)
    try:
        r = srv.post("/api/wizards/sessions", json={"kind": "noise", "options": {"min_duration_s": 5000}})
        assert r.status_code == 422 and "wizard_max_data_s" in r.text
        r = srv.post("/api/wizards/sessions", json={"kind": "noise", "options": {"min_duration_s": 60}})
        assert r.status_code == 201
    finally:
        srv.stop()
