"""One replay job, as ``oitrack replay`` runs it and as every task of ``oitrack batch replay`` does.

:func:`replay_recording` is the single code path from a recording's bytes (and sidecar) to
estimates: the rig (given, else the sidecar's, else the built-in thesis rig), the filter
parameters and tracker configuration from the options, then
:func:`pipeline.replay.replay_bytes`. The CSV is always the replay CSV of its estimates
(:func:`pipeline.replay.columns_to_csv` of the columns or :func:`pipeline.replay.estimates_to_csv`
of the objects: the same bytes), so a batch's CSV is byte for byte the CSV of ``oitrack replay`` for the same
recording, filter and options (a test checks it).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from fusion.params import FilterParams
from fusion.tracker import TrackerConfig
from fusion.types import CorrectionReport
from pipeline.replay import ReplayResult, replay_bytes
from rig.io import RigError, default_rig, parse_rig
from rig.model import Rig


@dataclass(frozen=True)
class ReplayOptions:
    """What ``oitrack replay`` takes besides the recording: ``sigma_px`` (1 sigma, px) instead of the
    automatic pixel-noise estimate, or ``rig_tuning`` (the rig's own tuning, no estimation);
    ``estimate_time_offset``: the camera time offset estimated online on top of the rig's
    (:mod:`fusion.filter_base`; extra CSV columns, :func:`pipeline.replay.time_offset_columns`)."""

    sigma_px: float | None = None
    rig_tuning: bool = False
    estimate_time_offset: bool = False

    def __post_init__(self):
        if self.sigma_px is not None and not (self.sigma_px > 0):
            raise ValueError(f"sigma_px must be positive, got {self.sigma_px}")


@dataclass
class ReplayOutcome:
    result: ReplayResult
    rig: Rig
    rig_source: str  # where the rig came from, for messages
    reports: list[CorrectionReport] = field(default_factory=list)  # with collect_reports=True


def rig_for_recording(rig: Rig | dict | None, sidecar: dict | None, rig_label: str | None = None) -> tuple[Rig, str]:
    """The rig to replay with: ``rig`` (a Rig or an ``oitrack.rig/1`` document) if given, else the one
    in the recording's sidecar, else the built-in thesis rig; and a label saying which."""
    if isinstance(rig, Rig):
        return rig, rig_label or "given rig"
    if isinstance(rig, dict):
        return parse_rig(rig), rig_label or "given rig"
    if sidecar and isinstance(sidecar.get("rig"), dict):
        try:
            return parse_rig(sidecar["rig"]), "recording sidecar"
        except RigError as e:
            raise RigError(f"sidecar rig {e.field}", f"{e.message} (pass --rig FILE to override)") from None
    return default_rig(), "built-in thesis rig"


def replay_recording(data: bytes, sidecar: dict | None, filter_name: str, *, rig: Rig | dict | None = None,
                     rig_label: str | None = None, options: ReplayOptions = ReplayOptions(),
                     progress: Callable[[int, int], None] | None = None,
                     collect_reports: bool = False) -> ReplayOutcome:
    """Replay ``data`` with ``filter_name``; ``collect_reports`` also keeps every camera correction's
    :class:`fusion.types.CorrectionReport` (NIS and its degrees of freedom) for statistics."""
    rig_obj, rig_src = rig_for_recording(rig, sidecar, rig_label)
    overrides: dict[str, Any] = {} if options.sigma_px is None else {"sigma_px": options.sigma_px}
    if options.estimate_time_offset:
        overrides["estimate_time_offset"] = True
    params = FilterParams.from_rig(rig_obj, **overrides)
    config = TrackerConfig(adaptive_pixel_noise=options.sigma_px is None and not options.rig_tuning)
    reports: list[CorrectionReport] = []
    res = replay_bytes(data, rig_obj, filter_name, params, config, progress,
                       reports=reports if collect_reports else None)
    return ReplayOutcome(res, rig_obj, rig_src, reports)
