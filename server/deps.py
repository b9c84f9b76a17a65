"""``Annotated`` dependency aliases shared by the routers (HTTP and websocket)."""
from __future__ import annotations

from typing import Annotated

from fastapi import Depends
from starlette.requests import HTTPConnection

from server.runtime import Runtime
from server.schemas import ErrorPublic
from server.settings import Settings


def get_runtime(conn: HTTPConnection) -> Runtime:
    return conn.app.state.runtime


def get_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]

# error responses for OpenAPI, by status code
def errors(*codes: int) -> dict:
    text = {404: "not found", 409: "not possible in the current state", 422: "invalid input",
            503: "not available yet (no estimate, device stopped, or runtime not running)"}
    return {c: {"model": ErrorPublic, "description": text.get(c, "error")} for c in codes if c != 422}
