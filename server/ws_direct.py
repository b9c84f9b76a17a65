"""Frame once, write to every client: the pose fan-out's fast path below the ASGI ``send``.

Through ASGI each client's copy of a message goes ``WebSocket.send_text`` -> the middlewares'
``send`` wrappers -> uvicorn's protocol, which UTF-8 encodes it, builds a frame and writes it;
and a sender task per client has to wake up for it. With 50 clients at 250 Hz that is 12 500
task steps and framings a second for the same bytes. Here the hub builds the websocket frame
of a message once (RFC 6455 5.2: server frames are unmasked; FIN + text opcode, 7/16/64-bit
length) and writes it to each client's transport straight from its drain, when that client
has nothing queued and its transport accepts data; otherwise the message takes the ordinary
path (queue + sender task, which batches). Writes happen on the event loop, between whole
frames, so uvicorn's own frames (pings, close) interleave correctly.

Only uvicorn's sans-I/O websockets protocol (its default) is recognised, and only without
extensions (no permessage-deflate, which the console disables): anything else, or a ``send``
wrapped by a middleware this module does not see through, keeps the ASGI path.
"""
from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

_PROTOCOL_NAMES = ("WebSocketsSansIOProtocol",)
_MAX_DEPTH = 8


def text_frame(payload: bytes) -> bytes:
    """One unmasked, final text frame carrying ``payload`` (UTF-8), RFC 6455 5.2."""
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", 0x81, n)
    elif n < 1 << 16:
        head = struct.pack("!BBH", 0x81, 126, n)
    else:
        head = struct.pack("!BBQ", 0x81, 127, n)
    return head + payload


def _find_protocol(send: Any, depth: int = 0):
    """The uvicorn protocol object behind an ASGI ``send`` (through closures of wrappers), or None."""
    if depth > _MAX_DEPTH or send is None:
        return None
    owner = getattr(send, "__self__", None)
    if owner is not None and type(owner).__name__ in _PROTOCOL_NAMES:
        return owner
    fn = getattr(send, "__func__", send)
    for cell in getattr(fn, "__closure__", None) or ():
        try:
            v = cell.cell_contents
        except ValueError:  # an empty cell
            continue
        if callable(v):
            p = _find_protocol(v, depth + 1)
            if p is not None:
                return p
    return None


def direct_writer(ws) -> Callable[[bytes], bool] | None:
    """``write(frame) -> bool`` for an accepted Starlette ``WebSocket``: writes the frame now and
    returns True, or returns False (closing, paused by flow control) so the caller queues it.
    None when this connection has no such path."""
    proto = _find_protocol(getattr(ws, "_send", None))
    if proto is None:
        return None
    conn = getattr(proto, "conn", None)
    transport = getattr(proto, "transport", None)
    writable = getattr(proto, "writable", None)
    if conn is None or transport is None or writable is None or getattr(conn, "extensions", None):
        return None
    if not getattr(proto, "handshake_complete", False):
        return None

    def write(frame: bytes) -> bool:
        if proto.close_sent or proto.disconnected or not writable.is_set() or transport.is_closing():
            return False
        transport.write(frame)
        return True

    return write


__all__ = ["direct_writer", "text_frame"]
