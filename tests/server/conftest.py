"""Fixtures for the console service tests: the real app under uvicorn on a free localhost port,
the built-in simulator on a pty, recordings and the SQLite store in ``tmp_path``."""
from __future__ import annotations

import json
import threading
import time
from collections import deque
from pathlib import Path

import httpx
import os

import pytest


def wait_for(pred, timeout: float = 15.0, interval: float = 0.02, what: str = "condition"):
    """Poll ``pred()`` until it returns a truthy value (returned); fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    last_exc = None
    while time.monotonic() < deadline:
        try:
            v = pred()
            if v:
                return v
        except Exception as e:  # noqa: BLE001 - retried until the deadline
            last_exc = e
        time.sleep(interval)
    raise AssertionError(f"timed out waiting for {what}" + (f" (last error: {last_exc!r})" if last_exc else ""))


class WsClient:
    """A websocket client of the console (``websockets``' sync client) that hands out one JSON object at a
    time: a message is one object, or an array of objects (oldest first) when the client fell behind."""

    def __init__(self, ws):
        self.ws = ws
        self._buf: deque = deque()

    def recv_obj(self, timeout: float = 10.0):
        """The next JSON object (from a single message or a batch)."""
        while not self._buf:
            m = json.loads(self.ws.recv(timeout=timeout))
            self._buf.extend(m if isinstance(m, list) else [m])
        return self._buf.popleft()

    def objects(self, n: int, type: str | None = None, timeout: float = 10.0) -> list:
        """The next ``n`` objects (of ``type`` only, when given; others are skipped)."""
        out = []
        while len(out) < n:
            m = self.recv_obj(timeout)
            if type is None or m.get("type") == type:
                out.append(m)
        return out

    def send(self, data) -> None:
        self.ws.send(data if isinstance(data, (str, bytes)) else json.dumps(data))

    @property
    def socket(self):
        return self.ws.socket

    def close(self) -> None:
        self.ws.close()

    def close_socket(self) -> None:
        self.ws.close_socket()

    def __enter__(self) -> "WsClient":
        return self

    def __exit__(self, *exc) -> None:
        self.ws.close()


def components():
    from server.components import default_components

    return default_components()


class LiveServer:
    """``create_app(settings)`` served by uvicorn in a thread, on a socket bound to port 0.

    It carries an admin credential by default: ``http`` sends ``Authorization: Bearer`` with the
    admin token ``token`` (made in the console's own auth store before it starts), and
    ``ws_url`` holds it as the URL's password (websocket clients send it as ``Basic``). ``url``
    has none (browsers sign in: :meth:`login_link`). ``client(role)`` / ``token_for(role)`` give
    other roles, ``client(None)`` no credential."""

    def __init__(self, settings, comps=None):
        from server.app import create_app
        from server.launch import bind_socket, uvicorn_server

        self.app = create_app(settings, components=comps if comps is not None else components())
        self.runtime = self.app.state.runtime
        self.auth = self.app.state.auth
        self.sock = bind_socket("127.0.0.1", 0)
        self.port = self.sock.getsockname()[1]
        self.auth.port = self.port
        self.server = uvicorn_server(self.app)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]},
                                       name="test-uvicorn", daemon=True)
        self._tokens: dict[str, str] = {}
        self._clients: list[httpx.Client] = []
        self.token = self.token_for("admin")
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://test:{self.token}@127.0.0.1:{self.port}"
        self.ws_url_anon = f"ws://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=10.0, headers={"Authorization": f"Bearer {self.token}"})

    def token_for(self, role: str) -> str:
        """An API token of principal ``test-<role>`` with ``role`` (one per role and server)."""
        if role not in self._tokens:
            self._tokens[role] = self.auth.store.create_token(f"test-{role}", role, label="tests", by="tests")[0]
        return self._tokens[role]

    def client(self, role: str | None, **headers) -> httpx.Client:
        """An httpx client with the token of ``role`` (None: no credential) and extra ``headers``."""
        h = dict(headers)
        if role is not None:
            h["Authorization"] = f"Bearer {self.token_for(role)}"
        c = httpx.Client(base_url=self.url, timeout=10.0, headers=h)
        self._clients.append(c)
        return c

    def ws_url_for(self, role: str | None) -> str:
        return self.ws_url_anon if role is None else f"ws://test:{self.token_for(role)}@127.0.0.1:{self.port}"

    def login_link(self, name: str = "browser-admin", role: str = "admin") -> str:
        """A one-time sign-in link (as ``oitrack serve`` prints) for ``name`` with ``role``."""
        code = self.auth.create_login_code(name, role, by="tests")
        return f"{self.url}/login#code={code}"

    def start(self) -> "LiveServer":
        self.thread.start()
        wait_for(lambda: self.server.started or not self.thread.is_alive(), 20, what="uvicorn start")
        if not self.server.started:
            raise RuntimeError("uvicorn did not start")
        return self

    def stop(self) -> None:
        self.http.close()
        for c in self._clients:
            c.close()
        self.server.should_exit = True
        self.thread.join(20)
        self.sock.close()
        assert not self.thread.is_alive(), "uvicorn thread did not stop"

    def get(self, path, **kw):
        return self.http.get(path, **kw)

    def post(self, path, **kw):
        return self.http.post(path, **kw)

    def ws(self, path: str, **kw) -> WsClient:
        """A connected websocket client of ``path`` (``websockets.sync.client.connect`` keywords)."""
        from websockets.sync.client import connect

        return WsClient(connect(self.ws_url + path, **kw))

    def wait_pose(self, timeout: float = 20.0) -> dict:
        def ok():
            r = self.get("/api/pose")
            return r.json() if r.status_code == 200 else None
        return wait_for(ok, timeout, 0.05, "a first estimate")


def make_settings(tmp_path: Path, **kw):
    from server.settings import Settings

    base = dict(http_port=0, viser_port=None, recordings_dir=tmp_path / "recordings", sim_seed=3)
    base.update(kw)
    return Settings(**base)


@pytest.fixture
def live_server(tmp_path):
    """A factory: ``live_server(**settings)`` -> started :class:`LiveServer` (stopped at teardown)."""
    servers: list[LiveServer] = []

    def make(**kw) -> LiveServer:
        s = LiveServer(make_settings(tmp_path, **kw)).start()
        servers.append(s)
        return s

    yield make
    for s in servers:
        if s.thread.is_alive():
            s.stop()


@pytest.fixture(scope="module")
def shared_server(tmp_path_factory):
    """One server for read-mostly tests of a module (tests restore what they change)."""
    tmp = tmp_path_factory.mktemp("srv")
    s = LiveServer(make_settings(tmp)).start()
    yield s
    s.stop()


# --------------------------------------------------------------------------- headless browser

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--no-first-run", "--disable-sync"]


@pytest.fixture
def browser():
    """Debian's chromium driven by Playwright (never a downloaded browser). Skipped on a developer
    machine without it; under CI (``CI`` set, ``.ci/run`` installs it) its absence is a failure."""
    if not os.path.exists(CHROMIUM):
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is missing on CI (.ci/run installs Debian's chromium)")
        pytest.skip("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()
