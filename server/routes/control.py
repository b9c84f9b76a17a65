"""``/api/control``: switch and reset the filter, start/stop/restart the device, choose the
simulator scenario, start/stop a replay. Every change answers with the resulting state."""
from __future__ import annotations

from fastapi import APIRouter

from server.auth import Role, require
from server.deps import RuntimeDep, errors
from server.schemas import ControlPublic, DeviceRequest, FilterRequest, ReplayPublic, ReplayRequest, ScenarioRequest

router = APIRouter(prefix="/api/control", tags=["control"], dependencies=[require(Role.operator)])


def _state(runtime, message: str) -> ControlPublic:
    return ControlPublic(message=message, filter=runtime.filter_name, mode=runtime.mode, scenario=runtime.scenario)


@router.post("/filter", response_model=ControlPublic, summary="Switch the filter", responses=errors(422),
             description="Replace the running filter by a new one of the given kind on the current rig "
                         "(it initialises again). Unknown names are a 422 listing the valid ones.")
def switch_filter(body: FilterRequest, runtime: RuntimeDep) -> ControlPublic:
    runtime.set_filter(body.name)
    return _state(runtime, f"filter is now {body.name}")


@router.post("/filter/reset", response_model=ControlPublic, summary="Reset the filter",
             description="Forget the filter state; it initialises again from the next frames.")
def reset_filter(runtime: RuntimeDep) -> ControlPublic:
    runtime.reset_filter()
    return _state(runtime, f"{runtime.filter_name} reset")


@router.post("/device", response_model=ControlPublic, summary="Start, stop or restart the device",
             responses=errors(409, 503),
             description="`start` opens the configured device (or the built-in simulator), `stop` closes it "
                         "(and a replay, and a recording), `restart` does both. 409 when starting a running "
                         "device or stopping a stopped one.")
def device(body: DeviceRequest, runtime: RuntimeDep) -> ControlPublic:
    {"start": runtime.start_device, "stop": runtime.stop_device, "restart": runtime.restart_device}[body.action]()
    return _state(runtime, f"device {body.action}ed" if body.action != "stop" else "device stopped")


@router.post("/scenario", response_model=ControlPublic, summary="Choose the simulator scenario",
             responses=errors(409, 422),
             description="Simulator only: a console on a real device answers 409 with the reason. "
                         "Unknown scenarios are a 422 listing the valid ones.")
def scenario(body: ScenarioRequest, runtime: RuntimeDep) -> ControlPublic:
    runtime.set_scenario(body.name)
    return _state(runtime, f"scenario is now {body.name}")


@router.post("/replay", response_model=ReplayPublic, summary="Replay a recording through the live pipeline",
             responses=errors(404, 409, 503),
             description="The recording's bytes go into a pseudo-terminal at real-time pace times `speed` "
                         "and are read like a device (decoder, filter, websockets). The live device is "
                         "stopped meanwhile; `POST /api/control/replay/stop` goes back to it.")
def replay(body: ReplayRequest, runtime: RuntimeDep) -> ReplayPublic:
    info = runtime.start_replay(body.id, speed=body.speed, loop=body.loop)
    return ReplayPublic.model_validate({"id": body.id, **info})


@router.post("/replay/stop", response_model=ControlPublic, summary="Stop the replay", responses=errors(409),
             description="Stop the replay and restart the live device (or simulator).")
def replay_stop(runtime: RuntimeDep) -> ControlPublic:
    runtime.stop_replay()
    return _state(runtime, "replay stopped; back to the live source")
