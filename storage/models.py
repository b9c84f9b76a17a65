"""Records the store hands out: frozen dataclasses with JSON-ready ``to_dict()``.

``to_dict()`` gives plain JSON types only (ISO 8601 UTC strings for times, lists, no
numpy), ready for FastAPI responses or ``json.dumps``. FastAPI can also take the
dataclasses themselves as response models.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from datetime import datetime
from typing import Any


def _jsonable(v: Any) -> Any:
    if isinstance(v, datetime):
        return v.isoformat()
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if hasattr(v, "to_dict"):
        return v.to_dict()
    return copy.deepcopy(v)


class _Record:
    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self)}  # type: ignore[arg-type]


@dataclass(frozen=True)
class RigInfo(_Record):
    id: int
    name: str
    created_utc: datetime
    generation: int
    base_doc: dict[str, Any] = field(repr=False)


@dataclass(frozen=True)
class CalibrationVersion(_Record):
    """One stored calibration result for ``(rig, kind, index)``; ``number`` counts 1, 2, 3 per target.

    ``params`` maps rig field paths to values (see :mod:`rig.fields`); ``active`` and
    ``activated_utc`` are the state when this record was read.
    """

    id: int
    rig_id: int
    kind: str
    index: int
    number: int
    params: dict[str, Any]
    quality: dict[str, Any]
    source_recording: str | None
    author: str
    note: str
    created_utc: datetime
    active: bool
    activated_utc: datetime | None = None


@dataclass(frozen=True)
class AuditEntry(_Record):
    """One audit row. ``actor`` is the principal's name (or the command line's user); rows of a
    request to the console also carry the principal's id and role, the client address, the
    target and the outcome (``ok``/``denied``/``failed`` with the HTTP status)."""

    id: int
    utc: datetime
    actor: str
    action: str  # add_rig, add_version, activate, ..., create_token, revoke_token, or a request's route
    rig_id: int | None
    version_id: int | None
    detail: dict[str, Any]
    principal_id: int | None = None
    role: str | None = None
    client: str | None = None
    target: str | None = None
    outcome: str | None = None


@dataclass(frozen=True)
class Recording(_Record):
    """A recording in the index; ``sidecar`` is its ``oitrack.recording/1`` document."""

    id: int
    path: str
    source: str
    rig_name: str | None
    start_time_utc: datetime | None
    byte_count: int
    sha256: str
    complete: bool
    sidecar: dict[str, Any] = field(repr=False)
    added_utc: datetime | None = None


@dataclass(frozen=True)
class ImportResult(_Record):
    rig: RigInfo
    created_rig: bool
    versions: tuple[CalibrationVersion, ...]
