"""Pydantic schemas of the HTTP API, one per use (``XPublic`` out, ``XRequest`` in).

Units are SI (m, rad, s) as inside the tracker; names carry frames and units.
Covariance ``P_pose`` is the 6x6 block ``[dp_C (m), dtheta_C (rad)]`` of
:mod:`fusion.types` (attitude as a left, C-frame perturbation).
Request bodies forbid unknown fields, so a typo is a 422, not a silent no-op.
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from fusion.types import TrackStatus

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Quat = Annotated[list[float], Field(min_length=4, max_length=4, description="Hamilton, scalar first (wxyz)")]
Mat6 = Annotated[list[Annotated[list[float], Field(min_length=6, max_length=6)]], Field(min_length=6, max_length=6)]
TrackStatusName = Literal[tuple(s.value for s in TrackStatus)]  # type: ignore[valid-type]
# what a client is told: the tracker's status while the data is fresh, else "stale" (or "lost")
PoseStatusName = Literal[tuple(dict.fromkeys([*(s.value for s in TrackStatus), "stale", "lost"]))]  # type: ignore[valid-type]
FreshnessState = Literal["fresh", "stale", "lost"]
# a short name chosen from a list (filter, scenario): bounded, so that a 422 never echoes much
Name = Annotated[str, Field(min_length=1, max_length=64)]
RecordingId = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$",
                                   description="letters, digits, '_', '-', '.'; at most 100 characters",
                                   examples=["rec-20250101-120000"])]


class ErrorPublic(BaseModel):
    detail: str = Field(description="what went wrong, in one sentence")


# ---------------------------------------------------------------------------------- pose


class TipPublic(BaseModel):
    """A tool tip in some frame with its covariance and 95 % radius (``fusion.relative``)."""

    p_m: list[float | None] = Field(description="tip position, m (null when not finite)")
    P: list[list[float | None]] = Field(description="3x3 covariance of the tip position, m^2")
    r95_mm: float | None = Field(description="largest semi-axis of the 95 % ellipsoid, mm")


class BodyPublic(BaseModel):
    """One tracked body at the estimate's instant: pose of its frame in C, status and quality."""

    name: str
    kind: Literal["sensor_unit", "tool"]
    t_s: float | None
    status: PoseStatusName = Field(description="the tracker's status of this body, or stale / lost (freshness)")
    state: str = Field(description="for people: tracking, partly hidden, coasting, missing (or stale)")
    fresh: bool
    p_C: list[float | None] = Field(description="origin of the body frame in C, m (null: not tracked)")
    q_XC: list[float | None] = Field(description="maps body vectors to C, wxyz (null: not tracked)")
    P_pose: list[list[float | None]] = Field(description="6x6 covariance of [dp_C (m), dtheta_C (rad)]")
    sigma_p_m: list[float | None]
    n_markers: int
    markers_used: list[int] = Field(description="markers used per camera at its last frame")
    partly_hidden: bool = Field(description="tracking, but some camera saw fewer than all of its markers")
    rms_px: float | None = Field(description="RMS post-fit pixel residual of the blobs used")
    rms_mm: float | None = Field(description="the same as a lateral distance at the markers, mm")
    nis: float | None
    nis_dof: int
    age_s: float | None = Field(description="device time since a marker of the body was used, s")
    loss_reason: str
    tip_C: TipPublic | None = Field(None, description="the tool tip in C (rig tip, body tracked)")


class RelativePublic(BaseModel):
    """Pose of ``body`` in the reference body's frame R (``<body>ToReference``)."""

    name: str
    body: str
    reference: str
    t_s: float | None
    status: PoseStatusName = Field(description="the worse of the two bodies' statuses, or stale / lost")
    fresh: bool
    reason: str | None = Field(description="why it is not tracking (e.g. 'reference Reference lost')")
    p_R: list[float | None] = Field(description="origin of the body in R, m")
    q_XR: list[float | None] = Field(description="maps body vectors to R, wxyz")
    P_pose: list[list[float | None]] = Field(description="6x6 covariance of [dp_R (m), dtheta_R (rad)]")
    sigma_p_m: list[float | None]
    tip_R: TipPublic | None = None


class BodyPosePublic(BaseModel):
    """The pose of one body in C, or in another body's frame (``/api/pose?body=&relative_to=``)."""

    seq: int
    t_s: float | None
    body: str
    relative_to: str | None = Field(description="the frame the pose is in: a body's name, null = C")
    p_m: list[float | None] = Field(description="origin of the body in that frame, m")
    q: list[float | None] = Field(description="maps body vectors to that frame, wxyz")
    P_pose: list[list[float | None]] = Field(description="6x6 covariance of [dp (m), dtheta (rad)] in that frame")
    sigma_p_m: list[float | None]
    status: PoseStatusName
    fresh: bool
    reason: str | None
    reason_code: str | None = None
    tip: TipPublic | None = Field(None, description="the tool tip in that frame with its 95 % radius")
    state: BodyPublic = Field(description="the body itself in C (status, quality)")
    filter: str
    age_ms: float


class BodyInfoPublic(BaseModel):
    name: str
    kind: Literal["sensor_unit", "tool"]
    n_markers: int
    reference: bool = Field(description="the rig's reference body (relative poses are in its frame)")
    tracked: bool = Field(description="the tracker follows it (the rig's further Sensor Units are not)")
    tip_X_m: list[float] | None = Field(description="tool tip in the body frame, m (pivot calibration)")
    latest: BodyPublic | None = Field(description="the body in the latest estimate (null before one)")


class BodiesPublic(BaseModel):
    """The rig's bodies and their latest state."""

    reference: str | None
    bodies: list[BodyInfoPublic]
    relative: list[RelativePublic] = Field(description="every other body in the reference's frame, latest")


class PosePublic(BaseModel):
    """The latest estimate of the tracked Sensor Unit."""

    seq: int = Field(description="publication counter of this console run")
    t_s: float = Field(description="device time of the estimate, s (unwrapped device clock)")
    p_C: Vec3 = Field(description="position of the body origin in C, m")
    q_BC: Quat = Field(description="attitude: maps body vectors to C (v_C = R(q_BC) v_B), wxyz")
    v_C: Vec3 = Field(description="velocity in C, m/s")
    a_b_B_m_s2: Vec3 = Field(description="accelerometer bias estimate, body axes, m/s^2")
    w_b_B_rad_s: Vec3 = Field(description="gyroscope bias estimate, body axes, rad/s")
    P_pose: Mat6 = Field(description="6x6 covariance of [dp_C (m), dtheta_C (rad)]")
    sigma_p_m: Vec3 = Field(description="1-sigma position, m (sqrt of the diagonal)")
    sigma_theta_rad: Vec3 = Field(description="1-sigma attitude, rad")
    status: PoseStatusName = Field(description="tracking status: the tracker's while the data behind the pose "
                                                "is fresh, else stale / lost (see reason)")
    fresh: bool = Field(description="the data behind this pose is current (freshness contract)")
    reason: str | None = Field(None, description="why the pose is not fresh (null when it is)")
    reason_code: str | None = Field(None, description="device_stopped, warming_up, fusion_stopped, "
                                                      "device_disconnected, no_imu, fusion_behind, no_estimate, "
                                                      "no_camera")
    nis: float | None = Field(description="NIS of the last camera correction (null before one)")
    nis_dof: int = Field(description="degrees of freedom of that NIS (2 x blobs used)")
    nis_bound: float | None = Field(description="95 % chi-square bound for nis_dof")
    markers_used: list[int] = Field(description="markers used per camera at the last correction")
    filter: str = Field(description="filter that produced the estimate")
    lag_ms: float | None = Field(description="processing lag: publication minus read of the IMU frame, ms")
    age_ms: float = Field(description="host time since publication, ms")
    body: str | None = Field(None, description="the Sensor Unit these fields are of")
    reference: str | None = Field(None, description="the rig's reference body")
    bodies: list[BodyPublic] = Field(default_factory=list, description="every body of the rig at t_s")
    relative: list[RelativePublic] = Field(default_factory=list,
                                           description="every other body in the reference's frame, with tips")
    time_offset_s: list[float | None] | None = Field(None, description="online camera time offset (the rig's plus "
                                                     "the estimated residual), s: one shared or one per camera; "
                                                     "null when not estimated")
    time_offset_std_s: list[float | None] | None = Field(None, description="its standard deviation, s")


class PoseHistoryPublic(BaseModel):
    """Estimates with ``t_s > since``, oldest first, as columns."""

    since: float
    count: int
    more: bool = Field(description="true when the limit cut the answer; ask again with since = last t_s")
    t_first_s: float | None = Field(description="oldest device time held in memory")
    t_last_s: float | None = Field(description="newest device time held in memory")
    t_s: list[float]
    p_C: list[Vec3]
    q_BC: list[Quat]
    v_C: list[Vec3]
    a_b_B_m_s2: list[Vec3]
    w_b_B_rad_s: list[Vec3]
    sigma_p_m: list[Vec3]
    sigma_theta_rad: list[Vec3]
    status: list[TrackStatusName]
    nis: list[float | None]
    P_pose: list[Mat6] | None = Field(None, description="covariances (only with cov=true)")


# ---------------------------------------------------------------------------------- status


class DevicePublic(BaseModel):
    mode: Literal["simulator", "device", "replay"] | None = Field(description="what feeds the pipeline")
    url: str | None = Field(description="serial URL read (the simulator's or replay's pty path)")
    running: bool
    connected: bool
    last_error: str | None
    reconnects: int
    bytes: int
    frames: dict[str, int] = Field(description="decoded frames by type")
    dropped: dict[str, int] = Field(description="dropped frames by reason (cobs, crc, unknown_type, bad_length, "
                                                "incomplete)")
    dropped_total: int
    dropped_slow_consumer: int = Field(description="frames lost because fusion fell behind")
    seq_gaps: dict[str, int] = Field(description="packets missing by sequence number, by type")
    queued: int
    queue_max: int


class RatesPublic(BaseModel):
    imu_hz: float = Field(description="IMU frames per second of device time, measured against now")
    camera_hz: float = Field(description="camera frames per second of device time (all cameras)")
    camera_hz_by_index: dict[str, float]
    estimate_hz: float = Field(description="estimates per second of device time, measured against now")
    device_imu_hz: float | None = Field(None, description="IMU rate the device announces (hello)")
    device_camera_hz: float | None = Field(None, description="camera rate the device announces (hello)")
    rig_imu_hz: float | None = Field(None, description="the rig file's nominal IMU rate (a hint only)")
    rig_camera_hz: float | None = Field(None, description="the rig file's nominal camera rate (a hint only)")
    mismatch: list[str] = Field(default_factory=list, description="rates that disagree (measured, device, rig)")


class ThreadPublic(BaseModel):
    alive: bool
    restarts: int
    errors: int = 0
    last_error: str | None
    last_error_utc: str | None = None
    last_error_age_s: float | None = None


class FreshnessPublic(BaseModel):
    """The freshness verdict now (host clock) and where its timeouts come from."""

    state: FreshnessState
    fresh: bool
    reason_code: str | None
    reason: str | None
    imu_age_ms: float | None
    camera_age_ms: float | None
    pose_age_ms: float | None = Field(description="age of the data behind the newest estimate")
    imu_timeout_ms: float
    timeouts_ms: dict[str, float] = Field(description="imu, camera, estimate")
    timeouts_from: str = Field(description="measured (device time), hello, or default")
    contract_ms: float = Field(description="from the last IMU sample to a non-tracking status, at most")
    since_s: float | None = Field(description="host time since the state last changed")
    last_recovery: dict[str, Any] | None


class FilterPublic(BaseModel):
    name: str
    available: list[str]
    status: str | None
    nis: float | None
    nis_dof: int
    nis_bound: float | None
    markers_used: list[int]
    health: dict[str, Any] = Field(description="the tracker's own health numbers")
    time_offset: dict[str, Any] | None = Field(None, description="the online camera time offset (null: not "
                                               "estimated): offset_s, std_s, rig_offset_s, residual_s per camera, "
                                               "shared, bound_s (the measured frame interval), clipped (times it "
                                               "was held at the bound), at_bound")


class LagPublic(BaseModel):
    """Processing lag over the last estimates, ms (publication minus read of the frame)."""

    last: float | None
    p50: float | None
    p99: float | None
    max: float | None
    n: int


class ClientPublic(BaseModel):
    id: int
    peer: str
    rate_hz: float | None
    sent: int = Field(description="items (poses, frames, status messages) sent")
    messages: int = Field(0, description="websocket messages they travelled in (fewer when batched)")
    direct: int = Field(0, description="messages framed once and written straight to this client (not behind)")
    dropped: int = Field(description="messages this client lost (its queue was full)")
    queued: int
    connected_s: float


class ClientsPublic(BaseModel):
    pose: list[ClientPublic]
    frames: list[ClientPublic]
    pose_dropped_total: int
    frames_dropped_total: int


class RecordingStatePublic(BaseModel):
    active: bool
    id: str | None
    path: str | None
    bytes: int
    lost_bytes: int = 0
    error: str | None = None
    last: dict[str, Any] | None = Field(None, description="the last finished recording (stopped_because: the "
                                                          "limit that stopped it, if any)")
    limits: dict[str, Any] | None = Field(None, description="max_bytes, max_s, min_free_bytes, free_bytes, "
                                                            "keep_days, max_total_bytes")


class ReplayPublic(BaseModel):
    id: str | None
    name: str
    port: str
    speed: float
    loop: bool
    duration_s: float
    bytes_total: int
    bytes_written: int
    loops: int
    progress: float
    finished: bool
    error: str | None


class SimulatorPublic(BaseModel):
    active: bool = Field(description="the built-in simulator is the live source of this console")
    scenario: str | None
    scenarios: list[str]


class RigPublic(BaseModel):
    name: str
    origin: str = Field(description="file:PATH, db:RIG@GENERATION or builtin")
    cameras: int
    markers: int


class StorageChangePublic(BaseModel):
    generation: int = Field(description="rig generation of the calibration now in use")
    received_host_s: float | None = Field(description="host CLOCK_MONOTONIC when the watcher read it")
    applied_host_s: float = Field(description="host CLOCK_MONOTONIC when the filter switched to it")


class StoragePublic(BaseModel):
    database: str = Field(description="the --db location (password hidden)")
    backend: str = Field(description="sqlite | postgresql")
    mode: str = Field(description="how activations are picked up: notify (PostgreSQL LISTEN) | poll (SQLite)")
    connected: bool = Field(description="false while the database cannot be reached (tracking goes on "
                                        "with the calibration in use)")
    last_error: str | None
    outages: int = Field(description="times the database was lost")
    reconnects: int = Field(description="times the listener connected again after a loss")
    notifications: int = Field(description="NOTIFY messages received (PostgreSQL)")
    rig: str | None = Field(description="rig of the database in use (null with --rig FILE)")
    generation: int | None = Field(description="latest generation the watcher read")
    applied: StorageChangePublic | None = Field(description="the last calibration change applied to the filter")
class IgtlTdataPublic(BaseModel):
    active: bool
    resolution_ms: int | None = Field(description="requested by STT_TDATA (0: every estimate)")


class IgtlClientPublic(BaseModel):
    id: int
    peer: str
    header_version: int = Field(description="1 until the client sent a version-2 message, then 2 (with metadata)")
    connected_s: float
    sent: int = Field(description="messages sent to this client")
    bytes_sent: int
    dropped: int = Field(description="estimates this client lost (its queue was full: it reads too slowly)")
    queued: int
    rate_hz: float = Field(description="messages per second sent to it (last ~2 s)")
    transform_rate_hz: float = Field(description="TRANSFORM messages per second sent to it (last ~2 s)")
    tdata: IgtlTdataPublic
    sent_by_type: dict[str, int]
    received_by_type: dict[str, int]
    answered_by_type: dict[str, int]
    bad_messages: int


class IgtlStatePublic(BaseModel):
    code: int = Field(description="OpenIGTLink STATUS code (1 OK, 4 not found, 7 time-out, 13 not ready, "
                                  "15 disabled, ...)")
    name: str
    text: str


class IgtlPublic(BaseModel):
    enabled: bool
    host: str
    port: int | None
    running: bool
    send_valid_transforms_only: bool
    queue_len: int
    coast_max_sigma_mm: float
    clients: list[IgtlClientPublic]
    clients_total: int = Field(description="connections since the start")
    dropped_total: int = Field(description="estimates lost over all clients, also those that left")
    encode_errors: int
    watchdog_errors: int
    last_error: str | None
    sent_by_type: dict[str, int]
    received_by_type: dict[str, int]
    answered_by_type: dict[str, int]
    bad_messages: int
    transforms: list[str] = Field(description="transform names of the rig's bodies (PLUS style)")
    device_status: IgtlStatePublic | None
    bodies: dict[str, IgtlStatePublic]
    clock_skew_ppm: float | None = Field(description="device clock rate minus host clock rate (ppm)")
    stale_after_s: float = Field(description="no estimate for this long (the runtime's IMU timeout, host time): "
                                             "the bodies have no current pose")


class ConnectionsPublic(BaseModel):
    """Input limits (server.hardening): what is open now, the caps, and what was refused."""

    websockets_open: int
    requests_in_flight: int
    refused: dict[str, int] = Field(description="refusals by reason: body_too_large, json, requests_per_client, "
                                                "websockets, websockets_per_client")
    max_body_bytes: int
    max_requests_per_client: int
    max_websockets: int
    max_websockets_per_client: int


class StatusPublic(BaseModel):
    device: DevicePublic
    rates: RatesPublic
    freshness: FreshnessPublic
    threads: dict[str, ThreadPublic] = Field(description="supervised threads: acquisition, fusion, watchdog, "
                                                         "calibration_watcher")
    filter: FilterPublic
    lag_ms: LagPublic
    clients: ClientsPublic
    recording: RecordingStatePublic
    replay: ReplayPublic | None
    simulator: SimulatorPublic
    rig: RigPublic
    connections: ConnectionsPublic | None = None
    counters: dict[str, int]
    view3d_port: int | None = Field(description="port of the viser 3D view (null: disabled)")
    igtl: IgtlPublic | None = Field(None, description="the OpenIGTLink server (null: not running)")
    uptime_s: float
    startup: dict[str, Any] | None = Field(None, description="warming_up: the filter kernels are loading (the "
                                                             "device opens after); warm_up_s: how long it took")
    last_error: str | None
    storage: StoragePublic | None = Field(None, description="the calibration database (null without --db)")


# ---------------------------------------------------------------------------------- control


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FilterRequest(_Request):
    name: Name = Field(description="one of the available filters", examples=["riekf"])


class ScenarioRequest(_Request):
    name: Name = Field(description="a simulator scenario", examples=["freehand"])


class DeviceRequest(_Request):
    action: Literal["start", "stop", "restart"]


class RecordingStartRequest(_Request):
    name: RecordingId | None = Field(None, description="id of the new recording (default: rec-DATE-TIME)")


class ReplayRequest(_Request):
    id: RecordingId
    speed: float = Field(1.0, gt=0, le=50, description="1 = real time")
    loop: bool = False


class ControlPublic(BaseModel):
    ok: bool = True
    message: str
    filter: str
    mode: str | None
    scenario: str | None


class RecordingPublic(BaseModel):
    id: str
    file: str
    size_bytes: int
    active: bool
    complete: bool
    source: str | None
    start_time_utc: str | None
    rig_name: str | None
    sha256: str | None
    scenario: str | None
    has_sidecar: bool


class RecordingDeletedPublic(BaseModel):
    id: str
    deleted: list[str] = Field(description="files removed (bytes, sidecar)")


class RecordingStartedPublic(BaseModel):
    id: str
    path: str


class RecordingStoppedPublic(BaseModel):
    id: str
    path: str
    sidecar: dict[str, Any]


# ---------------------------------------------------------------------------------- calibrations


class CalibrationListPublic(BaseModel):
    database: str | None = Field(description="the store in use (null: none configured)")
    rig: str | None = Field(description="rig whose calibrations are listed")
    active_generation: int | None
    items: list[dict[str, Any]] = Field(description="calibration versions, newest first")
