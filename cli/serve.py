"""``oitrack serve``: the console (REST + websockets + web page + viser 3D view + OpenIGTLink).

With no ``--device`` it starts the built-in simulator on a pseudo-terminal at
real-time pace and reads it through the same serial path as a device. Every
option also reads ``OITRACK_<NAME>`` from the environment (``OITRACK_DEVICE``,
``OITRACK_HTTP_PORT``, ...); a command-line option wins. Ctrl-C stops the
server, the threads and the ports cleanly.

``--igtl-port PORT`` adds the OpenIGTLink server (:mod:`server.igtl.server`) on
``--igtl-host`` (loopback by default; another address prints a warning, since
OpenIGTLink has no authentication).

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import sys

from cli.main import CliError

HELP = "run the tracking console (web page, REST/websocket API, 3D view, OpenIGTLink)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", metavar="URL", help="pyserial URL or device path of the Sensor Unit "
                   "(/dev/ttyACM0, socket://host:port, ...); default: the built-in simulator")
    p.add_argument("--rig", metavar="FILE", help="rig file (oitrack.rig/1); default: the database's active "
                   "calibration with --db, else the built-in thesis rig")
    p.add_argument("--db", metavar="FILE|URL", help="calibration store: a SQLite file (created if missing) or "
                   "postgresql://user@host:port/db shared by several consoles")
    p.add_argument("--rig-name", metavar="NAME", help="rig in the database (default: its first rig)")
    p.add_argument("--host", metavar="ADDR", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--http-port", metavar="PORT", type=int, help="HTTP port (default 8000; 0 = any free port)")
    p.add_argument("--viser-port", metavar="PORT", help="3D view port (default 8080; 'off' disables the view)")
    p.add_argument("--filter", metavar="NAME", help="filter at start (default riekf)")
    p.add_argument("--estimate-time-offset", action="store_true", default=None,
                   help="estimate the camera time offset online on top of the rig's cameras[i].time_offset_s "
                        "(riekf, liekf, mekf): /api/status filter.time_offset, the pose messages, the console plot")
    p.add_argument("--scenario", metavar="NAME", help="simulator scenario at start (default freehand)")
    p.add_argument("--seed", metavar="N", type=int, dest="sim_seed", help="simulator seed (default 1)")
    p.add_argument("--recordings-dir", metavar="DIR", help="where recordings are written "
                   "(default ~/.local/share/oitrack/recordings)")
    p.add_argument("--igtl-port", metavar="PORT", help="serve OpenIGTLink on this port (conventionally 18944; "
                   "0 = any free port; default: off)")
    p.add_argument("--igtl-host", metavar="ADDR", help="address of the OpenIGTLink server (default 127.0.0.1: "
                   "OpenIGTLink has no authentication)")
    p.add_argument("--igtl-send-invalid", action="store_const", const=False, dest="igtl_send_valid_only",
                   help="also send transforms that are not valid (marked INVALID in version-2 metadata; "
                   "default: only valid ones, as PLUS's SendValidTransformsOnly)")
    p.add_argument("--igtl-coast-max-sigma-mm", metavar="MM", type=float, help="an IMU-only (coasting) pose stays "
                   "valid while its RMS position uncertainty is at most this (default 2 mm)")

    a = p.add_argument_group("access control")
    a.add_argument("--login-as", metavar="NAME", help="principal of the printed one-time login link "
                   "(default: your user name; created as admin)")
    a.add_argument("--allowed-host", metavar="NAME", action="append", dest="allowed_hosts",
                   help="a Host name the console answers to besides loopback and --host (repeatable)")
    a.add_argument("--certfile", metavar="PEM", help="TLS certificate: serve HTTPS (needed for a non-loopback --host)")
    a.add_argument("--keyfile", metavar="PEM", help="TLS private key")
    a.add_argument("--insecure-http", action="store_true", default=None,
                   help="allow plain HTTP on a non-loopback --host (tokens and cookies travel in clear)")
    a.add_argument("--no-auth", action="store_true", default=None,
                   help="development only: no credential needed (refused on a non-loopback host)")
    a.add_argument("--auth-key-file", metavar="FILE", help="HMAC key of the credentials (default: DB.auth-key)")


_FIELDS = ("device", "rig", "db", "rig_name", "host", "http_port", "viser_port", "filter", "estimate_time_offset",
           "scenario", "sim_seed",
           "recordings_dir", "login_as", "allowed_hosts", "certfile", "keyfile", "insecure_http", "no_auth",
           "auth_key_file", "igtl_port", "igtl_host", "igtl_send_valid_only", "igtl_coast_max_sigma_mm")


def open_igtl_socket(settings):
    """The OpenIGTLink server's socket, bound (``None`` without ``igtl_port``); CliError if busy.
    A non-loopback address prints one warning on stderr: OpenIGTLink has no authentication."""
    from server.igtl.server import is_loopback
    from server.launch import bind_socket

    if settings.igtl_port is None:
        return None
    try:
        sock = bind_socket(settings.igtl_host, settings.igtl_port)
    except OSError as e:
        raise CliError(f"cannot listen for OpenIGTLink on {settings.igtl_host}:{settings.igtl_port}: "
                       f"{e.strerror}") from None
    if not is_loopback(settings.igtl_host):
        print(f"warning: OpenIGTLink has no authentication: anyone who can reach {settings.igtl_host}:"
              f"{sock.getsockname()[1]} receives the poses", file=sys.stderr, flush=True)
    return sock


def run(args: argparse.Namespace) -> int:
    import asyncio

    from pydantic import ValidationError

    from server.app import create_app
    from server.launch import bind_socket, uvicorn_server
    from server.settings import Settings, settings_error_message

    given = {k: getattr(args, k) for k in _FIELDS if getattr(args, k, None) is not None}
    try:
        settings = Settings(**given)
    except ValidationError as e:
        raise CliError(settings_error_message(e)) from None
    log_writer = _setup_logging(settings)

    # bind ourselves: a busy port is one clear line, and port 0 tells us the real port
    try:
        sock = bind_socket(settings.host, settings.http_port)
    except OSError as e:
        raise CliError(f"cannot listen on {settings.host}:{settings.http_port}: {e.strerror}") from None
    try:
        igtl_sock = open_igtl_socket(settings)
    except CliError:
        sock.close()
        raise
    app = create_app(settings, igtl_socket=igtl_sock)
    port = sock.getsockname()[1]
    app.state.auth.port = port
    shown = "127.0.0.1" if settings.host.strip("[]") in ("0.0.0.0", "::") else settings.host  # a usable Host
    host = f"[{shown}]" if ":" in shown else shown
    scheme = "https" if settings.tls else "http"
    server = uvicorn_server(app)
    # The fusion thread must get the GIL soon after a frame arrives, also while the event loop
    # serves many websocket clients or the simulator generates its next block: hand the GIL over
    # every 1 ms instead of 5 ms (CPython's default), which bounds that wait.
    sys.setswitchinterval(0.001)
    runtime = app.state.runtime

    async def announce() -> None:  # after the lifespan started everything
        while not server.started:
            await asyncio.sleep(0.05)
        pty = (runtime.source_status() or {}).get("url") or "opens after the kernels are loaded"
        src = settings.device or f"built-in simulator (scenario {runtime.scenario}, pty {pty})"
        base = f"{scheme}://{host}:{port}"
        print(f"oitrack console on {src}, filter {runtime.filter_name}, rig {runtime.rig.name} ({runtime.rig_origin})")
        print(f"  console   {base}/")
        print(f"  wizards   {base}/wizards")
        print(f"  API docs  {base}/docs")
        if runtime.view3d_port:
            print(f"  3D view   {base}/view3d/  (viser itself on 127.0.0.1:{runtime.view3d_port}, no controls)")
        auth = app.state.auth
        if not auth.enabled:
            print("WARNING: --no-auth: anyone who can reach this port (any local process) controls the tracker")
        else:
            code = await asyncio.to_thread(auth.create_login_code)
            print(f"  sign in   {base}/login#code={code}")
            print(f"            (one-time link for {auth.login_principal()}, valid 15 min; API clients: "
                  "oitrack token create --db DB ...)")
            if not auth.persistent:
                print("  no --db: tokens, sessions and the audit log last only for this run")
        if settings.insecure_http:
            print(f"WARNING: --insecure-http on {settings.host}: credentials travel in clear text")
        if settings.host.strip("[]") in ("0.0.0.0", "::") or settings.allowed_hosts:
            print(f"  answers to the Host names {', '.join(settings.trusted_hosts())} (more: --allowed-host NAME)")
        if runtime.igtl is not None:
            ih = f"[{settings.igtl_host}]" if ":" in settings.igtl_host else settings.igtl_host
            shost = settings.igtl_host if settings.igtl_host not in ("0.0.0.0", "::") else "this machine's address"
            print(f"  OpenIGTLink {ih}:{runtime.igtl.port} (3D Slicer: OpenIGTLinkIF, type client, "
                  f"host {shost}, port {runtime.igtl.port})")
        print("Ctrl-C to stop.", flush=True)

    async def main() -> None:
        task = asyncio.create_task(announce())
        try:
            await server.serve(sockets=[sock])
        finally:
            task.cancel()

    try:
        # uvicorn's loop (uvloop when installed), as uvicorn.run would pick
        with asyncio.Runner(loop_factory=server.config.get_loop_factory()) as runner:
            runner.run(main())
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
        if igtl_sock is not None:
            igtl_sock.close()
        from server.log_queue import stop_log_queue

        stop_log_queue(log_writer)
    if not server.started:
        raise CliError("the console did not start (see the messages above)")
    print("oitrack console stopped.")
    return 0


def _setup_logging(settings):
    """The access log (``oitrack.access``, one line per request) and audit warnings on stderr, written
    by a thread from a bounded queue (:mod:`server.log_queue`: an unread stderr never blocks the
    console). Returns the queue's writer thread (stop it to flush)."""
    import logging

    from server.log_queue import start_log_queue

    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
    return start_log_queue(h, {"oitrack.access": logging.INFO if settings.access_log else logging.WARNING,
                               "oitrack.audit": logging.WARNING, "oitrack.auth": logging.WARNING})[1]
