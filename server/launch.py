"""Serving the app: one place for the uvicorn and socket settings the console relies on
(used by ``oitrack serve``, the tests and the benchmark).

- ``TCP_NODELAY`` on the listening socket (inherited by accepted connections on
  Linux): without it Nagle's algorithm holds a pose message back until the
  previous one is acknowledged (delayed ACK, up to 40 ms): median latency 9 ms
  instead of 0.5 ms.
- No permessage-deflate: compressing the same 1 kB JSON once per client and
  message was 70 % of the event loop's time with 50 clients (zlib), for
  nothing on a local network.
- A fixed send buffer (``SO_SNDBUF`` 64 kB, the kernel doubles it; inherited
  too): the kernel's auto-tuning would otherwise queue megabytes (many seconds
  of poses) for a client that does not read, before our per-client queue starts
  dropping the oldest messages; 128 kB is half a second of the 250 Hz stream and
  far more than a local network needs.
- uvicorn's own event loop choice (uvloop when installed).

Lazy imports (deliberate, start time): uvicorn when the server starts.
"""
from __future__ import annotations

import socket

SEND_BUFFER_BYTES = 64 * 1024


def bind_socket(host: str, port: int) -> socket.socket:
    """A listening-ready TCP socket bound to ``(host, port)`` (port 0: any free port); OSError if busy."""
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(fam, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


def uvicorn_server(app, *, log_level: str = "warning"):
    """A ``uvicorn.Server`` for ``app`` with the console's settings (run it with ``sockets=[sock]``).

    From the app's settings (when it has them): ``limit_concurrency`` (open connections and tasks
    in all; 503 beyond), ``ws_max_size`` (largest websocket message a client may send; the
    connection closes with 1009 beyond) and TLS (``certfile``/``keyfile``: uvicorn's own
    ``ssl_certfile``/``ssl_keyfile``). uvicorn's access log is off: :mod:`server.guard` writes one
    with the principal."""
    import uvicorn

    s = getattr(getattr(app, "state", None), "settings", None)
    extra = {}
    if s is not None:
        extra = {"limit_concurrency": s.max_connections, "ws_max_size": s.ws_max_message_bytes}
        if s.certfile is not None:
            extra.update(ssl_certfile=str(s.certfile), ssl_keyfile=str(s.keyfile))
    config = uvicorn.Config(app, log_level=log_level, lifespan="on", ws_per_message_deflate=False,
                            timeout_graceful_shutdown=3, h11_max_incomplete_event_size=16 * 1024, access_log=False,
                            **extra)
    return uvicorn.Server(config)
