"""Settings of the console service (``oitrack serve``), read from arguments or ``OITRACK_*`` env vars.

Built per run by the caller (the CLI, a test) and handed to
:func:`server.app.create_app`; nothing is built at import time.

- ``device``: a pyserial URL (``/dev/ttyACM0``, ``socket://host:port``,
  ``rfc2217://...``, ``loop://``); ``None`` starts the built-in simulator on a
  pseudo-terminal and reads it through the same serial path.
- ``rig``: a rig file (``oitrack.rig/1``); with ``db`` and no ``rig`` the rig is
  the storage's active calibration for ``rig_name`` (watched for new versions);
  with neither, the built-in thesis rig.
- ``viser_port``: port of the 3D view; ``None`` (env ``OITRACK_VISER_PORT=``
  empty or ``off``) disables it.
"""
from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

# Filter names the tracker implements (``fusion.tracker.Tracker.FILTERS``); kept here so that
# settings validate without importing the filters. A test checks the two agree.
FILTER_NAMES: tuple[str, ...] = ("riekf", "liekf", "mekf", "riekf-indirect", "optical")


def default_recordings_dir() -> Path:
    """``$XDG_DATA_HOME/oitrack/recordings`` (``~/.local/share/...`` by default)."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "oitrack" / "recordings"


class Settings(BaseSettings):
    """Validated settings of one console run (env prefix ``OITRACK_``)."""

    model_config = SettingsConfigDict(env_prefix="OITRACK_", extra="forbid", validate_default=True)

    device: str | None = Field(None, description="pyserial URL of the Sensor Unit; none = built-in simulator")
    baudrate: int = Field(921600, gt=0, le=20_000_000, description="serial baud rate (ignored by a pty)")
    rig: Path | None = Field(None, description="rig file (oitrack.rig/1)")
    db: Path | None = Field(None, description="SQLite calibration store")
    rig_name: str | None = Field(None, min_length=1, max_length=200,
                                 description="rig whose active calibration is used (with --db); default: the store's only/first rig")
    host: str = Field("127.0.0.1", min_length=1, description="address the HTTP and 3D-view servers bind to")
    http_port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 = any free port)")
    viser_port: int | None = Field(8080, ge=0, le=65535, description="3D view port; none disables the view")
    filter: str = Field("riekf", description="filter at start")
    scenario: str = Field("freehand", min_length=1, description="simulator scenario at start")
    sim_seed: int = Field(1, ge=0, description="simulator seed")
    history_s: float = Field(60.0, gt=0, le=3600, description="seconds of pose history kept in memory")
    ws_queue_len: int = Field(500, ge=1, le=100_000, description="messages buffered per websocket client before it loses some")
    recordings_dir: Path = Field(default_factory=default_recordings_dir, description="where recordings are written")
    storage_poll_s: float = Field(1.0, gt=0, le=60, description="how often the active calibration is checked")
    view_rate_hz: float = Field(30.0, gt=0, le=120, description="3D view update rate")
    source_queue_len: int = Field(4096, ge=16, le=1_000_000, description="decoded frames buffered between acquisition and fusion")
    # input hardening (server.hardening, server.launch)
    max_body_bytes: int = Field(1 << 20, ge=1024, le=1 << 30, description="largest request body (413 beyond)")
    max_connections: int = Field(512, ge=8, le=100_000, description="open HTTP connections and tasks in all "
                                                                   "(503 beyond; uvicorn limit_concurrency)")
    max_requests_per_client: int = Field(32, ge=1, le=10_000, description="concurrent HTTP requests per client "
                                                                         "address (429 beyond)")
    max_websockets: int = Field(200, ge=1, le=10_000, description="open websockets in all (503 beyond)")
    max_websockets_per_client: int = Field(64, ge=1, le=10_000, description="open websockets per client address "
                                                                           "(429 beyond)")
    ws_max_message_bytes: int = Field(64 * 1024, ge=1024, le=16 << 20, description="largest websocket message a "
                                                                                  "client may send")

    @field_validator("viser_port", mode="before")
    @classmethod
    def _off(cls, v):
        if isinstance(v, str) and v.strip().lower() in ("", "off", "none", "no", "false"):
            return None
        return v

    @field_validator("device", "rig_name", mode="before")
    @classmethod
    def _blank_is_none(cls, v):
        if isinstance(v, str) and not v.strip():
            return None
        return v

    @field_validator("filter")
    @classmethod
    def _filter_known(cls, v: str) -> str:
        if v not in FILTER_NAMES:
            raise ValueError(f"unknown filter {v!r}; choose one of {', '.join(FILTER_NAMES)}")
        return v

    @field_validator("rig")
    @classmethod
    def _rig_exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"rig file not found: {v}")
        return v

    @field_validator("db")
    @classmethod
    def _db_parent(cls, v: Path | None) -> Path | None:
        if v is not None and not v.parent.is_dir():
            raise ValueError(f"folder of the database does not exist: {v.parent}")
        if v is not None and v.is_dir():
            raise ValueError(f"database path is a folder: {v}")
        return v

    @model_validator(mode="after")
    def _ports_differ(self) -> "Settings":
        if self.viser_port is not None and self.viser_port != 0 and self.viser_port == self.http_port:
            raise ValueError(f"http_port and viser_port must differ (both {self.http_port})")
        return self

    @property
    def simulated(self) -> bool:
        return self.device is None


def settings_error_message(exc: Exception) -> str:
    """One line for a pydantic ValidationError (``field: message; ...``), for the CLI."""
    errors = getattr(exc, "errors", None)
    if not callable(errors):
        return str(exc)
    parts = []
    for e in errors():
        loc = ".".join(str(x) for x in e.get("loc", ())) or "settings"
        msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}")
    return "; ".join(parts)
