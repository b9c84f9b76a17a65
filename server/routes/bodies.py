"""``/api/bodies``: the rig's bodies (Sensor Unit, tools, the reference) and each one's latest state."""
from __future__ import annotations

import time
from dataclasses import replace

from fastapi import APIRouter

from server.auth import Role, require
from server.deps import RuntimeDep
from server.encode import body_dict, relative_dict
from server.schemas import BodiesPublic

router = APIRouter(prefix="/api/bodies", tags=["pose"], dependencies=[require(Role.viewer)])


@router.get("", response_model=BodiesPublic, summary="The rig's bodies and their latest state",
            description="Every body of the active rig (kind, markers, tip, whether it is the reference) with its "
                        "state in the latest estimate: status (the tracker's while the data is fresh, else "
                        "stale / lost), tracking / partly hidden / coasting / missing, markers used per camera, "
                        "RMS residual in px and mm, NIS; and every other body in the reference's frame.")
def get_bodies(runtime: RuntimeDep) -> BodiesPublic:
    rig = runtime.rig
    pub = runtime.latest
    latest = {}
    relative = []
    if pub is not None:
        v = runtime.freshness(time.monotonic())
        if not v.fresh:
            pub = replace(pub, status=v.state, reason=v.reason, reason_code=v.reason_code)
        latest = {b.name: body_dict(b, pub) for b in pub.est.bodies}
        relative = [relative_dict(r, pub) for r in pub.est.relative]
    tracked = {rig.unit.name} | {t.name for t in rig.tools}
    bodies = [{"name": b.name, "kind": b.kind, "n_markers": b.n_markers, "reference": b.name == rig.reference,
               "tracked": b.name in tracked, "tip_X_m": None if b.tip_X_m is None else [float(x) for x in b.tip_X_m],
               "latest": latest.get(b.name)} for b in rig.bodies]
    return BodiesPublic.model_validate({"reference": rig.reference, "bodies": bodies, "relative": relative})
