"""The web pages: the console at ``/``, the wizards placeholder at ``/wizards``, assets at ``/web``."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

router = APIRouter(include_in_schema=False)

WEB_DIR = Path(str(resources.files("web")))


@router.get("/")
def index() -> FileResponse:
    return FileResponse(WEB_DIR / "index.html", media_type="text/html")


@router.get("/wizards")
def wizards() -> FileResponse:
    return FileResponse(WEB_DIR / "wizards.html", media_type="text/html")
