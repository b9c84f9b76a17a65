"""``/api/status``: device, rates, drops, filter health, lag, websocket clients, recording, database."""
from __future__ import annotations

import math

import numpy as np
from fastapi import APIRouter, Request

from server.auth import Role, require
from server.deps import RuntimeDep, SettingsDep
from server.encode import nis_bound
from server.schemas import StatusPublic

router = APIRouter(prefix="/api", tags=["status"], dependencies=[require(Role.viewer)])


def build_status(runtime, settings, limits=None) -> dict:
    st = runtime.source_status() or {}
    rates = st.get("rates_hz") or {}
    cam_rates = st.get("camera_rates_hz") or {}
    th = runtime.tracker_health()
    latest = runtime.latest
    est = latest.est if latest is not None else None
    health = th["health"] if isinstance(th["health"], dict) else {"value": th["health"]}
    pose_info = runtime.pose_channel.info()
    frame_info = runtime.frame_channel.info()

    dof = int(est.nis_dof) if est is not None else 0
    nis = float(est.nis) if est is not None else float("nan")
    return {
        "device": {
            "mode": runtime.mode, "url": st.get("url"), "running": bool(st.get("running", False)),
            "connected": bool(st.get("connected", False)), "last_error": st.get("last_error"),
            "reconnects": int(st.get("reconnects", 0)), "bytes": int(st.get("bytes", 0)),
            "frames": dict(st.get("frames") or {}), "dropped": dict(st.get("dropped") or {}),
            "dropped_total": int(st.get("dropped_total", 0)),
            "dropped_slow_consumer": int(st.get("dropped_slow_consumer", 0)),
            "seq_gaps": dict(st.get("seq_gaps") or {}), "queued": int(st.get("queued", 0)),
            "queue_max": int(st.get("queue_max", 0)),
        },
        "rates": {"imu_hz": float(rates.get("imu", 0.0)), "camera_hz": float(rates.get("camera", 0.0)),
                  "camera_hz_by_index": {str(k): float(v) for k, v in cam_rates.items()},
                  "estimate_hz": runtime.estimate_rate_hz(),
                  **runtime.rate_info({"imu": float(rates.get("imu", 0.0)),
                                       "camera_exposure": max(cam_rates.values(), default=0.0)})},
        "freshness": runtime.freshness_info(),
        "threads": runtime.threads_info(),
        "filter": {"name": runtime.filter_name, "available": list(runtime.c.filters), "status": th["status"],
                   "nis": nis if nis == nis else None, "nis_dof": dof, "nis_bound": nis_bound(dof),
                   "markers_used": [int(n) for n in est.markers_used] if est is not None else [],
                   "health": _jsonable(health),
                   "time_offset": _jsonable(health["time_offset"]) if "time_offset" in health else None},
        "lag_ms": runtime.lag_stats_ms(),
        "clients": {"pose": pose_info["clients"], "frames": frame_info["clients"],
                    "pose_dropped_total": pose_info["dropped_total"],
                    "frames_dropped_total": frame_info["dropped_total"]},
        "recording": runtime.recording_state(),
        "replay": runtime.replay_state(),
        "simulator": {"active": runtime.mode == "simulator", "scenario": runtime.scenario,
                      "scenarios": list(runtime.c.scenarios) if settings.simulated else []},
        "rig": {"name": runtime.rig.name, "origin": runtime.rig_origin, "cameras": len(runtime.rig.cameras),
                "markers": runtime.rig.unit.n_markers},
        "connections": limits.info() if limits is not None else None,
        "counters": dict(runtime.counters),
        "view3d_port": getattr(runtime, "view3d_port", None),
        "igtl": igtl.info() if (igtl := getattr(runtime, "igtl", None)) is not None else None,
        "uptime_s": runtime.uptime_s,
        "startup": {"warming_up": runtime.warming_up, "warm_up_s": runtime.warm_up_s},
        "last_error": runtime.last_error,
        "storage": runtime.storage_status(),
    }


def _jsonable(v):
    """Tracker health may hold numpy numbers/arrays, enums, NaN: make it plain JSON."""
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        v = v.item()
    if hasattr(v, "value") and not isinstance(v, (int, float, str, bool)):
        return _jsonable(v.value)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (int, float, str, bool)):
        return v
    return str(v)


@router.get("/status", response_model=StatusPublic, summary="Console status",
            description="Device connection and URL, measured IMU/camera rates (device time), dropped "
                        "frames by reason, sequence gaps, reconnects, filter name/status/NIS, processing "
                        "lag, websocket clients with their drop counts, recording and replay state, "
                        "OpenIGTLink clients with their rates, drops and message types, and the "
                        "calibration database (connected or not, how activations are picked up).")
def get_status(request: Request, runtime: RuntimeDep, settings: SettingsDep) -> StatusPublic:
    limits = getattr(request.app.state, "input_limits", None)
    return StatusPublic.model_validate(build_status(runtime, settings, limits))
