"""A wizard step after a switch of the simulator's scenario gets no frame of the old scenario, however late
the frames reach it (the race behind c4fa874: motion samples in the noise wizard's static step).

The delay is real: the console's fusion thread, which publishes the frames the wizard taps, is held
(the real tracker behind a gate: a consumer stalled as under load) while the simulator plays on in real
time, so the console's source queue fills with frames of the old scenario (made ahead of the switch) and
of the move to the new one; released, they all reach the session at once, after the switch. The
references are the simulator's own truth, recorded as it generates (an observer of the real simulator):
the Sensor Unit's velocity and pose for the static step, the schedule's record of which scenario made
which instant for a step that moves.
"""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from sensor.frames import CameraFrame, ImuFrame
from sim.pty_stream import PtyStreamer
from sim.sensor_unit import SensorUnitSim
from tests.server.conftest import LiveServer, make_settings, wait_for
from tests.server.test_wizards_api import SPEED, compute_and_wait, session, wait_session


class TruthRecordingSim(SensorUnitSim):
    """The real simulator; keeps the truth row (``t_s, p_C, q_BC, v_C, ...``) of every IMU instant it makes
    and the device time of the last chunk it handed to the streamer."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.rows: dict[int, np.ndarray] = {}
        self.last_t_s: float | None = None

    def chunks(self, duration_s=None):
        for chunk in super().chunks(duration_s):
            if chunk[2] is not None:
                self.rows[int(round(chunk[0] * 1e6))] = chunk[2]
            self.last_t_s = chunk[0]
            yield chunk


class HeldTracker:
    """The real tracker; ``step`` waits while ``go`` is clear (the fusion thread stalls with it)."""

    def __init__(self, inner, go: threading.Event):
        self._inner, self._go = inner, go

    def step(self, inp):
        self._go.wait()
        return self._inner.step(inp)

    def reset(self) -> None:
        self._inner.reset()

    def health(self) -> dict:
        return self._inner.health()


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    from server.components import default_components

    go = threading.Event()
    go.set()
    sims: list[TruthRecordingSim] = []

    def make_simulator(rig, scenario, seed):
        sims.append(TruthRecordingSim(rig, scenario, seed))
        return PtyStreamer(sims[-1], realtime=True, speed=SPEED)

    comps = default_components()
    real_tracker = comps.make_tracker
    comps = dataclasses.replace(comps, make_simulator=make_simulator,
                                make_tracker=lambda *a, **kw: HeldTracker(real_tracker(*a, **kw), go))
    srv = LiveServer(make_settings(tmp_path_factory.mktemp("held")), comps).start()  # freehand at the start
    srv.go, srv.sims = go, sims
    try:
        yield srv
    finally:
        go.set()
        srv.stop()


def _record_feed(srv, sid: str) -> list:
    """``(step, kind, t_s)`` of every item the session hands its wizard (installed while the fusion thread is
    held: nothing can have been fed yet)."""
    wiz = srv.app.state.wizards.sessions[sid].wizard
    fed, feed = [], wiz.feed

    def recording_feed(items):
        fed.extend((wiz.step, "imu" if isinstance(it, ImuFrame) else "cam" if isinstance(it, CameraFrame)
                    else "est", float(it.t_s)) for it in items)
        return feed(items)
    wiz.feed = recording_feed
    return fed


def _hold_through_the_switch(srv, switch_request):
    """Stall the fusion thread, ask for the switch, let the simulator play 1 s of device time past the new
    scenario's first frame, release; the switch's handle."""
    sim = srv.sims[-1]
    srv.go.clear()
    try:
        out = switch_request()
        sw = srv.runtime.scenario_switch
        assert sw is not None
        wait_for(lambda: sw.applied.is_set() and sim.last_t_s >= sw.t_new_s + 1.0, 60, 0.02,
                 "the simulator to play past the switch")
    finally:
        srv.go.set()
    return out, sw


def test_a_static_step_after_the_switch_gets_no_frame_of_the_old_motion(held):
    srv = held
    wait_for(lambda: srv.sims and (srv.sims[-1].last_t_s or 0) > 3.0, 60, what="3 s of free-hand motion")
    sim = srv.sims[-1]

    def start():
        r = srv.post("/api/wizards/sessions", json={"kind": "noise", "options": {"min_duration_s": 10}})
        assert r.status_code == 201, r.text
        return r.json()["id"], _record_feed(srv, r.json()["id"])

    (sid, fed), sw = _hold_through_the_switch(srv, start)
    try:
        assert srv.runtime.scenario == "static" and sw.name == "static"
        d = wait_session(srv, sid, lambda d: d["progress"]["ready"], 90, "10 s at rest")
        fed = list(fed)  # copies, in this order (the feeder and the simulator go on): every row fed is in rows
        rows = dict(sim.rows)
        last = rows[max(rows)]
        p_rest, q_rest = last[1:4], last[4:8]

        def at_rest(t_s: float) -> bool:
            row = rows[int(round(t_s * 1e6))]
            return bool(np.all(row[8:11] == 0.0) and np.all(row[1:4] == p_rest) and np.all(row[4:8] == q_rest))

        # point-sampled IMU, cameras without latency: a frame shows its stamp's instant (frames that look back
        # before their stamps: tests/sim/test_sim_switch.py)
        assert fed and all(at_rest(t) for _, _, t in fed)
        # the held frames did reach the session after the switch: the old motion and the move, all skipped
        assert d["live"]["items_skipped_settling"] > 250 * (sw.t_new_s - sw.t_begin_s)
        assert d["live"]["new_scenario_from_t_s"] == sw.t_new_s and not d["live"]["settling"]
        before = max(k for k in rows if k <= (sw.t_new_s - 0.05) * 1e6) / 1e6
        assert not at_rest(before)  # the gate is not loose: 50 ms before it the unit still moved
        done = compute_and_wait(srv, sid)
        assert done["state"] == "review", done["job"]
    finally:
        srv.post(f"/api/wizards/sessions/{sid}/cancel")


def test_a_moving_step_after_an_advance_gets_nothing_of_the_step_before(held):
    """marker_body: rest orientations, then (advance) brisk motion; the second step's frames are all
    made by the second scenario, though the frames of the first were held back until after the advance."""
    srv = held
    wait_for(lambda: srv.sims and srv.sims[-1].last_t_s, 60, what="the simulator")
    sim = srv.sims[-1]
    r = srv.post("/api/wizards/sessions", json={"kind": "marker_body"})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        fed = _record_feed(srv, sid)
        sw0 = srv.runtime.scenario_switch
        wait_for(lambda: sw0.applied.is_set() and (sim.last_t_s or 0) > sw0.t_new_s + 1.0, 60,
                 what="the first step's scenario")
        wait_session(srv, sid, lambda d: d["live"]["items_fed"] > 0, 60, "the first step's frames")

        def advance():
            r = srv.post(f"/api/wizards/sessions/{sid}/advance", json={"force": True})
            assert r.status_code == 200, r.text
            return r.json()
        out, sw = _hold_through_the_switch(srv, advance)
        assert sw.name == "calibration_motion" and out["session"]["progress"]["step"] == "motion"
        n_first = sum(1 for st, _, _ in fed if st != "motion")
        wait_for(lambda: sum(1 for st, _, _ in fed if st == "motion") > 500, 60, what="the motion step's frames")
        motion = [t for st, _, t in fed if st == "motion"]
        runs = sim._run.schedule.runs  # the simulator's record of which scenario played when (elapsed s)
        t0 = sim.options.start_t_us / 1e6
        begin = next(b for traj, b, _, _ in runs if traj.name == "calibration_motion") + t0
        assert min(motion) >= begin  # nothing of the rest orientations, nothing of the move
        assert n_first > 0 and session(srv, sid)["live"]["items_skipped_settling"] > 0
    finally:
        srv.post(f"/api/wizards/sessions/{sid}/cancel")
