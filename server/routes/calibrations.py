"""``/api/calibrations``: read-only listing of the stored calibration versions of the rig in use."""
from __future__ import annotations

from fastapi import APIRouter

from server.auth import Role, require
from server.deps import RuntimeDep, SettingsDep
from server.schemas import CalibrationListPublic

router = APIRouter(prefix="/api/calibrations", tags=["calibrations"])


@router.get("", response_model=CalibrationListPublic, summary="List calibration versions",
            description="The calibration versions stored for the rig in use, newest first, with which are "
                        "active. Without a database (`--db`) the list is empty and `database` is null.",
            dependencies=[require(Role.viewer)])
def list_calibrations(runtime: RuntimeDep, settings: SettingsDep) -> CalibrationListPublic:
    items, gen = runtime.calibration_versions()
    return CalibrationListPublic(database=str(settings.db) if settings.db else None, rig=runtime.rig_name,
                                 active_generation=gen, items=items)
