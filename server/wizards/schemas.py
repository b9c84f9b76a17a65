"""Pydantic schemas of the wizards API (``XRequest`` in, ``XPublic`` out).

Request bodies forbid unknown fields (a typo is a 422, not a silent default).
The wizard's own progress (``progress``) and review documents are described
field by field here and passed through as the state machines make them
(:mod:`calib_wizard.steps`): SI units, names carrying units (``_px``, ``_m_s2``).
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.wizards.catalog import WIZARD_INFO

WizardKind = Literal[tuple(WIZARD_INFO)]  # type: ignore[valid-type]
SessionState = Literal["collecting", "computing", "review", "failed", "accepted", "rejected", "cancelled"]
SessionId = Annotated[str, Field(pattern=r"^[a-z][a-z-]{1,30}-[0-9a-f]{6}$", examples=["accel-1a2b3c"],
                                 description="the id returned when the session started")]
OptionValue = float | int | str


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StartRequest(_Request):
    kind: WizardKind = Field(description="calibration kind (GET /api/wizards lists them)")
    index: int | None = Field(None, ge=0, le=63, description="camera (camera, stereo) or sensor unit "
                                                              "(marker_body, gravity); default: the first valid one")
    options: dict[Annotated[str, Field(max_length=64)], Any] | None = Field(
        None, max_length=32, description="wizard options within their bounds (GET /api/wizards lists them), e.g. "
                                         "{\"min_views\": 8} for test-sized data sets")


class AdvanceRequest(_Request):
    force: bool = Field(False, description="go on even though the current step lacks data")


class AcceptRequest(_Request):
    note: str = Field("", max_length=1000, description="why / what changed (default: the session id)")
    against: int | None = Field(None, description="id of the active version the review showed "
                                "(`review.active_version.id`, null: none); accept is refused with 409 when "
                                "another version was activated meanwhile. Default: the session's review.")
    author: str | None = Field(None, max_length=100, deprecated=True,
                               description="ignored: the version's author is the signed-in principal")


class OptionPublic(BaseModel):
    name: str
    type: str = Field(description="int, float or str")
    min: float | None
    max: float | None
    choices: list[str] | None
    default: OptionValue | None
    description: str


class StepPublic(BaseModel):
    id: str
    title: str
    instructions: str


class WizardKindPublic(BaseModel):
    kind: str
    title: str
    description: str
    fields: list[str] = Field(description="rig fields it determines ({i} = the index)")
    steps: list[StepPublic]
    index_name: Literal["camera", "unit", "tool"] | None = Field(description="what `index` selects (null: single target)")
    index_choices: list[int]
    default_index: int
    options: list[OptionPublic]
    scenarios: list[str] = Field(description="simulator scenario per step (switched to on the simulator)")
    active_session: str | None = Field(description="id of the unfinished session of this kind, if any")


class WizardCatalogPublic(BaseModel):
    kinds: list[WizardKindPublic]
    simulated: bool = Field(description="the console runs on the built-in simulator")
    mode: str | None = Field(description="simulator, device, replay or null (stopped)")
    scenario: str | None
    database: str | None = Field(description="calibration store (null: results cannot be saved)")
    rig: str | None = Field(description="rig of the store the console uses")


class SourcePublic(BaseModel):
    mode: str | None
    simulated: bool
    switched: bool = Field(description="the wizard switched the simulator's scenario")
    scenario: str | None = Field(description="scenario the wizard asked the simulator for")
    filter: str | None = Field(None, description="the console's filter while this wizard collects, when the wizard "
                                                 "switched it (the optical tracker for the LED target)")
    filter_before: str | None = Field(None, description="the filter it goes back to when the wizard ends")
    message: str


class JobPublic(BaseModel):
    status: Literal["idle", "running", "done", "failed"]
    reason: str | None = Field(description="why it failed")
    elapsed_s: float | None


class LivePublic(BaseModel):
    items_fed: int = Field(description="frames (and estimates) given to the wizard")
    items_skipped_settling: int = Field(description="frames skipped after a switch of the simulator: made before "
                                        "the new scenario played (device time)")
    received: int
    dropped: int = Field(description="frames lost because the wizard could not keep up")
    seconds_since_last_frame: float | None
    stalled: bool = Field(description="collecting, but no frame for 2 s")
    settling: bool = Field(description="waiting for the first frame of the new scenario after a switch")
    new_scenario_from_t_s: float | None = Field(None, description="device time from which the simulator's frames "
                                                "show the scenario this step needs (after a switch)")
    stream_restarts: int


class WizardSessionPublic(BaseModel):
    id: str
    kind: str
    title: str
    description: str
    index: int | None
    options: dict[str, Any]
    state: SessionState
    created_utc: str
    steps: list[StepPublic]
    source: SourcePublic
    notes: list[str]
    progress: dict[str, Any] = Field(description="the wizard's progress: step, step_index, n_steps, title, "
                                                 "instructions, hint, fraction (0..1), ready, reason (why it cannot "
                                                 "compute yet), warnings, blobs_seen (per camera), imu_samples, "
                                                 "camera_frames, duration_s, feedback (per kind: coverage grid and "
                                                 "tilt histogram, directions_B, sphere_coverage, ...), residual "
                                                 "(of the active calibration on the data so far, or null)")
    live: LivePublic
    job: JobPublic
    review: dict[str, Any] | None = Field(description="once computed: see GET .../review")
    saved: dict[str, Any] | None = Field(description="once accepted: the stored version (id, number, generation)")
    history_url: str
    version: int = Field(description="snapshot counter (changes when anything changed)")


class SessionListPublic(BaseModel):
    items: list[WizardSessionPublic]


class AdvancePublic(BaseModel):
    message: str
    session: WizardSessionPublic


class ReviewPublic(BaseModel):
    kind: str
    index: int = Field(description="target index in the store (0 for single-target kinds)")
    fields: dict[str, Any] = Field(description="the result: rig field path -> value")
    quality: dict[str, Any] = Field(description="residuals and uncertainties (rms_px, residual_rms_m_s2, std_*, ...)")
    current: dict[str, Any] = Field(description="the same fields in the active rig document")
    diff: list[dict[str, Any]] = Field(description="per field: old, new, changed, max_abs_change[, angle_deg]")
    active_version: dict[str, Any] | None = Field(description="the store's active version of this target the "
                                                  "review was computed against (null: none)")
    stale: bool = Field(False, description="another version is active now (accept would be refused)")
    active_now: dict[str, Any] | None = Field(None, description="the target's active version now")
    model_config = ConfigDict(extra="allow")


class AcceptPublic(BaseModel):
    version: dict[str, Any] = Field(description="the stored calibration version (id, number, active, generation)")
    history_url: str
    session: WizardSessionPublic


class HistoryPublic(BaseModel):
    database: str | None
    rig: str | None
    generation: int | None = None
    items: list[dict[str, Any]] = Field(description="calibration versions, newest first")


__all__ = ["StartRequest", "AdvanceRequest", "AcceptRequest", "WizardCatalogPublic", "WizardSessionPublic",
           "SessionListPublic", "AdvancePublic", "ReviewPublic", "AcceptPublic", "HistoryPublic", "SessionId"]
