"""``/api/recordings``: start/stop a recording of the raw wire bytes, list, download and delete them.

A recording stops itself at ``recording_max_bytes`` / ``recording_max_s`` or when free space
falls below half of ``recordings_min_free_bytes`` (its sidecar is complete; ``/api/status``
``recording.last.stopped_because`` says why); it does not start with less free space than that.
"""
from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Path
from fastapi.responses import FileResponse

from server.auth import Role, require
from server.deps import RuntimeDep, errors
from server.errors import ControlError
from server.schemas import (
    RecordingDeletedPublic,
    RecordingId,
    RecordingPublic,
    RecordingStartedPublic,
    RecordingStartRequest,
    RecordingStoppedPublic,
)

router = APIRouter(prefix="/api/recordings", tags=["recordings"], dependencies=[require(Role.operator)])

IdPath = Annotated[RecordingId, Path(description="recording id (file name without .bin)")]


@router.get("", response_model=list[RecordingPublic], summary="List recordings",
            description="Recordings in the recordings folder, newest first.")
def list_recordings(runtime: RuntimeDep) -> list[RecordingPublic]:
    return [RecordingPublic.model_validate(r) for r in runtime.list_recordings()]


@router.post("/start", response_model=RecordingStartedPublic, status_code=201, summary="Start a recording",
             responses=errors(409, 503),
             description="Record the raw bytes of the live device (exactly the wire stream, protocol v1) with "
                         "a JSON sidecar (rig, source). 409 when already recording or nothing is running.")
def start_recording(runtime: RuntimeDep, body: RecordingStartRequest | None = None) -> RecordingStartedPublic:
    rec = runtime.start_recording(body.name if body is not None else None)
    return RecordingStartedPublic(id=rec["id"], path=rec["path"])


@router.post("/stop", response_model=RecordingStoppedPublic, summary="Stop the recording", responses=errors(409),
             description="Finish the recording; answers with its final sidecar.")
def stop_recording(runtime: RuntimeDep) -> RecordingStoppedPublic:
    rec = runtime.stop_recording()
    return RecordingStoppedPublic(id=rec["id"], path=rec["path"], sidecar=rec["sidecar"])


@router.get("/{rec_id}", response_model=RecordingPublic, summary="One recording", responses=errors(404))
def get_recording(rec_id: IdPath, runtime: RuntimeDep) -> RecordingPublic:
    _, info = runtime.recording(rec_id)
    return RecordingPublic.model_validate(info)


@router.delete("/{rec_id}", response_model=RecordingDeletedPublic, summary="Delete a recording",
               responses=errors(404, 409),
               description="Remove the recording's bytes and sidecar. 409 while it is being recorded or replayed. "
                           "Retention (settings recordings_keep_days, recordings_max_total_bytes) deletes old "
                           "recordings by itself when a recording starts or stops.")
def delete_recording(rec_id: IdPath, runtime: RuntimeDep) -> RecordingDeletedPublic:
    return RecordingDeletedPublic(id=rec_id, deleted=runtime.delete_recording(rec_id))


@router.get("/{rec_id}/download", summary="Download a recording's bytes", response_class=FileResponse,
            responses={200: {"content": {"application/octet-stream": {}},
                             "description": "the raw wire bytes (protocol v1)"}, **errors(404, 409)},
            description="The `.bin` file as recorded; decode it with `oitrack inspect`. Its sidecar is "
                        "`GET /api/recordings/{id}/sidecar`. 409 while it is still being written.")
def download(rec_id: IdPath, runtime: RuntimeDep) -> FileResponse:
    path, info = runtime.recording(rec_id)
    if info["active"]:
        raise ControlError(409, f"{rec_id!r} is still being recorded; stop the recording first")
    return FileResponse(path, media_type="application/octet-stream", filename=path.name)


@router.get("/{rec_id}/sidecar", summary="A recording's sidecar", responses=errors(404),
            description="The `oitrack.recording/1` JSON document beside the bytes (rig, source, sha256).")
def sidecar(rec_id: IdPath, runtime: RuntimeDep) -> dict:
    path, _ = runtime.recording(rec_id)
    sp = path.with_suffix(".json")
    if not sp.is_file():
        raise ControlError(404, f"recording {rec_id!r} has no sidecar")
    return json.loads(sp.read_text(encoding="utf-8"))
