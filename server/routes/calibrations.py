"""``/api/calibrations``: the stored calibration versions of the rig in use; activating one (calibrator)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request
from pydantic import BaseModel, ConfigDict, Field

from server.auth import RequireCalibrator, Role, require
from server.deps import RuntimeDep, SettingsDep, errors
from server.schemas import CalibrationListPublic

router = APIRouter(prefix="/api/calibrations", tags=["calibrations"])


@router.get("", response_model=CalibrationListPublic, summary="List calibration versions",
            description="The calibration versions stored for the rig in use, newest first, with which are "
                        "active. Without a database (`--db`) the list is empty and `database` is null.",
            dependencies=[require(Role.viewer)])
def list_calibrations(runtime: RuntimeDep, settings: SettingsDep) -> CalibrationListPublic:
    items, gen = runtime.calibration_versions()
    return CalibrationListPublic(database=settings.db_display, rig=runtime.rig_name,
                                 active_generation=gen, items=items)


@router.post("/{version_id}/activate", summary="Activate a calibration version", responses=errors(404, 409, 503),
             description="Makes a stored version the active one of its target (an older one: the roll-back), "
                         "recorded as done by the signed-in principal; the console switches to it within "
                         "`storage_poll_s`. Calibrator role.")
def activate(who: RequireCalibrator, version_id: Annotated[int, Path(ge=1)], request: Request,
             runtime: RuntimeDep) -> dict:
    request.state.audit_target = f"version {version_id}"
    return runtime.activate_version(version_id, who.name)


class RigImportRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    document: dict = Field(description="a rig document (oitrack.rig/1)")
    name: str | None = Field(None, min_length=1, max_length=200,
                             description="rig name in the store (default: the console's rig)")
    note: str = Field("", max_length=1000)


@router.post("/import", summary="Import a rig document", responses=errors(409, 503), status_code=201,
             description="Into the console's rig (default): every calibration target whose fields differ gets a "
                         "new, activated version by the signed-in principal; fields that are not versioned must "
                         "not differ (409 naming them). Another name creates that rig. Calibrator role.")
def import_rig(who: RequireCalibrator, body: RigImportRequest, request: Request, runtime: RuntimeDep) -> dict:
    request.state.audit_target = f"rig {body.name or runtime.rig_name}"
    out = runtime.import_rig(body.document, body.name, who.name, body.note)
    return {"rig": out["rig"]["name"], "created_rig": out["created_rig"],
            "versions": [{k: v[k] for k in ("id", "kind", "index", "number", "author")} for v in out["versions"]]}
