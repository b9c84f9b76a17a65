"""The freshness contract of a published pose (host clock; presentation layer only).

A pose is reported as ``tracking`` only while the data behind it is current. The
tracker decides on device time alone (a replay is deterministic); this module judges,
on the host's ``CLOCK_MONOTONIC``, whether what the tracker said last still holds now:

- ``stale`` / ``warming_up``: the filter kernels are being loaded (compiled on a first run)
  before the device is opened;
- ``lost`` / ``device_stopped``: no device, simulator or replay is running;
- ``lost`` / ``fusion_stopped``: the fusion thread is not running (it failed and waits
  for its restart, or it was never started);
- ``lost`` / ``device_disconnected``: the serial source is not connected;
- ``stale`` / ``no_imu``: no IMU frame arrived for ``imu_timeout_s`` (``lost`` after
  ``lost_after_s``): a connected but silent device is a lost device;
- ``stale`` / ``fusion_behind``: IMU frames arrive but the fusion thread has not
  processed them for ``imu_timeout_s``;
- ``stale`` / ``no_estimate``: data is processed but the newest estimate rests on data
  older than ``estimate_timeout_s`` (the filter stopped producing estimates);
- ``stale`` / ``no_camera``: no camera frame for ``camera_timeout_s`` (the pose is then
  an IMU-only prediction that nothing confirms);
- otherwise ``fresh``: the published status is the tracker's own.

Timeouts come from what the device does, never from the rig's nominal rates: the IMU
interval measured in device time over the source's rate window (else the interval the
device's hello announces), times ``IMU_INTERVALS`` (25: 100 ms at 250 Hz), at least
``IMU_TIMEOUT_MIN_S`` (host jitter) and at most the contract (200 ms from the last IMU
sample) less the watchdog's tick and a margin for the websocket, so that the status
changes within the contract. Cameras: ``CAMERA_INTERVALS`` frame intervals, and at least the
IMU timeout plus two frame intervals (140 ms at 50 Hz, 400 ms at 12.5 Hz), within
``[CAMERA_TIMEOUT_MIN_S, CAMERA_TIMEOUT_MAX_S]``.
Estimates: the IMU timeout, or two estimate intervals for a filter that publishes per
exposure (the optical tracker), whichever is longer.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

CONTRACT_S = 0.200  # from the last IMU sample to a non-tracking status
TICK_S = 0.010  # the watchdog's period
MARGIN_S = 0.040  # websocket delivery and scheduling under load
IMU_INTERVALS = 25
IMU_TIMEOUT_MIN_S = 0.050
CAMERA_INTERVALS = 5
CAMERA_TIMEOUT_MIN_S = 0.100
CAMERA_TIMEOUT_MAX_S = 1.0
ESTIMATE_INTERVALS = 2.5
LOST_AFTER_S = 1.0  # a stale pose whose data stays away this long is lost

REASON_CODES = ("device_stopped", "warming_up", "fusion_stopped", "device_disconnected", "no_imu", "fusion_behind",
                "no_estimate", "no_camera")
# reasons that can hold while estimates are still being published (they mark those estimates too)
WHILE_PUBLISHING = ("fusion_behind", "no_camera")


@dataclass(frozen=True)
class Timeouts:
    imu_s: float
    camera_s: float
    estimate_s: float
    imu_interval_s: float | None  # what they came from (None: not measured yet)
    camera_interval_s: float | None
    source: str  # "measured" | "hello" | "default"


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def timeouts(imu_interval_s: float | None, camera_interval_s: float | None = None,
             estimate_interval_s: float | None = None, *, hello_imu_hz: float | None = None,
             hello_camera_hz: float | None = None, contract_s: float = CONTRACT_S) -> Timeouts:
    """The timeouts for the measured intervals (device time, s), else the hello's rates."""
    cap = contract_s - TICK_S - MARGIN_S
    source = "measured"
    if not (imu_interval_s and imu_interval_s > 0):
        imu_interval_s = 1.0 / hello_imu_hz if hello_imu_hz else None
        source = "hello" if imu_interval_s else "default"
    if not (camera_interval_s and camera_interval_s > 0):
        camera_interval_s = 1.0 / hello_camera_hz if hello_camera_hz else None
    imu_s = cap if imu_interval_s is None else _clamp(IMU_INTERVALS * imu_interval_s, IMU_TIMEOUT_MIN_S, cap)
    # cameras: at least two frame intervals beyond the IMU timeout, so that a device that stops
    # altogether is reported as "no IMU data" (its last camera frame is up to an interval older)
    cam_s = (CAMERA_TIMEOUT_MAX_S if camera_interval_s is None else
             _clamp(max(CAMERA_INTERVALS * camera_interval_s, imu_s + 2.0 * camera_interval_s),
                    CAMERA_TIMEOUT_MIN_S, CAMERA_TIMEOUT_MAX_S))
    est_s = imu_s
    if estimate_interval_s and estimate_interval_s > 0:
        est_s = max(imu_s, min(ESTIMATE_INTERVALS * estimate_interval_s, CAMERA_TIMEOUT_MAX_S))
    return Timeouts(imu_s, cam_s, est_s, imu_interval_s, camera_interval_s, source)


@dataclass(frozen=True)
class Observed:
    """What the watchdog sees at host time ``now_s`` (all host times are ``time.monotonic()``)."""

    now_s: float
    fusion_alive: bool
    connected: bool
    source_running: bool = True  # a live source (device, simulator, replay) is attached
    warming_up: bool = False  # the filter kernels are being compiled / loaded
    imu_host_s: float | None = None  # newest IMU frame arrived (serial reader)
    camera_host_s: float | None = None  # newest camera frame arrived
    processed_host_s: float | None = None  # arrival time of the newest frame the fusion thread processed
    pose_read_host_s: float | None = None  # arrival time of the IMU frame behind the newest estimate
    fusion_error: str | None = None
    source_error: str | None = None


@dataclass(frozen=True)
class Verdict:
    state: str  # "fresh" | "stale" | "lost"
    reason_code: str | None
    reason: str | None
    imu_age_ms: float | None
    camera_age_ms: float | None
    pose_age_ms: float | None  # age of the data behind the newest estimate
    imu_timeout_ms: float

    @property
    def fresh(self) -> bool:
        return self.state == "fresh"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["fresh"] = self.fresh
        return d


def _age_ms(now_s: float, t: float | None) -> float | None:
    return None if t is None else max(0.0, now_s - t) * 1e3


def judge(o: Observed, to: Timeouts) -> Verdict:
    """The first rule that applies (see module doc), with a one-sentence reason."""
    imu_age = _age_ms(o.now_s, o.imu_host_s)
    cam_age = _age_ms(o.now_s, o.camera_host_s)
    pose_age = _age_ms(o.now_s, o.pose_read_host_s)
    imu_to = to.imu_s * 1e3

    def v(state: str, code: str | None, reason: str | None) -> Verdict:
        return Verdict(state, code, reason, imu_age, cam_age, pose_age, imu_to)

    if o.warming_up:
        return v("stale", "warming_up", "starting: loading the filter kernels (compiling them on a first run)")
    if not o.source_running:
        return v("lost", "device_stopped", "no device is running")
    if not o.fusion_alive:
        why = f": {o.fusion_error}" if o.fusion_error else ""
        return v("lost", "fusion_stopped", f"fusion stopped{why}")
    if not o.connected:
        why = f" ({o.source_error})" if o.source_error else ""
        return v("lost", "device_disconnected", f"device disconnected{why}")
    if imu_age is None:
        return v("stale", "no_imu", "no IMU data yet")
    if imu_age > imu_to:
        state = "lost" if imu_age > LOST_AFTER_S * 1e3 else "stale"
        return v(state, "no_imu", f"no IMU data for {imu_age:.0f} ms (timeout {imu_to:.0f} ms)")
    if o.processed_host_s is not None and o.imu_host_s - o.processed_host_s > to.imu_s:
        behind = (o.imu_host_s - o.processed_host_s) * 1e3
        return v("stale", "fusion_behind", f"fusion is {behind:.0f} ms behind the data")
    if pose_age is None or pose_age > to.estimate_s * 1e3:
        what = "no estimate yet" if pose_age is None else f"no estimate for {pose_age:.0f} ms"
        return v("stale", "no_estimate", f"{what} (the filter is not producing any)")
    if cam_age is None or cam_age > to.camera_s * 1e3:
        what = "no camera data yet" if cam_age is None else f"no camera data for {cam_age:.0f} ms"
        return v("stale", "no_camera", f"{what} (timeout {to.camera_s * 1e3:.0f} ms)")
    return v("fresh", None, None)


def rate_mismatches(measured_hz: dict[str, float | None], hello_hz: dict[str, float | None],
                    rig_hz: dict[str, float | None], rel_tol: float = 0.05) -> list[str]:
    """Sentences for rates that disagree: measured vs the device's hello, device vs the rig file."""
    out = []
    for key, label in (("imu", "IMU"), ("camera", "camera")):
        m, h, r = measured_hz.get(key), hello_hz.get(key), rig_hz.get(key)
        if m and h and abs(m - h) > rel_tol * h:
            out.append(f"{label}: measured {m:.1f} Hz, the device's hello says {h:g} Hz")
        dev = h or m
        if dev and r and abs(dev - r) > rel_tol * r:
            src = "says" if h else "measures"
            out.append(f"{label}: the device {src} {dev:.4g} Hz, the rig says {r:g} Hz (timeouts follow the device)")
    return out


def pose_status(verdict: Verdict | None, track_status: str) -> str:
    """The status a client is told: the tracker's while fresh, else ``stale`` or ``lost``."""
    if verdict is None or verdict.fresh:
        return track_status
    return verdict.state


__all__ = ["Observed", "Timeouts", "Verdict", "judge", "timeouts", "rate_mismatches", "pose_status", "CONTRACT_S",
           "REASON_CODES", "WHILE_PUBLISHING"]
