"""``/api/wizards``: the calibration wizards, fed from the console's live stream, saved as store versions.

Flow (one unfinished session per kind)::

    GET  /api/wizards                              kinds, their steps, options (bounds), index choices
    POST /api/wizards/sessions {kind, index?, options?}  -> 201 session (starts collecting; on the
                                                   simulator the scenario is switched: session.source)
    GET  /api/wizards/sessions/{id}                the session: state, progress (5 Hz), job, review, saved
    WS   /ws/wizards/{id}[?rate_hz=5]              the same document whenever it changes (at most rate_hz)
    POST /api/wizards/sessions/{id}/advance {force?}   next step (409 with the reason when refused)
    POST /api/wizards/sessions/{id}/compute        202: job running (409 with the reason when refused)
    GET  /api/wizards/sessions/{id}/review         result, quality, difference from the active version
    POST /api/wizards/sessions/{id}/accept {author, note?}  a new version in the store, activated
    POST /api/wizards/sessions/{id}/reject         discard the result (nothing stored; the session ends)
    POST /api/wizards/sessions/{id}/resume         back to collecting (after a failure, or from a review)
    POST /api/wizards/sessions/{id}/cancel         end the session
    GET  /api/wizards/history?kind=&index=         stored versions of the console's rig, newest first

Errors: 404 unknown session, 409 not possible in the session's state (the sentence
says why), 422 bad input (FastAPI's list form), 503 no database / runtime not running.

The router's lifespan builds the :class:`server.wizards.WizardManager` after the
console runtime started, and closes every session (joining its threads) before
the runtime stops.
"""
from __future__ import annotations

import asyncio
import json
import math
from contextlib import asynccontextmanager
from typing import Annotated

from fastapi import APIRouter, Depends, Query, WebSocket
from fastapi.responses import JSONResponse
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocketDisconnect

from server.auth import RequireCalibrator, Role, WatchedViewer, require
from server.deps import errors
from server.errors import ControlError
from server.wizards.manager import UNSET, WizardManager
from server.wizards.schemas import (
    AcceptPublic,
    AcceptRequest,
    AdvancePublic,
    AdvanceRequest,
    HistoryPublic,
    ReviewPublic,
    SessionId,
    SessionListPublic,
    StartRequest,
    WizardCatalogPublic,
    WizardKind,
    WizardSessionPublic,
)

WS_MAX_RATE_HZ = 20.0


@asynccontextmanager
async def lifespan(app):
    manager = WizardManager(app.state.runtime, app.state.settings)
    app.state.wizards = manager
    try:
        yield
    finally:
        app.state.wizards = None
        await asyncio.to_thread(manager.close)


router = APIRouter(tags=["wizards"], lifespan=lifespan)


def get_wizards(conn: HTTPConnection) -> WizardManager:
    m = getattr(conn.app.state, "wizards", None)
    if m is None:
        raise ControlError(503, "the wizards are not running (the server is starting or stopping)")
    return m


WizardsDep = Annotated[WizardManager, Depends(get_wizards)]
P = "/api/wizards"
READ = [require(Role.viewer)]  # watch: catalog, sessions, review, history, the session websocket
WRITE = [require(Role.calibrator)]  # start, step, compute, accept, reject, resume, cancel


@router.get(P, dependencies=READ,
            response_model=WizardCatalogPublic, summary="List the calibration wizards",
            description="Every calibration kind with its description, the rig fields it determines, its steps, "
                        "what `index` selects and its valid values, and the options with their bounds.")
def catalog(wz: WizardsDep) -> WizardCatalogPublic:
    rt = wz.runtime
    return WizardCatalogPublic(kinds=wz.kinds(), simulated=rt.settings.simulated, mode=rt.mode,
                               scenario=rt.scenario, database=rt.settings.db_display,
                               rig=wz.rig_name())


@router.get(P + "/sessions", dependencies=READ,
            response_model=SessionListPublic, summary="List wizard sessions",
            description="Unfinished sessions and the newest ended ones, newest first.")
def list_sessions(wz: WizardsDep) -> SessionListPublic:
    return SessionListPublic(items=wz.list())


@router.post(P + "/sessions", dependencies=WRITE,
             response_model=WizardSessionPublic, status_code=201, summary="Start a wizard",
             responses=errors(409, 503),
             description="Builds the wizard on the rig the console uses now and feeds it the live frames. On the "
                         "built-in simulator the scenario the wizard needs is switched on (`source.message` says "
                         "so; the first seconds of a switch to the LED target are skipped); on a real device "
                         "nothing is switched. 409 when a session of the same kind is open, or when another open "
                         "session needs the simulator to play another scenario.")
def start_session(body: StartRequest, wz: WizardsDep) -> dict:
    return wz.start(body.kind, body.index, body.options).snapshot()


@router.get(P + "/sessions/{session_id}", dependencies=READ,
            response_model=WizardSessionPublic, summary="A wizard session",
            responses=errors(404),
            description="State, live progress (rebuilt at most 5 times a second), the compute job, the review "
                        "once computed and the saved version once accepted.")
def get_session(session_id: SessionId, wz: WizardsDep) -> dict:
    return wz.get(session_id).snapshot()


@router.post(P + "/sessions/{session_id}/advance", dependencies=WRITE,
             response_model=AdvancePublic, summary="Next step",
             responses=errors(404, 409),
             description="On to the wizard's next step; 409 with the reason while the step lacks data (unless "
                         "`force`) or on the last step. On the simulator the next step's scenario is switched on.")
def advance(session_id: SessionId, wz: WizardsDep, body: AdvanceRequest | None = None) -> AdvancePublic:
    ok, why = wz.advance(session_id, bool(body.force) if body else False)
    if not ok:
        raise ControlError(409, f"cannot go on: {why}")
    return AdvancePublic(message=why, session=wz.get(session_id).snapshot())


@router.post(P + "/sessions/{session_id}/compute", dependencies=WRITE,
             response_model=WizardSessionPublic, status_code=202,
             summary="Compute the calibration", responses=errors(404, 409),
             description="Stops collecting and runs the calibration in a background job (it can take seconds); "
                         "follow `job.status` (running, done, failed with `job.reason`). 409 with the reason when "
                         "the data cannot determine the parameters yet (too few views, orientations too similar, "
                         "motion during a static step, ...).")
def compute(session_id: SessionId, wz: WizardsDep) -> dict:
    return wz.compute(session_id).snapshot()


@router.get(P + "/sessions/{session_id}/review", dependencies=READ,
            response_model=ReviewPublic, summary="Review the result",
            responses=errors(404, 409),
            description="The result (rig fields), its quality (RMS residuals, standard deviations) and the "
                        "difference from the active version of the same target.")
def review(session_id: SessionId, wz: WizardsDep) -> dict:
    return wz.review(session_id)


@router.post(P + "/sessions/{session_id}/accept", dependencies=WRITE,
             response_model=AcceptPublic, summary="Accept: save a version",
             responses=errors(404, 409, 503),
             description="Saves the reviewed result as the next version of its target in the calibration store "
                         "(author: the signed-in principal; note and quality) and activates it; the console switches to "
                         "it within `storage_poll_s`. 409 when the target's active version changed since the review "
                         "was computed (stale review, naming the version active now). 503 without a database.")
def accept(who: RequireCalibrator, session_id: SessionId, body: AcceptRequest, wz: WizardsDep) -> AcceptPublic:
    against = body.against if "against" in body.model_fields_set else UNSET
    saved = wz.accept(session_id, who.name, body.note, against=against)
    s = wz.get(session_id)
    return AcceptPublic(version=saved, history_url=f"{P}/history?kind={saved['kind']}&index={saved['index']}",
                        session=s.snapshot())


@router.post(P + "/sessions/{session_id}/reject", dependencies=WRITE,
             response_model=WizardSessionPublic, summary="Reject the result",
             responses=errors(404, 409),
             description="Discards the computed result; nothing is stored and the session ends.")
def reject(session_id: SessionId, wz: WizardsDep) -> dict:
    return wz.reject(session_id).snapshot()


@router.post(P + "/sessions/{session_id}/resume", dependencies=WRITE,
             response_model=WizardSessionPublic, summary="Collect more",
             responses=errors(404, 409),
             description="After a failed computation or from a review: back to collecting, keeping the data.")
def resume(session_id: SessionId, wz: WizardsDep) -> dict:
    return wz.resume(session_id).snapshot()


@router.post(P + "/sessions/{session_id}/cancel", dependencies=WRITE,
             response_model=WizardSessionPublic, summary="Cancel",
             responses=errors(404, 409), description="Ends the session; nothing is stored.")
def cancel(session_id: SessionId, wz: WizardsDep) -> dict:
    return wz.cancel(session_id).snapshot()


@router.get(P + "/history", dependencies=READ,
            response_model=HistoryPublic, summary="Stored calibration versions",
            responses=errors(422),
            description="The calibration versions of the console's rig in the store, newest first, optionally of "
                        "one kind and target index (the console's `GET /api/calibrations` lists them all).")
def history(wz: WizardsDep, kind: Annotated[WizardKind | None, Query()] = None,
            index: Annotated[int | None, Query(ge=0, le=63)] = None) -> dict:
    return wz.history(kind, index)


async def _deny(ws: WebSocket, status: int, message: str) -> None:
    try:
        await ws.send_denial_response(JSONResponse({"detail": message}, status_code=status))
    except RuntimeError:  # server without the denial-response extension
        await ws.close(code=1008, reason=message[:120])


@router.websocket("/ws/wizards/{session_id}")
async def ws_session(ws: WebSocket, session_id: str, _: WatchedViewer):
    """The session document (as ``GET .../sessions/{id}``) whenever it changed, at most ``rate_hz`` (default 5)
    times a second; the socket closes (1000) after the document of the ended session was sent."""
    wz = getattr(ws.app.state, "wizards", None)
    if wz is None:
        await _deny(ws, 503, "the wizards are not running")
        return
    try:
        s = wz.get(session_id)
    except ControlError as e:
        await _deny(ws, e.status_code, e.message)
        return
    raw = ws.query_params.get("rate_hz")
    try:
        rate = 5.0 if raw in (None, "") else float(raw)
        if not math.isfinite(rate) or not 0 < rate <= WS_MAX_RATE_HZ:
            raise ValueError
    except ValueError:
        await _deny(ws, 422, f"rate_hz must be a number in (0, {WS_MAX_RATE_HZ:g}], got {raw[:40]!r}")
        return
    await ws.accept()
    receiver = asyncio.create_task(ws.receive())  # tells us when the client goes away
    last = None
    try:
        while True:
            s.touch()  # a page watching the session keeps it alive
            snap = s.snapshot()
            if snap.get("version") != last:
                last = snap.get("version")
                await ws.send_text(json.dumps(snap))
                if snap.get("state") in ("accepted", "rejected", "cancelled"):
                    await ws.close(code=1000)
                    break
            done, _ = await asyncio.wait({receiver}, timeout=1.0 / rate)
            if receiver in done:
                msg = receiver.result()
                if msg["type"] == "websocket.disconnect":
                    break
                receiver = asyncio.create_task(ws.receive())  # messages from the client are ignored
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        receiver.cancel()
