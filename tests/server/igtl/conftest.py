"""One console with an OpenIGTLink server per test module for the read-mostly tests (they restore
what they change); tests that stop the device or need other components start their own. (Module,
not package scope: without ``__init__.py`` a package-scoped fixture lives to the end of the session,
and its threads would be seen by other folders' tests.)"""
from __future__ import annotations

import numpy as np
import pytest

from fusion import so3

from tests.server.conftest import LiveServer, make_settings, wait_for

NAME = "ToolToTracker"  # the thesis rig's Sensor Unit is called "tool"


def tracking(srv) -> bool:
    r = srv.get("/api/pose")
    return r.status_code == 200 and r.json()["status"] == "tracking"


@pytest.fixture(scope="module")
def igtl_srv(tmp_path_factory):
    s = LiveServer(make_settings(tmp_path_factory.mktemp("igtl"), igtl_port=0)).start()
    wait_for(lambda: tracking(s), 60, 0.1, "tracking")
    # the device -> host clock mapping has its line (two whole seconds of the stream): before, the
    # minimum delay so far is still being learnt and time stamps step down as it is (sensor.clock_map)
    wait_for(lambda: s.runtime.host_clock.skew_ppm is not None, 30, 0.1, "the clock mapping")
    s.igtl_port = s.runtime.igtl.port
    yield s
    s.stop()


def estimates_matching(srv, M_mm, tol_mm: float = 0.01, tol_R: float = 2e-6, seconds: float = 30.0) -> np.ndarray:
    """Device times of the estimates of the last ``seconds`` whose pose is the 4x4 ``M_mm`` (mm)."""
    h = srv.runtime.history.last(seconds)
    M_mm = np.asarray(M_mm, dtype=float)
    R = np.stack([so3.quat_to_rot(q) for q in h["q_BC"]])
    ok = (np.all(np.abs(h["p_C"] * 1e3 - M_mm[:3, 3]) <= tol_mm, axis=1)
          & np.all(np.abs(R - M_mm[:3, :3]).reshape(len(R), -1) <= tol_R, axis=1))
    return h["t_s"][ok]


def time_stamps_follow_device_time(t_stamp_s, t_dev_s, tol_s: float = 1e-3) -> None:
    """Message time stamps are the device instants on the host clock: their intervals are the
    device-time intervals (all but a few, where the mapping learnt a smaller delay and stepped)."""
    err = np.abs(np.diff(np.asarray(t_stamp_s, float)) - np.diff(np.asarray(t_dev_s, float)))
    assert np.median(err) < 1e-4 and np.mean(err < tol_s) >= 0.9, err
