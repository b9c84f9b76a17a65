"""A throwaway PostgreSQL cluster on a free localhost port (tests, benchmarks, trying a fleet).

:class:`TempCluster` runs Debian's server binaries (``initdb``, ``pg_ctl``; found with
``pg_config --bindir``, else the newest ``/usr/lib/postgresql/*/bin``, else ``PATH``) in a
temporary folder: trust authentication, listening on ``127.0.0.1`` only, durability off
(``fsync=off``: a test cluster is thrown away, never trusted with data). PostgreSQL
refuses to run as root, so as root the cluster belongs to the ``postgres`` system user
(Debian's ``postgresql`` package creates it) and its programs run as that user.

    with TempCluster() as pg:
        url = pg.create_database("fleet")   # postgresql+psycopg://postgres@127.0.0.1:PORT/fleet
        ...

``python -m storage.pgcluster`` starts one and prints its URL until Ctrl-C (to try
several consoles on one database by hand).

Lazy imports (deliberate): psycopg only for PostgreSQL (optional).
"""
from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

SUPERUSER = "postgres"


class ClusterError(RuntimeError):
    """The cluster could not be created or started; the message has the server's own words."""


def find_bindir() -> Path | None:
    """Folder with ``initdb`` and ``pg_ctl``, or None when the server is not installed."""
    cands: list[str] = []
    env = os.environ.get("OITRACK_PG_BINDIR")
    if env:
        cands.append(env)
    pg_config = shutil.which("pg_config")
    if pg_config:
        try:
            cands.append(subprocess.run([pg_config, "--bindir"], capture_output=True, text=True,
                                        timeout=10).stdout.strip())
        except (OSError, subprocess.SubprocessError):
            pass
    cands += sorted(glob.glob("/usr/lib/postgresql/*/bin"), key=_version_key, reverse=True)
    which = shutil.which("initdb")
    if which:
        cands.append(str(Path(which).resolve().parent))
    for c in cands:
        if c and (Path(c) / "initdb").is_file() and (Path(c) / "pg_ctl").is_file():
            return Path(c)
    return None


def _version_key(path: str) -> tuple:
    try:
        return (int(Path(path).parent.name),)
    except ValueError:
        return (0,)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TempCluster:
    """A temporary cluster: :meth:`start` (initdb + pg_ctl start), :meth:`stop` (stop + remove)."""

    def __init__(self, bindir: str | os.PathLike | None = None, *, settings: dict | None = None):
        b = Path(bindir) if bindir is not None else find_bindir()
        if b is None:
            raise ClusterError("PostgreSQL server binaries (initdb, pg_ctl) not found: "
                               "apt-get install postgresql (or set OITRACK_PG_BINDIR)")
        self.bindir = b
        self.settings = {"fsync": "off", "synchronous_commit": "off", "full_page_writes": "off",
                         "max_connections": "200", "shared_buffers": "32MB", **(settings or {})}
        self.base: Path | None = None
        self.port: int | None = None
        self._user = self._run_as()

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _run_as() -> pwd.struct_passwd | None:
        if os.geteuid() != 0:
            return None
        try:
            return pwd.getpwnam(SUPERUSER)
        except KeyError:
            raise ClusterError(f"running as root needs the {SUPERUSER!r} system user "
                               "(apt-get install postgresql creates it)") from None

    def _run(self, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
        env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LC_ALL": "C", "LANG": "C",
               "HOME": self._user.pw_dir if self._user else os.environ.get("HOME", "/tmp")}
        kw = {}
        if self._user is not None:
            kw = dict(user=self._user.pw_uid, group=self._user.pw_gid, extra_groups=[])
        try:
            return subprocess.run([str(self.bindir / args[0]), *args[1:]], capture_output=True, text=True,
                                  env=env, cwd=str(self.base), timeout=timeout, **kw)
        except subprocess.TimeoutExpired as e:
            raise ClusterError(f"{args[0]} did not finish in {timeout:.0f} s") from e

    @property
    def data_dir(self) -> Path:
        assert self.base is not None
        return self.base / "data"

    @property
    def log_file(self) -> Path:
        assert self.base is not None
        return self.base / "server.log"

    def url(self, database: str = "postgres", user: str = SUPERUSER) -> str:
        if self.port is None:
            raise ClusterError("the cluster is not running")
        return f"postgresql+psycopg://{user}@127.0.0.1:{self.port}/{database}"

    # ------------------------------------------------------------------ lifecycle
    def start(self, attempts: int = 3) -> "TempCluster":
        self.base = Path(tempfile.mkdtemp(prefix="oitrack-pg-"))
        os.chmod(self.base, 0o755)
        if self._user is not None:
            os.chown(self.base, self._user.pw_uid, self._user.pw_gid)
        try:
            r = self._run("initdb", "-D", str(self.data_dir), "-U", SUPERUSER, "-A", "trust", "-E", "UTF8",
                          "--locale=C", "--no-sync")
            if r.returncode != 0:
                raise ClusterError(f"initdb failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
            opts = " ".join(f"-c {k}={v}" for k, v in self.settings.items())
            for attempt in range(attempts):
                port = free_port()  # another process may take it before the server binds: retried
                r = self._run("pg_ctl", "-D", str(self.data_dir), "-l", str(self.log_file), "-w", "-t", "60",
                              "-o", f"-p {port} -k {self.base} -c listen_addresses=127.0.0.1 {opts}", "start")
                if r.returncode == 0:
                    self.port = port
                    return self
            raise ClusterError(f"pg_ctl start failed: {self._log_tail()}")
        except BaseException:
            self._remove()
            raise

    def _log_tail(self, n: int = 5) -> str:
        try:
            return " | ".join(self.log_file.read_text(errors="replace").strip().splitlines()[-n:])
        except OSError:
            return "(no server log)"

    def stop(self) -> None:
        """Stop the server (immediate: nothing to keep) and remove every file. Idempotent."""
        if self.base is None:
            return
        if self.port is not None and self.data_dir.is_dir():
            self._run("pg_ctl", "-D", str(self.data_dir), "-m", "immediate", "-w", "-t", "60", "stop")
        self.port = None
        self._remove()

    def _remove(self) -> None:
        if self.base is not None:
            shutil.rmtree(self.base, ignore_errors=True)
            self.base = None

    def __enter__(self) -> "TempCluster":
        return self.start() if self.port is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ databases
    def _admin(self):
        import psycopg

        return psycopg.connect(f"host=127.0.0.1 port={self.port} user={SUPERUSER} dbname=postgres "
                               "connect_timeout=10", autocommit=True)

    def execute(self, sql: str, params: tuple | None = None) -> list[tuple]:
        """Run one statement as the superuser on the ``postgres`` database; rows if any."""
        with self._admin() as conn:
            cur = conn.execute(sql, params)
            return cur.fetchall() if cur.description else []

    def create_database(self, name: str, owner: str | None = None) -> str:
        """A new empty database (owned by ``owner``, default the superuser); its URL as ``owner``."""
        from psycopg import sql

        q = sql.SQL("CREATE DATABASE {}").format(sql.Identifier(name))
        if owner is not None:
            q = q + sql.SQL(" OWNER {}").format(sql.Identifier(owner))
        with self._admin() as conn:
            conn.execute(q)
        return self.url(name, owner or SUPERUSER)

    def drop_database(self, name: str) -> None:
        """Drop a database, disconnecting whoever is still on it."""
        from psycopg import sql

        with self._admin() as conn:
            conn.execute(sql.SQL("DROP DATABASE IF EXISTS {} WITH (FORCE)").format(sql.Identifier(name)))

    def create_role(self, name: str) -> None:
        """A login role without privileges of its own (trust authentication: no password)."""
        from psycopg import sql

        with self._admin() as conn:
            conn.execute(sql.SQL("CREATE ROLE {} LOGIN").format(sql.Identifier(name)))

    def drop_role(self, name: str) -> None:
        from psycopg import sql

        with self._admin() as conn:
            conn.execute(sql.SQL("DROP ROLE IF EXISTS {}").format(sql.Identifier(name)))

    def set_login(self, role: str, allowed: bool) -> int:
        """Lock a role out (``allowed=False``: no new connections, its current ones ended; returns how
        many) or let it back in: a database outage for the clients of that role (the consoles), while
        the superuser can still work on the same database."""
        from psycopg import sql

        with self._admin() as conn:
            conn.execute(sql.SQL("ALTER ROLE {} {}").format(sql.Identifier(role),
                                                             sql.SQL("LOGIN" if allowed else "NOLOGIN")))
            if allowed:
                return 0
            rows = conn.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                                "WHERE usename = %s AND pid <> pg_backend_pid()", (role,)).fetchall()
            return len(rows)


def main() -> int:  # pragma: no cover - manual use
    with TempCluster() as pg:
        url = pg.create_database("oitrack")
        print(f"PostgreSQL {pg.bindir.parent.name} running; database URL:\n  {url}\nCtrl-C stops and removes it.",
              flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
