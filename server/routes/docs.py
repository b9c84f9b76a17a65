"""The API documentation behind the viewer role: ``/openapi.json`` and the Swagger UI at ``/docs``
(FastAPI's own open routes are switched off in :func:`server.app.create_app`)."""
from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse

from server.auth import RequirePage, RequireViewer

router = APIRouter(include_in_schema=False, tags=["docs"])


@router.get("/openapi.json")
def openapi(request: Request, _: RequireViewer) -> JSONResponse:
    return JSONResponse(request.app.openapi())


@router.get("/docs")
def docs(request: Request, _: RequirePage) -> HTMLResponse:
    return get_swagger_ui_html(openapi_url="/openapi.json", title=f"{request.app.title} - API")
