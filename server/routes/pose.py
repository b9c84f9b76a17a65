"""``/api/pose``: the latest estimate, and the in-memory history for polling clients."""
from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Query

from fusion.relative import relative_state
from server.auth import Role, require
from server.deps import RuntimeDep, errors
from server.encode import _arr, _tip, body_dict, estimate_dict
from server.history import STATUS_CODES
from server.schemas import BodyPosePublic, PoseHistoryPublic, PosePublic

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


BodyName = Annotated[str | None, Query(min_length=1, max_length=64, description="a body of the rig (GET /api/bodies)")]


@router.get("", response_model=PosePublic | BodyPosePublic, summary="Latest pose estimate",
            responses=errors(404, 503),
            description="The newest estimate of the filter with its 6x6 pose covariance, every body of the "
                        "rig (`bodies`) and every other body in the reference's frame (`relative`). "
                        "503 until the filter produced a first estimate (the message says why). "
                        "`status` is the tracker's only while the data behind the pose is fresh "
                        "(IMU data within the timeout, fusion running, device connected, cameras "
                        "reporting); otherwise `stale` or `lost` with `fresh: false` and the `reason`. "
                        "With `body` and/or `relative_to`: that body's pose (default the Sensor Unit) in "
                        "C, or in the frame of the body `relative_to` (position of the body origin in that "
                        "frame, q from the body to it, first-order covariance, the tip with its 95 % "
                        "radius); a relative pose is tracking only while both bodies are. 404 for a name "
                        "that is no body of the rig, 422 for a body relative to itself.")
def get_pose(runtime: RuntimeDep, body: BodyName = None, relative_to: BodyName = None
             ) -> PosePublic | BodyPosePublic:
    rig = runtime.rig
    names = [b.name for b in rig.bodies]
    for what, n in (("body", body), ("relative_to", relative_to)):
        if n is not None and n not in names:
            raise HTTPException(404, f"{what}: no body {n!r} in the rig {rig.name!r} (bodies: {', '.join(names)})")
    if body is not None and body == relative_to:
        raise HTTPException(422, f"a body relative to itself: body and relative_to are both {body!r}")
    pub = runtime.latest
    if pub is None:
        raise HTTPException(503, _no_estimate_reason(runtime))
    now = time.monotonic()
    v = runtime.freshness(now)  # judged at the request: a pose older than its data is never "tracking"
    if not v.fresh:
        pub = replace(pub, status=v.state, reason=v.reason, reason_code=v.reason_code)
    if body is None and relative_to is None:
        d = estimate_dict(pub)
        d["age_ms"] = (now - pub.t_pub_host_s) * 1e3
        return PosePublic.model_validate(d)
    return BodyPosePublic.model_validate(_body_pose(runtime, pub, body or rig.unit.name, relative_to, now))


def _body_pose(runtime, pub, name: str, relative_to: str | None, now: float) -> dict:
    """``body`` in C or in ``relative_to``'s frame (:func:`fusion.relative.relative_state`)."""
    est = pub.est
    tracked = {b.name: b for b in est.bodies}
    for n in (name, relative_to):
        if n is not None and n not in tracked:
            raise HTTPException(404, f"body {n!r} is not tracked (the tracker follows "
                                     f"{', '.join(tracked) or 'no body yet'}; a rig's further Sensor Units are not)")
    b = tracked[name]
    stale = pub.status is not None
    if relative_to is None:
        p, q, P, status, reason, tip = b.p_C, b.q_XC, b.P_pose, b.status.value, None, b.tip_C
    else:
        r = est.relative_state(name) if relative_to == est.reference else None
        if r is None:
            tip_X = runtime.rig.body(name).tip_X_m
            r = relative_state(b, tracked[relative_to], None if tip_X is None else np.asarray(tip_X, dtype=float))
        p, q, P, status, reason, tip = r.p_R, r.q_XR, r.P_pose, r.status.value, r.reason or None, r.tip_R
    return {"seq": pub.seq, "t_s": float(b.t_s) if math.isfinite(b.t_s) else None, "body": name,
            "relative_to": relative_to, "p_m": _arr(p), "q": _arr(q), "P_pose": _arr(P),
            "sigma_p_m": _arr(np.sqrt(np.clip(np.diagonal(P)[:3], 0.0, None))),
            "status": pub.status if stale else status, "fresh": not stale,
            "reason": pub.reason if stale else reason, "reason_code": pub.reason_code if stale else None,
            "tip": _tip(tip), "state": body_dict(b, pub), "filter": pub.filter,
            "age_ms": (now - pub.t_pub_host_s) * 1e3}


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
