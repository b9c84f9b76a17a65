"""``/api/pose``: the latest estimate, and the in-memory history for polling clients."""
from __future__ import annotations

import math
import time
from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Query

from server.auth import Role, require
from server.deps import RuntimeDep, errors
from server.encode import estimate_dict
from server.history import STATUS_CODES
from server.schemas import PoseHistoryPublic, PosePublic

router = APIRouter(prefix="/api/pose", tags=["pose"], dependencies=[require(Role.viewer)])


def _no_estimate_reason(runtime) -> str:
    if runtime.warming_up:
        return ("no estimate yet: starting, the filter kernels are loading (compiled on the first run on this "
                "machine, about 20 s); the device opens when they are ready")
    if runtime.mode is None:
        return "no estimate: no device is running (POST /api/control/device {\"action\": \"start\"})"
    st = runtime.source_status() or {}
    if not st.get("connected"):
        return f"no estimate yet: not connected to {st.get('url')} ({st.get('last_error') or 'connecting'})"
    if not (st.get("frames") or {}).get("imu"):
        return "no estimate yet: connected, waiting for IMU frames"
    return "no estimate yet: the filter is initialising (it needs the markers in view of the cameras)"


@router.get("", response_model=PosePublic, summary="Latest pose estimate",
            responses=errors(503),
            description="The newest estimate of the filter with its 6x6 pose covariance. "
                        "503 until the filter produced a first estimate (the message says why). "
                        "`status` is the tracker's only while the data behind the pose is fresh "
                        "(IMU data within the timeout, fusion running, device connected, cameras "
                        "reporting); otherwise `stale` or `lost` with `fresh: false` and the `reason`.")
def get_pose(runtime: RuntimeDep) -> PosePublic:
    pub = runtime.latest
    if pub is None:
        raise HTTPException(503, _no_estimate_reason(runtime))
    now = time.monotonic()
    d = estimate_dict(pub)
    d["age_ms"] = (now - pub.t_pub_host_s) * 1e3
    v = runtime.freshness(now)  # judged at the request: a pose older than its data is never "tracking"
    if not v.fresh:
        d.update(status=v.state, fresh=False, reason=v.reason, reason_code=v.reason_code)
    return PosePublic.model_validate(d)


def _rows(a: np.ndarray) -> list:
    return a.tolist()


def _nullable(a: np.ndarray) -> list:
    return [float(x) if math.isfinite(x) else None for x in a]


@router.get("/history", response_model=PoseHistoryPublic, summary="Pose history since a device time",
            description="Estimates with device time `t_s > since` (oldest first, at most `limit`; "
                        "`more` says whether the answer was cut). The console keeps the last "
                        "`history_s` seconds (default 60). Page forward with `since` = the last `t_s` received.")
def get_history(
    runtime: RuntimeDep,
    since: Annotated[float, Query(description="device time, s; estimates strictly after it",
                                  allow_inf_nan=False, examples=[0.0])],
    limit: Annotated[int, Query(ge=1, le=20000, description="at most this many estimates")] = 1000,
    cov: Annotated[bool, Query(description="include the 6x6 covariances")] = False,
) -> PoseHistoryPublic:
    h = runtime.history.since(since, limit + 1)
    more = len(h["t_s"]) > limit
    if more:
        h = {k: v[:limit] for k, v in h.items()}
    span = runtime.history.span()
    var = np.clip(np.diagonal(h["P_pose"], axis1=1, axis2=2), 0.0, None)
    sig = np.sqrt(var)
    return PoseHistoryPublic(
        since=since, count=len(h["t_s"]), more=more,
        t_first_s=span[0] if span else None, t_last_s=span[1] if span else None,
        t_s=_rows(h["t_s"]), p_C=_rows(h["p_C"]), q_BC=_rows(h["q_BC"]), v_C=_rows(h["v_C"]),
        a_b_B_m_s2=_rows(h["a_b_B_m_s2"]), w_b_B_rad_s=_rows(h["w_b_B_rad_s"]),
        sigma_p_m=_rows(sig[:, :3]), sigma_theta_rad=_rows(sig[:, 3:]),
        status=[STATUS_CODES[int(s)] for s in h["status"]], nis=_nullable(h["nis"]),
        P_pose=_rows(h["P_pose"]) if cov else None,
    )
