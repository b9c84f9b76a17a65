"""The console's log output never blocks it (server/log_queue.py)."""
from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import threading
import time

import httpx

from bench._console import stop_process
from server.log_queue import start_log_queue, stop_log_queue


class _StuckHandler(logging.Handler):
    """A writer that blocks until released (a pipe nobody reads), then records what it wrote."""

    def __init__(self):
        super().__init__()
        self.unblock = threading.Event()
        self.entered = threading.Event()
        self.lines: list[str] = []

    def emit(self, record):
        self.entered.set()
        self.unblock.wait()
        self.lines.append(record.getMessage())


def test_a_stuck_writer_drops_and_counts_instead_of_blocking():
    target = _StuckHandler()
    handler, listener = start_log_queue(target, {"oitrack.test.logq": logging.INFO}, maxsize=5)
    log = logging.getLogger("oitrack.test.logq")
    try:
        log.info("line %d", 0)
        assert target.entered.wait(60)  # the writer is stuck on the first line
        done = threading.Event()

        def burst():
            for i in range(1, 50):
                log.info("line %d", i)
            done.set()

        threading.Thread(target=burst, daemon=True).start()
        assert done.wait(60), "logging blocked on a stuck writer"
        assert handler.dropped == 49 - 5  # the queue holds 5: the rest is dropped and counted
        target.unblock.set()
        t_end = time.monotonic() + 60
        while len(target.lines) < 6 and time.monotonic() < t_end:  # the writer catches up
            time.sleep(0.01)
        log.info("after")
        stop_log_queue(listener, timeout_s=30)
        assert target.lines[:6] == [f"line {i}" for i in range(6)]
        assert target.lines[-2] == f"{handler.dropped} log lines dropped (the log output was not being read)"
        assert target.lines[-1] == "after"
    finally:
        target.unblock.set()
        log.removeHandler(handler)


def test_stopping_gives_up_on_a_stuck_writer():
    """The console's exit flushes the log but does not hang on a writer stuck in a full pipe."""
    target = _StuckHandler()
    handler, writer = start_log_queue(target, {"oitrack.test.logq2": logging.INFO}, maxsize=2)
    log = logging.getLogger("oitrack.test.logq2")
    try:
        log.info("line 0")
        assert target.entered.wait(60)  # the writer holds line 0 and is stuck in it
        for i in range(1, 5):
            log.info("line %d", i)  # 1 and 2 fill the queue, 3 and 4 are dropped
        assert handler.dropped == 2
        stop_log_queue(writer, timeout_s=0.05)  # returns: no room for the stop marker
        assert writer._thread.is_alive() and target.lines == []
        target.unblock.set()  # the pipe is read again: a second stop flushes and ends the thread
        stop_log_queue(writer, timeout_s=60)
        assert not writer._thread.is_alive()
        assert target.lines == ["line 0", "line 1", "line 2"]
    finally:
        target.unblock.set()
        log.removeHandler(handler)


def test_console_with_an_unread_stderr_keeps_answering(tmp_path):
    """``oitrack serve`` whose stderr is a pipe nobody reads: its access log (a line per request,
    about 100 bytes) passes the pipe's 64 KiB after ~700 requests; every request is still answered."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "cli.main", "serve", "--http-port", "0", "--viser-port", "off",
                             "--no-auth", "--recordings-dir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        port = None
        t_end = time.monotonic() + 600
        while port is None and time.monotonic() < t_end:
            line = proc.stdout.readline()
            assert line, "console exited before giving its port"
            if m := re.search(r"console\s+http://[^:]+:(\d+)/", line):
                port = int(m.group(1))
        assert port is not None
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=60) as http:
            for _ in range(1500):
                assert http.get("/api/status").status_code == 200
    finally:
        stop_process(proc)
