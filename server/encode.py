"""JSON forms of estimates and frames, shared by REST, websockets and the 3D view.

Units are SI as inside (m, rad, s); the page converts to mm and degrees at its
edge. Non-finite numbers (an NIS before the first correction) become ``null``
(JSON has no NaN; ``JSON.parse`` would reject it).

Lazy imports (deliberate, start time): ``scipy.stats`` only for a NIS bound.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from fusion.types import Estimate
from sensor.frames import CameraFrame, HelloFrame, ImuFrame, StatusFrame


@dataclass(frozen=True)
class Published:
    """An estimate as published: the filter's output plus when (host time) it left the filter."""

    est: Estimate
    filter: str
    t_read_host_s: float  # host time the last byte of the IMU frame that produced it was read
    t_pub_host_s: float  # host time of publication (handed to the publisher)
    seq: int  # publication counter (per runtime; resets never)
    nis_dof: int = 0  # degrees of freedom of the last correction's NIS (2 x blobs used; 0 = none yet)
    status: str | None = None  # freshness override ("stale") of the tracker's status at publication
    reason_code: str | None = None  # why (server.freshness), with ``status``
    reason: str | None = None

    @property
    def lag_s(self) -> float:
        return self.t_pub_host_s - self.t_read_host_s


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _arr(a: np.ndarray) -> list:
    a = np.asarray(a, dtype=float)
    if np.isfinite(a).all():
        return a.tolist()
    return _nan_to_none(a.tolist())


def _nan_to_none(x):
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    return x if math.isfinite(x) else None


_NIS_BOUND: dict[int, float] = {}


def nis_bound(dof: int) -> float | None:
    """95 % chi-square quantile for ``dof`` (cached; scipy only on a new dof)."""
    if dof <= 0:
        return None
    b = _NIS_BOUND.get(dof)
    if b is None:
        from scipy.stats import chi2

        b = _NIS_BOUND[dof] = float(chi2.ppf(0.95, dof))
    return b


def _status(s) -> str:
    return s.value if hasattr(s, "value") else str(s)


def _tip(tip) -> dict[str, Any] | None:
    if tip is None:
        return None
    return {"p_m": _arr(tip.p_F), "P": _arr(tip.P), "r95_mm": _f(tip.r95_mm)}


def body_dict(b, pub: Published | None = None) -> dict[str, Any]:
    """One :class:`fusion.types.BodyState` (pose of its frame in ``C``, status, quality, tip in ``C``);
    with ``pub`` stale (freshness), its status is ``pub.status`` whatever the tracker said."""
    stale = pub is not None and pub.status is not None
    return {
        "name": b.name, "kind": b.kind, "t_s": _f(b.t_s),
        "status": pub.status if stale else _status(b.status),
        "state": "missing" if stale and pub.status == "lost" else ("stale" if stale else b.state),
        "fresh": not stale,
        "p_C": _arr(b.p_C), "q_XC": _arr(b.q_XC), "P_pose": _arr(b.P_pose),
        "sigma_p_m": _arr(np.sqrt(np.clip(np.diagonal(b.P_pose)[:3], 0.0, None))),
        "n_markers": int(b.n_markers), "markers_used": [int(n) for n in b.markers_used],
        "partly_hidden": bool(b.partly_hidden),
        "rms_px": _f(b.rms_px), "rms_mm": _f(b.rms_mm), "nis": _f(b.nis), "nis_dof": int(b.nis_dof),
        "age_s": _f(b.age_s), "loss_reason": b.loss_reason.name.lower() if b.loss_reason.value else "",
        "tip_C": _tip(b.tip_C),
    }


def relative_dict(r, pub: Published | None = None) -> dict[str, Any]:
    """One :class:`fusion.types.RelativeState` (``<body>ToReference``); stale with ``pub`` like :func:`body_dict`."""
    stale = pub is not None and pub.status is not None
    return {
        "name": r.name, "body": r.body, "reference": r.reference, "t_s": _f(r.t_s),
        "status": pub.status if stale else _status(r.status), "fresh": not stale,
        "reason": pub.reason if stale else (r.reason or None),
        "p_R": _arr(r.p_R), "q_XR": _arr(r.q_XR), "P_pose": _arr(r.P_pose),
        "sigma_p_m": _arr(np.sqrt(np.clip(np.diagonal(r.P_pose)[:3], 0.0, None))),
        "tip_R": _tip(r.tip_R),
    }


def estimate_dict(pub: Published) -> dict[str, Any]:
    e = pub.est
    return {
        "type": "pose",
        "seq": pub.seq,
        "t_s": _f(e.t_s),
        "p_C": _arr(e.p_C),
        "q_BC": _arr(e.q_BC),
        "v_C": _arr(e.v_C),
        "a_b_B_m_s2": _arr(e.a_b_B_m_s2),
        "w_b_B_rad_s": _arr(e.w_b_B_rad_s),
        "P_pose": _arr(e.P_pose),
        "sigma_p_m": _arr(e.sigma_p_m),
        "sigma_theta_rad": _arr(e.sigma_theta_rad),
        "status": pub.status or (e.status.value if hasattr(e.status, "value") else str(e.status)),
        "fresh": pub.status is None,
        "reason_code": pub.reason_code,
        "reason": pub.reason,
        "nis": _f(e.nis),
        "nis_dof": pub.nis_dof,
        "nis_bound": nis_bound(pub.nis_dof),
        "markers_used": [int(n) for n in e.markers_used],
        "filter": pub.filter,
        "lag_ms": _f(pub.lag_s * 1e3),
        "body": e.body or None,
        "reference": e.reference,
        "bodies": [body_dict(b, pub) for b in e.bodies],
        "relative": [relative_dict(r, pub) for r in e.relative],
        # the online camera time offset (s; rig offset plus residual; one shared or one per camera) and
        # its standard deviation; null when not estimated
        "time_offset_s": [_f(v) for v in e.time_offset_s] if e.time_offset_s else None,
        "time_offset_std_s": [_f(v) for v in e.time_offset_std_s] if e.time_offset_s else None,
    }


def estimate_json(pub: Published) -> str:
    return json.dumps(estimate_dict(pub), separators=(",", ":"), allow_nan=False)


def status_json(msg: dict[str, Any]) -> str:
    """A ``{"type": "status"}`` message (freshness change) as JSON; non-finite numbers -> null."""
    clean = {k: (_f(v) if isinstance(v, float) else v) for k, v in msg.items()}
    return json.dumps(clean, separators=(",", ":"), allow_nan=False)


def frame_dict(frame: Any) -> dict[str, Any]:
    if isinstance(frame, ImuFrame):
        return {"type": "imu", "seq": frame.seq, "t_us": frame.t_us, "t_s": _f(frame.t_s),
                "gyro": list(frame.gyro), "accel": list(frame.accel)}
    if isinstance(frame, CameraFrame):
        return {"type": "camera", "seq": frame.seq, "t_us": frame.t_us, "t_s": _f(frame.t_s),
                "camera": frame.camera, "blobs": [[b.x, b.y, b.size] for b in frame.blobs]}
    if isinstance(frame, StatusFrame):
        return {"type": "status", "seq": frame.seq, "t_us": frame.t_us, "t_s": _f(frame.t_s),
                "flags": frame.flags, "dropped": frame.dropped}
    if isinstance(frame, HelloFrame):
        return {"type": "hello", "seq": frame.seq, "t_us": frame.t_us, "t_s": _f(frame.t_s),
                "protocol": frame.protocol, "n_cameras": frame.n_cameras, "imu_rate_hz": frame.imu_rate_hz,
                "camera_rate_hz": frame.camera_rate_hz, "firmware": frame.firmware}
    raise TypeError(f"not a frame: {type(frame).__name__}")


def frame_json(frame: Any) -> str:
    return json.dumps(frame_dict(frame), separators=(",", ":"), allow_nan=False)


def frame_t(frame: Any) -> float:
    t = float(getattr(frame, "t_s", float("nan")))
    return t if math.isfinite(t) else 0.0
