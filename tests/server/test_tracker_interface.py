"""The runtime drives the tracker through the TrackerLike protocol and nothing else."""
from __future__ import annotations

from dataclasses import replace

from server.components import TrackerLike, default_components
from tests.server.conftest import LiveServer, make_settings, wait_for


class OnlyTrackerLike:
    """The real tracker behind exactly the members :class:`TrackerLike` names: any other attribute the
    runtime reached for (``.filter``, ``.last_estimate``, ``.status``, ...) would raise."""

    __slots__ = ("_tracker",)

    def __init__(self, tracker):
        self._tracker = tracker

    def step(self, inp):
        return self._tracker.step(inp)

    def reset(self) -> None:
        self._tracker.reset()

    def health(self) -> dict:
        return self._tracker.health()


def test_protocol_lists_what_the_wrapper_offers():
    members = {m for m in vars(TrackerLike) if not m.startswith("_")}
    assert members == {"step", "reset", "health"}


def test_runtime_publishes_through_step_only(tmp_path):
    from fusion.tracker import Tracker

    base = default_components()
    comps = replace(base, make_tracker=lambda rig, name: OnlyTrackerLike(Tracker(rig, filter_name=name)))
    srv = LiveServer(make_settings(tmp_path), comps).start()
    try:
        # the NIS of the last correction is carried by the estimate itself (the first tracking pose may
        # come from the IMU samples after the initialisation, before any correction: nis_dof 0 then)
        pose = wait_for(lambda: (lambda r: r.status_code == 200 and r.json()["status"] == "tracking"
                                 and r.json()["nis_dof"] > 0 and r.json())(srv.get("/api/pose")),
                        60, 0.05, "a tracking pose after a correction")
        assert sum(pose["markers_used"]) > 0
        st = wait_for(lambda: (lambda s: s["filter"]["status"] == "tracking" and s["filter"]["nis_dof"] > 0 and s)(
            srv.get("/api/status").json()), 30, 0.05, "the status of a tracking filter")
        assert st["counters"]["tracker_errors"] == 0, st["last_error"]
        assert st["filter"]["health"]["rates"]["camera"]["rate_hz"] > 0  # measured, from device time
    finally:
        srv.stop()
