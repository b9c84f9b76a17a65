"""One console with an OpenIGTLink server for the read-mostly tests of this folder (they restore
what they change); tests that stop the device or need other components start their own."""
from __future__ import annotations

import numpy as np
import pytest

from fusion import so3

from tests.server.conftest import LiveServer, make_settings, wait_for

NAME = "ToolToTracker"  # the thesis rig's Sensor Unit is called "tool"


def tracking(srv) -> bool:
    r = srv.get("/api/pose")
    return r.status_code == 200 and r.json()["status"] == "tracking"


@pytest.fixture(scope="package")
def igtl_srv(tmp_path_factory):
    s = LiveServer(make_settings(tmp_path_factory.mktemp("igtl"), igtl_port=0)).start()
    wait_for(lambda: tracking(s), 60, 0.1, "tracking")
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
