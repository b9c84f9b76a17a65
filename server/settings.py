"""Settings of the console service (``oitrack serve``), read from arguments or ``OITRACK_*`` env vars.

Built per run by the caller (the CLI, a test) and handed to
:func:`server.app.create_app`; nothing is built at import time.

- ``device``: a pyserial URL (``/dev/ttyACM0``, ``socket://host:port``,
  ``rfc2217://...``, ``loop://``); ``None`` starts the built-in simulator on a
  pseudo-terminal and reads it through the same serial path.
- ``rig``: a rig file (``oitrack.rig/1``); with ``db`` and no ``rig`` the rig is
  the storage's active calibration for ``rig_name`` (watched for new versions);
  with neither, the built-in thesis rig.
- ``db``: the calibration store: a SQLite file path (created if missing; its folder
  must exist) or a ``postgresql://user[:password]@host[:port]/dbname`` URL shared by
  several consoles (:mod:`storage.engine`); checked here without connecting.
  ``db_display`` is the form to show (password hidden).
- ``viser_port``: port of the 3D view's own server, always bound to loopback (the browser
  reaches it through the console at ``/view3d/``, behind the same credential); ``0`` any free
  port; ``None`` (env ``OITRACK_VISER_PORT=`` empty or ``off``) disables it.
- Access control (:mod:`server.auth`): every route needs a credential unless ``no_auth``
  (development only, loopback only). ``host`` other than loopback needs TLS (``certfile``,
  ``keyfile``) or ``insecure_http``. ``allowed_hosts`` are the Host names answered besides the
  loopback names and ``host``.
- ``igtl_port``: the OpenIGTLink server (:mod:`server.igtl.server`), off by default;
  ``igtl_host`` is loopback unless set (it is separate from ``host``: OpenIGTLink has no
  authentication, the HTTP API has).
"""
from __future__ import annotations

import ipaddress
import os
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from fusion.filters import FILTERS as FILTER_NAMES  # defined once; importing it loads no filter
from storage.engine import check_location
from storage.engine import display_location
from storage.errors import StoreError


LOOPBACK_NAMES: tuple[str, ...] = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (``127.0.0.0/8``, ``::1``); not a wildcard address."""
    h = host.strip().strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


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
    db: str | None = Field(None, description="calibration store: SQLite file path or postgresql:// URL")
    rig_name: str | None = Field(None, min_length=1, max_length=200,
                                 description="rig whose active calibration is used (with --db); default: the store's only/first rig")
    host: str = Field("127.0.0.1", min_length=1, description="address the HTTP and 3D-view servers bind to")
    http_port: int = Field(8000, ge=0, le=65535, description="HTTP port (0 = any free port)")
    viser_port: int | None = Field(8080, ge=0, le=65535, description="3D view port; none disables the view")
    filter: str = Field("riekf", description="filter at start")
    estimate_time_offset: bool = Field(False, description="estimate the camera time offset online on top of the "
                                       "rig's (riekf, liekf, mekf): status, pose messages and the console's plot")
    scenario: str = Field("freehand", min_length=1, description="simulator scenario at start")
    sim_seed: int = Field(1, ge=0, description="simulator seed")
    history_s: float = Field(60.0, gt=0, le=3600, description="seconds of pose history kept in memory")
    ws_max_batch: int = Field(50, ge=1, le=1000, description="items one websocket message may carry when a client "
                                                            "fell behind (1: one message per item, never batched)")
    ws_direct: bool = Field(True, description="write each message's websocket frame, built once, straight to every "
                                              "client that is not behind (server.ws_direct)")
    ws_queue_len: int = Field(500, ge=1, le=100_000, description="messages buffered per websocket client before it loses some")
    recordings_dir: Path = Field(default_factory=default_recordings_dir, description="where recordings are written")
    storage_poll_s: float = Field(1.0, gt=0, le=60, description="how often the active calibration is checked")
    view_rate_hz: float = Field(30.0, gt=0, le=120, description="3D view update rate")
    source_queue_len: int = Field(4096, ge=16, le=1_000_000, description="decoded frames buffered between acquisition and fusion")
    warm_up: bool = Field(True, description="load (on a first run: compile) every filter kernel before the device "
                                            "is opened, so that tracking never stalls on a compilation")
    # recordings: bounded (a recording stops itself at a limit), a free-space check, retention
    recording_max_bytes: int = Field(4 << 30, ge=16 * 1024, le=1 << 42, description="a recording stops itself at "
                                     "this many bytes")
    recording_max_s: float = Field(4 * 3600.0, ge=1.0, le=7 * 86400.0, description="a recording stops itself after "
                                   "this many seconds")
    recordings_min_free_bytes: int = Field(512 << 20, ge=0, le=1 << 50, description="free disk space a recording "
                                           "needs to start, and keeps (it stops below half of it)")
    recordings_keep_days: float = Field(0.0, ge=0.0, le=36500.0, description="retention: recordings older than this "
                                        "are deleted (0: kept)")
    recordings_max_total_bytes: int = Field(0, ge=0, le=1 << 50, description="retention: the oldest recordings are "
                                            "deleted while all of them take more (0: no limit)")
    # wizard sessions (server.wizards.session): bounded in memory and in time
    wizard_max_data_s: float = Field(1200.0, ge=10.0, le=36000.0, description="device-time seconds of data a "
                                     "wizard session holds at most (it stops collecting, compute or cancel)")
    wizard_max_items: int = Field(600_000, ge=1000, le=50_000_000, description="frames a wizard session holds at "
                                  "most (the same bound for a device with higher rates)")
    wizard_idle_s: float = Field(900.0, ge=1.0, le=86400.0, description="a session nobody looked at (REST or "
                                 "websocket) for this long is cancelled")
    wizard_max_age_s: float = Field(7200.0, ge=1.0, le=7 * 86400.0, description="a session open this long is "
                                    "cancelled")
    no_auth: bool = Field(False, description="development only: no credential needed (refused on a non-loopback host)")
    allowed_hosts: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Host names answered besides loopback and --host (env: comma-separated)")
    certfile: Path | None = Field(None, description="TLS certificate (PEM) for HTTPS")
    keyfile: Path | None = Field(None, description="TLS private key (PEM) for HTTPS")
    insecure_http: bool = Field(False, description="allow plain HTTP on a non-loopback host (credentials travel in clear)")
    login_as: str | None = Field(None, min_length=1, max_length=100,
                                 description="principal of the printed login link (default: the OS user, admin)")
    session_hours: float = Field(12.0, gt=0, le=24 * 30, description="lifetime of a browser session")
    auth_key_file: Path | None = Field(None, description="HMAC key of the credentials (default: <db>.auth-key)")
    access_log: bool = Field(True, description="one line per request on the console's log (principal, status)")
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
    igtl_port: int | None = Field(None, ge=0, le=65535, description="OpenIGTLink server port (conventionally 18944; "
                                  "0 = any free port); none = no OpenIGTLink server")
    igtl_host: str = Field("127.0.0.1", min_length=1, description="address the OpenIGTLink server binds to "
                           "(loopback by default: OpenIGTLink has no authentication)")
    igtl_queue_len: int = Field(250, ge=1, le=100_000, description="estimates buffered per OpenIGTLink client before "
                                "it loses the oldest")
    igtl_send_valid_only: bool = Field(True, description="send only valid transforms (PLUS's SendValidTransformsOnly); "
                                       "false: invalid ones too, marked INVALID in version-2 metadata")
    igtl_coast_max_sigma_mm: float = Field(2.0, ge=0, le=1000, description="a coasting (IMU-only) pose stays valid "
                                           "while its RMS position uncertainty is at most this (mm)")

    @field_validator("viser_port", "igtl_port", mode="before")
    @classmethod
    def _off(cls, v):
        if isinstance(v, str) and v.strip().lower() in ("", "off", "none", "no", "false"):
            return None
        return v

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _hosts_list(cls, v):
        if isinstance(v, str):
            v = [x for x in v.replace(",", " ").split() if x]
        return v

    @field_validator("allowed_hosts")
    @classmethod
    def _hosts_valid(cls, v: list[str]) -> list[str]:
        out = []
        for h in v:
            h = h.strip().lower()
            if not h or any(c in h for c in "/@?#* "):
                raise ValueError(f"not a host name: {h!r} (give names like console.lab or 10.0.0.5, no port)")
            out.append(h.strip("[]"))
        return out

    @field_validator("certfile", "keyfile")
    @classmethod
    def _tls_file(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"file not found: {v}")
        return v

    @field_validator("device", "rig_name", "login_as", mode="before")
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

    @field_validator("db", mode="before")
    @classmethod
    def _db_location(cls, v):
        if v is None:
            return None
        if isinstance(v, os.PathLike):
            v = os.fspath(v)
        if not isinstance(v, str):
            raise ValueError("give a SQLite file path or a postgresql:// URL")
        v = v.strip()
        if not v:
            return None

        try:
            check_location(v)  # a path: its folder exists; a URL: a supported database (no connection)
        except StoreError as e:
            raise ValueError(str(e)) from None
        return v

    @model_validator(mode="after")
    def _ports_differ(self) -> "Settings":
        if self.viser_port is not None and self.viser_port != 0 and self.viser_port == self.http_port:
            raise ValueError(f"http_port and viser_port must differ (both {self.http_port})")
        if self.igtl_port:
            for other, name in ((self.http_port, "http_port"), (self.viser_port, "viser_port")):
                if other == self.igtl_port:
                    raise ValueError(f"igtl_port and {name} must differ (both {other})")
        return self

    @model_validator(mode="after")
    def _exposure(self) -> "Settings":
        if (self.certfile is None) != (self.keyfile is None):
            raise ValueError("TLS needs both --certfile and --keyfile")
        if not is_loopback(self.host):
            if self.no_auth:
                raise ValueError(f"--no-auth is refused on a non-loopback host ({self.host}): anyone on the "
                                 "network could control the tracker")
            if self.certfile is None and not self.insecure_http:
                raise ValueError(f"--host {self.host} is reachable from the network: give --certfile and --keyfile "
                                 "(HTTPS), or --insecure-http to accept credentials in clear text")
        return self

    @property
    def simulated(self) -> bool:
        return self.device is None

    @property
    def db_display(self) -> str | None:
        """``db`` as it may be shown (a URL's password hidden)."""
        if self.db is None:
            return None

        return display_location(self.db)

    @property
    def tls(self) -> bool:
        return self.certfile is not None

    def trusted_hosts(self) -> tuple[str, ...]:
        """Host names (no port) the console answers to: loopback names, ``host`` (unless a wildcard
        address) and ``allowed_hosts``. Anything else is refused (DNS rebinding)."""
        names = list(LOOPBACK_NAMES)
        h = self.host.strip("[]").lower()
        if h not in ("0.0.0.0", "::"):
            names.append(h)
        names += self.allowed_hosts
        return tuple(dict.fromkeys(names))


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
