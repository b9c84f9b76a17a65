"""App factory of the console service: ``create_app(settings) -> FastAPI``.

Nothing is built at import time. :func:`create_app` builds the
:class:`server.runtime.Runtime` (loads the rig, so a bad rig fails before the
server listens); the FastAPI lifespan starts it (acquisition, fusion, the 3D
view) when the server starts and stops it, joining every thread and closing
every port, when the server shuts down.

Errors: request validation is FastAPI's 422 (``detail`` is a list of
``{loc, msg, type}``, with ``input`` only when it is short; :mod:`server.hardening`);
NaN, Infinity and out-of-range numbers are refused when the JSON is parsed (422),
a body over ``max_body_bytes`` is a 413, too many connections a 429 / 503; a control request that cannot be done now is a 404 / 409
/ 503 with ``{"detail": "one sentence"}`` (a 422 from the runtime, like an
unknown filter name, has FastAPI's list form); a calibration database that cannot be
reached is a 503 with ``Retry-After``.

Lazy imports (deliberate, start time): the optional services (OpenIGTLink, the 3D view) and the
routes are imported when the app is built.
"""
from __future__ import annotations

from contextlib import asynccontextmanager
import asyncio

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, RedirectResponse
from starlette.websockets import WebSocket

from fastapi.exceptions import RequestValidationError

from server.auth import AuthError, AuthService
from server.components import Components
from server.hardening import InputLimits, Limits, validation_error_handler
from server.errors import ControlError
from server.guard import Guard
from server.runtime import Runtime
from server.settings import Settings
from storage.errors import UnavailableError

API_DESCRIPTION = """
Optical-inertial tracking console (direct right-invariant EKF, Claasen 2012).

Units are SI (m, rad, s); `t_s` is device time (the Sensor Unit's unwrapped clock);
quaternions are Hamilton, scalar first (`wxyz`); `q_BC` maps body vectors to the
reference camera frame C. Live data: `WS /ws/pose` (every estimate, 250 Hz, or
`?rate_hz=`) and `WS /ws/frames` (decoded frames).
"""


def create_app(settings: Settings | None = None, *, components: Components | None = None,
               igtl_socket=None) -> FastAPI:
    """The console app for ``settings`` (default: from ``OITRACK_*`` env vars).

    ``igtl_socket``: a socket already bound for the OpenIGTLink server (the CLI binds it to
    report a busy port in one line); otherwise the server binds ``igtl_host:igtl_port``."""
    settings = settings if settings is not None else Settings()
    runtime = Runtime(settings, components)
    auth = AuthService(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        loop = asyncio.get_running_loop()
        runtime.pose_channel.attach(loop)
        runtime.frame_channel.attach(loop)
        view = None
        igtl = None
        runtime.start()
        try:
            if settings.igtl_port is not None:
                from server.igtl.server import IgtlOptions, IgtlServer

                opts = IgtlOptions(host=settings.igtl_host, port=settings.igtl_port, queue_len=settings.igtl_queue_len,
                                   send_valid_only=settings.igtl_send_valid_only,
                                   coast_max_sigma_m=settings.igtl_coast_max_sigma_mm * 1e-3)
                igtl = IgtlServer(runtime, opts, sock=igtl_socket).start()
                runtime.add_estimate_sink(igtl.channel)
                runtime.igtl = igtl
                app.state.igtl = igtl
            if settings.viser_port is not None:
                from server.view3d import View3D

                # loopback only: browsers reach it through /view3d/ (server.routes.view3d), behind the credential
                view = View3D(runtime, host="127.0.0.1", port=settings.viser_port,
                              rate_hz=settings.view_rate_hz)
                view.start()
                app.state.view3d = view
                runtime.view3d_port = view.port
            yield
        finally:
            if igtl is not None:
                runtime.remove_estimate_sink(igtl.channel)
                igtl.stop()
                runtime.igtl = None
                app.state.igtl = None
            if view is not None:
                view.stop()
                app.state.view3d = None
                runtime.view3d_port = None
            runtime.stop()
            runtime.pose_channel.detach()
            runtime.frame_channel.detach()
            auth.close()

    # the documentation routes are ours (behind the viewer role, from local assets: server.routes.docs),
    # not FastAPI's open ones that need a CDN
    app = FastAPI(title="oitrack console", version="1", description=API_DESCRIPTION, lifespan=lifespan,
                  docs_url=None, redoc_url=None, openapi_url=None)
    app.state.settings = settings
    app.state.runtime = runtime
    app.state.auth = auth
    app.state.view3d = None
    app.state.igtl = None

    @app.exception_handler(AuthError)
    async def _auth_error(conn, exc: AuthError):
        if isinstance(conn, WebSocket):
            try:
                await conn.send_denial_response(JSONResponse({"detail": exc.detail}, status_code=exc.status_code,
                                                             headers=exc.headers))
            except RuntimeError:  # server without the denial-response extension
                await conn.close(code=1008, reason=exc.detail[:120])
            return None
        if exc.redirect is not None and conn.method in ("GET", "HEAD"):
            return RedirectResponse(exc.redirect, status_code=303)
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=exc.headers)

    # input hardening (server.hardening): body size, strict JSON, connection caps; 422 without echoes
    limits = Limits(max_body_bytes=settings.max_body_bytes, max_requests_per_client=settings.max_requests_per_client,
                    max_websockets=settings.max_websockets,
                    max_websockets_per_client=settings.max_websockets_per_client)
    app.state.input_limits = limits
    app.add_middleware(InputLimits, limits=limits)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    # outermost (added last): Host and Origin first, and every refusal below it audited and logged
    app.add_middleware(Guard, settings=settings, auth=auth)

    @app.exception_handler(ControlError)
    async def _control_error(request: Request, exc: ControlError) -> JSONResponse:
        message = exc.message if len(exc.message) <= 1000 else exc.message[:1000] + "..."
        if exc.status_code == 422:
            detail = [{"loc": list(exc.loc) or ["body"], "msg": message, "type": "value_error"}]
            return JSONResponse({"detail": detail}, status_code=422)
        return JSONResponse({"detail": message}, status_code=exc.status_code)

    @app.exception_handler(UnavailableError)
    async def _database_unavailable(request: Request, exc: UnavailableError) -> JSONResponse:
        # the calibration database is away (the console keeps tracking): retry later
        return JSONResponse({"detail": str(exc)}, status_code=503, headers={"Retry-After": "2"})

    from server.routes import auth as auth_routes
    from server.routes import bodies, calibrations, control, docs, pages, pose, recordings, status, view3d, ws
    from server.routes import wizards

    for r in (pose.router, bodies.router, status.router, control.router, recordings.router, calibrations.router, ws.router,
              pages.router, auth_routes.router, docs.router, view3d.router):
        app.include_router(r)
    app.include_router(wizards.router)  # the calibration wizards (their own lifespan: sessions)
    app.mount("/web", pages.web_assets(), name="web")
    app.mount(docs.ASSETS_URL, docs.assets(), name="docs-assets")
    return app
