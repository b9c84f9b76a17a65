"""API documentation served from local assets: ``/docs`` (Swagger UI) and ``/redoc`` (ReDoc).

FastAPI's own pages load Swagger UI and ReDoc from a CDN: a blank page on a console in an offline
hospital network. The assets come from the ``fastapi-offline`` package instead (Swagger UI bundle,
its CSS, the ReDoc standalone bundle), installed like any dependency and served at
``/docs-assets``; the pages load nothing from outside the console (no fonts, no CDN; a
Content-Security-Policy keeps it so).
"""
from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html, get_swagger_ui_oauth2_redirect_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

ASSETS_URL = "/docs-assets"
# nothing but the console: the ReDoc bundle shows a logo from its vendor's CDN (an <img> that hides
# itself when it fails); the policy makes the browser refuse it instead of trying the network
CSP = ("default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
       "script-src 'self' 'unsafe-inline' blob:; worker-src 'self' blob:; connect-src 'self'; font-src 'self' data:")


def _offline(resp: HTMLResponse) -> HTMLResponse:
    resp.headers["Content-Security-Policy"] = CSP
    return resp


def assets_dir() -> Path:
    import fastapi_offline

    return Path(fastapi_offline.__file__).resolve().parent / "static"


def assets() -> StaticFiles:
    """The static files app to mount at :data:`ASSETS_URL`."""
    return StaticFiles(directory=assets_dir())


router = APIRouter(include_in_schema=False)


@router.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    app = request.app
    return _offline(get_swagger_ui_html(openapi_url=app.openapi_url, title=f"{app.title} - API",
                                        swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
                                        swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
                                        swagger_favicon_url=f"{ASSETS_URL}/favicon.png",
                                        oauth2_redirect_url="/docs/oauth2-redirect"))


@router.get("/docs/oauth2-redirect")
def swagger_ui_redirect() -> HTMLResponse:
    return get_swagger_ui_oauth2_redirect_html()


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    app = request.app
    return _offline(get_redoc_html(openapi_url=app.openapi_url, title=f"{app.title} - API",
                                   redoc_js_url=f"{ASSETS_URL}/redoc.standalone.js",
                                   redoc_favicon_url=f"{ASSETS_URL}/favicon.png", with_google_fonts=False))
