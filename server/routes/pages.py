"""The web pages: the console at ``/``, the wizards at ``/wizards``, assets at ``/web``.

The pages need the viewer role (without a credential a browser is sent to ``/login``); the
assets too, except the few the sign-in screen itself needs (:data:`PUBLIC_ASSETS`)."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from starlette.requests import HTTPConnection

from server.auth import AuthError, RequirePage, Role, RoleRequirement
from starlette.responses import JSONResponse
import anyio

router = APIRouter(include_in_schema=False, tags=["pages"])

WEB_DIR = Path(str(resources.files("web")))
PUBLIC_ASSETS = frozenset({"style.css", "login.js"})


@router.get("/")
def index(_: RequirePage) -> FileResponse:
    return FileResponse(WEB_DIR / "index.html", media_type="text/html")


@router.get("/wizards")
def wizards(_: RequirePage) -> FileResponse:
    return FileResponse(WEB_DIR / "wizards.html", media_type="text/html")


class ProtectedStatic(StaticFiles):
    """``StaticFiles`` that needs ``min_role`` except for ``public`` files (the sign-in screen's)."""

    def __init__(self, *, directory: Path, min_role: Role, public: frozenset[str]):
        super().__init__(directory=directory)
        self.min_role = min_role
        self.public = public
        self._requirement = RoleRequirement(min_role)

    async def __call__(self, scope, receive, send):
        rel = self.get_path(scope)
        if scope["type"] == "http" and rel not in self.public:
            conn = HTTPConnection(scope, receive)
            try:
                await anyio.to_thread.run_sync(self._requirement, conn)
            except AuthError as e:
                await JSONResponse({"detail": e.detail}, status_code=e.status_code, headers=e.headers)(
                    scope, receive, send)
                return
        await super().__call__(scope, receive, send)


def web_assets() -> ProtectedStatic:
    return ProtectedStatic(directory=WEB_DIR, min_role=Role.viewer, public=PUBLIC_ASSETS)
