"""Websockets: ``/ws/pose`` (every estimate with its covariance) and ``/ws/frames`` (decoded frames).

``/ws/pose?rate_hz=R`` or a message ``{"rate_hz": R}`` (``null`` or 0 = every
estimate, 250 Hz on the reference rig) lowers the rate on the device-time
schedule. Messages are JSON objects with a ``type``, or, when the client fell
behind, a JSON array of such objects (oldest first; the rate is kept, several
objects travel in one websocket message):

- ``pose``: fields as ``GET /api/pose`` without ``age_ms``; ``status`` is the
  tracker's while the data is fresh, ``stale`` with a ``reason`` otherwise;
- ``status``: the freshness verdict (:mod:`server.freshness`): the first message
  of every connection, then one at every change (``state`` fresh / stale / lost,
  ``reason_code``, ``reason``; a recovery carries ``recovered_after_ms``). When
  the device goes silent no pose comes: this message says so at once;
- ``ack`` (a rate change), ``error`` (a bad message; the connection stays open).

A bad query parameter refuses the handshake with HTTP 422 and a JSON ``detail``.

``/ws/frames?types=imu,camera`` streams frames (``type`` imu, camera, status,
hello) for tools, optionally only some types.

Each client has its own bounded queue (``ws_queue_len``); a client that reads
too slowly loses its own oldest messages, counted in ``/api/status``.
"""
from __future__ import annotations

import asyncio
import json
import math

from fastapi import APIRouter, WebSocket
from fastapi.responses import JSONResponse
from starlette.websockets import WebSocketDisconnect

from server.auth import WatchedViewer
from server.deps import RuntimeDep
from server.encode import status_json
from server.hardening import JsonInputError, strict_json_loads
from sensor.decoder import TYPE_NAMES
from server.hub import Channel, Subscriber
from server.ws_direct import direct_writer

router = APIRouter(tags=["websockets"])

MAX_RATE_HZ = 1000.0
MAX_MESSAGE_CHARS = 1024  # a client's message (the only one is {"rate_hz": R})
FRAME_TYPES = tuple(TYPE_NAMES.values())  # imu, camera, status, hello
_TYPE_CODES = {name: code for code, name in TYPE_NAMES.items()}


def parse_rate(value) -> float | None:
    """``rate_hz``: a number in (0, 1000], or null/0 for every estimate; ValueError with a message."""
    if value is None or value == "" or value == 0:
        return None
    if isinstance(value, bool):
        raise ValueError("rate_hz must be a number, not a boolean")
    shown = _shown(value)
    try:
        r = float(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer too large for a float
        raise ValueError(f"rate_hz must be a number in (0, {MAX_RATE_HZ:g}], got {shown}") from None
    if not math.isfinite(r) or r < 0 or r > MAX_RATE_HZ:
        raise ValueError(f"rate_hz must be in (0, {MAX_RATE_HZ:g}] (or 0 for every estimate), got {shown}")
    return r or None


def _shown(value, limit: int = 40) -> str:
    """``repr`` of a client's value, cut: error messages never echo large input."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10 ** 30:
        return f"an integer of {len(str(abs(value)))} digits"
    r = repr(value)
    return r if len(r) <= limit else r[:limit] + "..."


async def _deny(ws: WebSocket, status: int, message: str) -> None:
    try:
        await ws.send_denial_response(JSONResponse({"detail": message}, status_code=status))
    except RuntimeError:  # server without the denial-response extension
        await ws.close(code=1008, reason=message[:120])


async def _pump(ws: WebSocket, sub: Subscriber) -> None:
    while True:
        text, n = await sub.next_text()  # one object, or an array of them when the client fell behind
        sub.sending = True  # the hub's direct path waits until these are written (order)
        try:
            await ws.send_text(text)
        finally:
            sub.sending = False
        sub.sent += n
        sub.messages += 1


def _subscribed(ws: WebSocket, runtime, sub: Subscriber) -> Subscriber:
    s = runtime.settings
    sub.max_batch = s.ws_max_batch
    sub.writer = direct_writer(ws) if s.ws_direct else None
    return sub


def _peer(ws: WebSocket) -> str:
    c = ws.client
    return f"{c.host}:{c.port}" if c else ""


async def _serve(ws: WebSocket, channel: Channel, sub: Subscriber, on_text=None) -> None:
    sender = asyncio.create_task(_pump(ws, sub))
    try:
        while True:
            receive = asyncio.create_task(ws.receive())
            done, _ = await asyncio.wait({receive, sender}, return_when=asyncio.FIRST_COMPLETED)
            if sender in done:  # the socket failed under the sender
                receive.cancel()
                break
            msg = receive.result()
            if msg["type"] == "websocket.disconnect":
                break
            text = msg.get("text")
            if text is None and msg.get("bytes") is not None:
                text = msg["bytes"].decode("utf-8", "replace")
            if on_text is not None and text is not None:
                reply = on_text(text)
                if reply is not None:
                    sub.put(json.dumps(reply))
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        channel.unsubscribe(sub)
        sender.cancel()
        try:
            await sender
        except (asyncio.CancelledError, Exception):  # noqa: BLE001 - the socket is gone
            pass


@router.websocket("/ws/pose")
async def ws_pose(ws: WebSocket, runtime: RuntimeDep, _: WatchedViewer):
    """Every estimate as JSON (see module doc)."""
    try:
        rate = parse_rate(ws.query_params.get("rate_hz"))
    except ValueError as e:
        await _deny(ws, 422, str(e))
        return
    await ws.accept()
    channel = runtime.pose_channel
    sub = _subscribed(ws, runtime, channel.subscribe(rate, _peer(ws), control=True))
    sub.put(status_json(runtime.status_message()))  # where things stand, before the first pose

    def on_text(text: str):
        if len(text) > MAX_MESSAGE_CHARS:
            return {"type": "error", "detail": f"messages are at most {MAX_MESSAGE_CHARS} characters "
                                               f"(got {len(text)})"}
        try:
            doc = strict_json_loads(text)
        except JsonInputError as e:
            return {"type": "error", "detail": f"messages must be JSON objects like {{\"rate_hz\": 30}}: {e}"}
        if not isinstance(doc, dict) or set(doc) - {"rate_hz"} or "rate_hz" not in doc:
            return {"type": "error", "detail": "the only message is {\"rate_hz\": R} (R in (0, 1000], or null)"}
        try:
            r = parse_rate(doc["rate_hz"])
        except ValueError as e:
            return {"type": "error", "detail": str(e)}
        sub.set_rate(r)
        return {"type": "ack", "rate_hz": r}

    await _serve(ws, channel, sub, on_text)


@router.websocket("/ws/frames")
async def ws_frames(ws: WebSocket, runtime: RuntimeDep, _: WatchedViewer):
    """Decoded frames as JSON, optionally only ``?types=imu,camera``."""
    raw = ws.query_params.get("types")
    want = None
    if raw:
        types = {t.strip() for t in raw.split(",") if t.strip()}
        bad = types - set(FRAME_TYPES)
        if bad or not types:
            await _deny(ws, 422, f"types must be a comma-separated subset of {', '.join(FRAME_TYPES)}; "
                                 f"got {raw!r}")
            return
        wanted = {_TYPE_CODES[t] for t in types}
        want = lambda f: getattr(f, "type", None) in wanted  # noqa: E731
    try:
        rate = parse_rate(ws.query_params.get("rate_hz"))
    except ValueError as e:
        await _deny(ws, 422, str(e))
        return
    await ws.accept()
    channel = runtime.frame_channel
    sub = _subscribed(ws, runtime, channel.subscribe(rate, _peer(ws), want=want, control=True))
    await _serve(ws, channel, sub)
