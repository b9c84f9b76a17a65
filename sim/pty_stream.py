"""Stream a simulated Sensor Unit through a pseudo-terminal, like a serial port.

:class:`PtyStreamer` opens a pty pair in raw mode (``tty.setraw``: no echo, no
newline translation, 8-bit clean), and a writer thread writes the chunks of a
:class:`~sim.sensor_unit.SensorUnitSim` (or any iterable of ``(t_s, bytes, ...)``)
to the master side, each when its device time comes relative to the host time
of the first chunk (``realtime=True``) or as fast as the reader takes them.
``.port`` is the slave path, which pyserial (or the console's serial source)
opens like ``/dev/ttyUSB0``.

Like a real UART, the unit does not wait for a slow reader: when the pty buffer
is full, bytes wait in a bounded backlog (``max_backlog_bytes``) and beyond that
the oldest are discarded and counted (``dropped_bytes``). With
``realtime=False`` nothing is discarded (the writer waits for the reader).

``stop()`` ends the thread and closes both descriptors; nothing is left behind.
"""
from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty
from typing import Iterable, Iterator


class PtyStreamer:
    """``PtyStreamer(sim_or_chunks, realtime=True)``; ``start()``, ``stop()``, ``.port``,
    ``switch_scenario(name) -> ScenarioSwitch`` (needs a simulator; the handle says from which device
    time every frame shows the new scenario), ``bytes_written``, ``dropped_bytes``,
    ``finished`` (all chunks written), ``error`` (an exception that ended the writer)."""

    def __init__(self, sim_or_chunks, realtime: bool = True, *, duration_s: float | None = None,
                 max_backlog_bytes: int = 1 << 16, speed: float = 1.0):
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self._sim = sim_or_chunks if hasattr(sim_or_chunks, "chunks") else None
        if self._sim is None and not isinstance(sim_or_chunks, Iterable):
            raise TypeError("PtyStreamer needs a SensorUnitSim or an iterable of (t_s, bytes, ...) chunks")
        self._source = sim_or_chunks
        self._duration_s = duration_s
        self.realtime = bool(realtime)
        self.speed = float(speed)
        self.max_backlog_bytes = int(max_backlog_bytes)
        self._master, self._slave = os.openpty()
        try:
            tty.setraw(self._slave)
            tty.setraw(self._master)
            os.set_blocking(self._master, False)
            self.port = os.ttyname(self._slave)
        except BaseException:
            os.close(self._master)
            os.close(self._slave)
            raise
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self.bytes_written = 0
        self.dropped_bytes = 0
        self.finished = threading.Event()
        self.error: BaseException | None = None

    # -- control ---------------------------------------------------------------------------

    def start(self) -> "PtyStreamer":
        if self._closed:
            raise RuntimeError("this PtyStreamer is stopped; make a new one")
        if self._thread is not None:
            raise RuntimeError("already started")
        self._thread = threading.Thread(target=self._run, name="pty-streamer", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop writing, join the thread, close both ends of the pty (idempotent). Scenario switches not
        applied yet never will be: their handles say so (``abandoned``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise RuntimeError("pty streamer thread did not stop")
            self._thread = None
        if self._sim is not None and hasattr(self._sim, "abandon_pending"):
            self._sim.abandon_pending()
        if not self._closed:
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def switch_scenario(self, name: str):
        """``SensorUnitSim.switch_scenario``: the :class:`~sim.sensor_unit.ScenarioSwitch` handle."""
        if self._sim is None:
            raise TypeError("switch_scenario needs a SensorUnitSim source, not a plain chunk iterable")
        return self._sim.switch_scenario(name)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> "PtyStreamer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- writer ----------------------------------------------------------------------------

    def _chunks(self) -> Iterator:
        if self._sim is not None:
            return iter(self._sim.chunks(self._duration_s))
        return iter(self._source)

    def _run(self) -> None:
        backlog = bytearray()
        try:
            t0_dev = None
            t0_host = time.monotonic()
            for chunk in self._chunks():
                if self._stop.is_set():
                    return
                t_s, data = chunk[0], chunk[1]
                if t0_dev is None:
                    t0_dev = t_s
                if self.realtime:
                    due = t0_host + (t_s - t0_dev) / self.speed
                    while not self._stop.is_set():
                        backlog = self._flush(backlog, wait_s=0.0)
                        dt = due - time.monotonic()
                        if dt <= 0:
                            break
                        if backlog:
                            self._wait_writable(min(dt, 0.01))
                        else:
                            self._stop.wait(min(dt, 0.05))
                    backlog += data
                    backlog = self._flush(backlog, wait_s=0.0)
                    if len(backlog) > self.max_backlog_bytes:  # a stalled reader: lose the oldest bytes
                        n = len(backlog) - self.max_backlog_bytes
                        self.dropped_bytes += n
                        del backlog[:n]
                else:
                    backlog += data
                    while backlog and not self._stop.is_set():
                        backlog = self._flush(backlog, wait_s=0.1)
            while backlog and not self._stop.is_set():  # drain what is left
                backlog = self._flush(backlog, wait_s=0.1)
            self.finished.set()
        except BaseException as e:  # noqa: BLE001 - reported through .error, never silently
            self.error = e

    def _wait_writable(self, timeout_s: float) -> None:
        try:
            select.select([], [self._master], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            pass

    def _flush(self, backlog: bytearray, wait_s: float) -> bytearray:
        if not backlog:
            return backlog
        if wait_s > 0:
            self._wait_writable(wait_s)
        try:
            n = os.write(self._master, backlog)
        except BlockingIOError:
            return backlog
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return backlog
            raise
        self.bytes_written += n
        del backlog[:n]
        return backlog


__all__ = ["PtyStreamer"]
