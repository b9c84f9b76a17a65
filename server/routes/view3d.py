"""The 3D view through the console: same origin, same credential (viewer).

viser serves its own client and websocket on a port of its own, which has no notion of a
credential. So the console binds viser to loopback (``127.0.0.1``, ``--viser-port``) and
serves the browser both halves itself:

- ``GET /view3d/``: viser's client build (one HTML file from the viser package);
- ``WS /view3d``: the client's websocket (it connects to its page's own URL), relayed message
  by message to viser's loopback port after the console checked Host, Origin and the viewer
  role, and watched like every websocket (closed when the credential ends).

The view has no control widgets (filter, reset and scenario are on the console page, behind
the operator role), so nothing reaching viser can change the tracker. A local process that
connects to viser's loopback port directly sees the scene (pose, rig, rays) but can change
nothing: said in the README.

Lazy imports (deliberate, start time): viser and the websocket client when the 3D view is used.
"""
from __future__ import annotations

import asyncio
from pathlib import Path

from fastapi import APIRouter, WebSocket
from fastapi.responses import HTMLResponse, RedirectResponse
from starlette.websockets import WebSocketDisconnect

from server.auth import RequirePage, WatchedViewer
from server.errors import ControlError

router = APIRouter(include_in_schema=False, tags=["view3d"])


def _client_html() -> Path:
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


@router.get("/view3d")
def view3d_redirect(_: RequirePage) -> RedirectResponse:
    return RedirectResponse("/view3d/", status_code=307)


@router.get("/view3d/")
def view3d_page(_: RequirePage) -> HTMLResponse:
    p = _client_html()
    if not p.is_file():
        raise ControlError(503, "the 3D view's client is not installed (viser's client build is missing)")
    return HTMLResponse(p.read_bytes(), headers={"Cache-Control": "no-cache"})


@router.websocket("/view3d")
async def view3d_socket(ws: WebSocket, _: WatchedViewer):
    view = getattr(ws.app.state, "view3d", None)
    port = getattr(view, "port", None)
    if view is None or not port:
        await ws.send_denial_response(HTMLResponse("the 3D view is off (--viser-port off)", status_code=503))
        return
    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    asked = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    try:
        upstream = await connect(f"ws://127.0.0.1:{port}/", subprotocols=asked or None, max_size=None,
                                 compression=None, open_timeout=10)
    except (OSError, asyncio.TimeoutError) as e:
        await ws.send_denial_response(HTMLResponse(f"the 3D view is not reachable: {e}", status_code=503))
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def down():  # viser -> browser
        async for msg in upstream:
            if isinstance(msg, bytes):
                await ws.send_bytes(msg)
            else:
                await ws.send_text(msg)

    async def up():  # browser -> viser (camera moves, clicks: the view has no control widgets)
        while True:
            m = await ws.receive()
            if m["type"] == "websocket.disconnect":
                return
            if m.get("bytes") is not None:
                await upstream.send(m["bytes"])
            elif m.get("text") is not None:
                await upstream.send(m["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, ConnectionClosed, RuntimeError):
        pass
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        try:
            await ws.close()
        except (RuntimeError, WebSocketDisconnect):  # the browser is gone already
            pass
