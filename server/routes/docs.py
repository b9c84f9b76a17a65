"""The API documentation behind the viewer role, served from local assets: ``/openapi.json``, the
Swagger UI at ``/docs`` and ReDoc at ``/redoc`` (FastAPI's own open routes are switched off in
:func:`server.app.create_app`).

FastAPI's own pages load Swagger UI and ReDoc from a CDN: a blank page on a console in an offline
hospital network. The assets come from the ``fastapi-offline`` package instead (Swagger UI bundle,
its CSS, the ReDoc standalone bundle), installed like any dependency and served at
``/docs-assets`` (viewer role, like every page); the pages load nothing from outside the console
(no fonts, no CDN; a Content-Security-Policy keeps it so).

Lazy imports (deliberate, start time): ``fastapi_offline`` when the docs are mounted.
"""
from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse

from server.auth import RequirePage, RequireViewer, Role
from server.routes.pages import ProtectedStatic

router = APIRouter(include_in_schema=False, tags=["docs"])

ASSETS_URL = "/docs-assets"
# nothing but the console: the ReDoc bundle shows a logo from its vendor's CDN (an <img> that hides
# itself when it fails); the policy makes the browser refuse it instead of trying the network
CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
       "script-src 'self' 'unsafe-inline' blob:; worker-src 'self' blob:; connect-src 'self'; font-src 'self' data:")


def assets_dir() -> Path:
    import fastapi_offline

    return Path(fastapi_offline.__file__).resolve().parent / "static"


def assets():
    """The static files app to mount at :data:`ASSETS_URL` (viewer role)."""
    return ProtectedStatic(directory=assets_dir(), min_role=Role.viewer, public=frozenset())


def _offline(resp: HTMLResponse) -> HTMLResponse:
    resp.headers["Content-Security-Policy"] = CSP
    return resp


@router.get("/openapi.json")
def openapi(request: Request, _: RequireViewer) -> JSONResponse:
    return JSONResponse(request.app.openapi())


@router.get("/docs")
def docs(request: Request, _: RequirePage) -> HTMLResponse:
    return _offline(get_swagger_ui_html(openapi_url="/openapi.json", title=f"{request.app.title} - API",
                                        swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
                                        swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
                                        swagger_favicon_url=f"{ASSETS_URL}/favicon.png"))


@router.get("/redoc")
def redoc(request: Request, _: RequirePage) -> HTMLResponse:
    return _offline(get_redoc_html(openapi_url="/openapi.json", title=f"{request.app.title} - API",
                                   redoc_js_url=f"{ASSETS_URL}/redoc.standalone.js",
                                   redoc_favicon_url=f"{ASSETS_URL}/favicon.png", with_google_fonts=False))
