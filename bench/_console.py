"""A console as a subprocess, for the benchmarks that measure it from outside.

``start_console`` runs ``oitrack serve`` (HTTP on a free port, no viser unless asked) on a fresh
store with a viewer token made by ``oitrack token create`` (access control is on: a benchmark
signs in like any API client), waits for the line that gives the port, and keeps reading the
console's output in a thread. Without that reader a benchmark that stops reading the pipe after
start-up blocks the console once its access log fills the pipe (64 KiB), which then looks like
latency of the console.

Used by bench.freshness, bench.latency, bench.igtl and bench.auth_overhead.
"""
from __future__ import annotations

import collections
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field

_PORT = re.compile(r"console\s+http://[^:]+:(\d+)/")
_IGTL_PORT = re.compile(r"OpenIGTLink \S+:(\d+) ")


def stop_process(proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """End ``proc``: SIGTERM, then SIGKILL if it has not exited after ``timeout_s``; reaped either way."""
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout_s)


def viewer_token(db: str, env: dict | None = None, cwd: str | None = None, role: str = "viewer") -> str:
    """A new token of ``role`` in the store ``db`` (``oitrack token create`` prints only the token)."""
    return subprocess.run([sys.executable, "-m", "cli.main", "token", "create", "--db", db, "--role", role,
                           "--name", "bench"], capture_output=True, text=True, check=True, env=env,
                          cwd=cwd).stdout.strip()


@dataclass
class Console:
    """A running ``oitrack serve``: its process, HTTP port, token (None with ``--no-auth``), OpenIGTLink
    port (when asked for) and the last lines of its output."""

    proc: subprocess.Popen
    port: int
    token: str | None
    igtl_port: int | None = None
    tmp: str = ""
    lines: collections.deque = field(default_factory=lambda: collections.deque(maxlen=200))

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    def ws_base(self) -> str:
        """``ws://`` base URL; the token rides as basic-auth user info (the console reads it as a bearer)."""
        return f"ws://bench:{self.token}@127.0.0.1:{self.port}" if self.token else f"ws://127.0.0.1:{self.port}"

    def stop(self) -> None:
        stop_process(self.proc, 15)

    def __enter__(self) -> Console:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_console(serve_args: list[str], *, env: dict | None = None, cwd: str | None = None, auth: bool | None = True,
                  igtl: bool = False, timeout_s: float = 300.0, tmp: str | None = None) -> Console:
    """Start ``oitrack serve *serve_args`` and return once it gives its port (and its OpenIGTLink port
    when ``igtl``; pass ``--igtl-port 0`` in ``serve_args``). ``auth``: a fresh store in ``tmp`` and a
    viewer token; ``False``: ``--no-auth``; ``None``: neither (a console from before access control). ``cwd``: run another checkout's console (its own ``cli``).
    ``timeout_s`` is generous: a console that compiles its kernels on a loaded machine takes minutes."""
    tmp = tmp or tempfile.mkdtemp(prefix="oitrack-bench-")
    env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
    if auth:
        db = os.path.join(tmp, "bench.db")
        token = viewer_token(db, env, cwd)
        store_args = ["--db", db]
    else:
        token, store_args = None, [] if auth is None else ["--no-auth"]
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "serve", "--http-port", "0", "--viser-port", "off",
                             "--recordings-dir", tmp, *store_args, *serve_args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd)
    console = Console(proc, 0, token, None, tmp)
    port = igtl_port = None
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and (port is None or (igtl and igtl_port is None)):
        line = proc.stdout.readline()
        if not line:
            break
        console.lines.append(line)
        if m := _PORT.search(line):
            port = int(m.group(1))
        if m := _IGTL_PORT.search(line):
            igtl_port = int(m.group(1))
    if port is None or (igtl and igtl_port is None):
        proc.kill()
        raise SystemExit("console did not start:\n" + "".join(console.lines))
    console.port, console.igtl_port = port, igtl_port

    def drain() -> None:
        for line in proc.stdout:
            console.lines.append(line)

    threading.Thread(target=drain, name="console-output", daemon=True).start()
    return console


def wait_tracking(http, timeout_s: float = 300.0) -> None:
    """Wait until ``GET /api/pose`` answers 200 (``http``: an httpx client on the console)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if http.get("/api/pose").status_code == 200:
            return
        time.sleep(0.1)
    raise SystemExit("the console never answered GET /api/pose")
