"""Serve a virtual Sensor Unit over TCP, like a serial-over-network device (pyserial ``socket://HOST:PORT``),
with the faults a real one shows: connection closed, connected but silent, gone and back.

:class:`SocketStreamer` writes the chunks of a :class:`~sim.sensor_unit.SensorUnitSim` (or any
iterable of ``(t_s, bytes, ...)``) at real-time pace (``speed`` times) to the one client
connected (a new connection replaces the old one, as a serial device has one host). The
device's clock goes on whatever happens to the link: while it is silent or disconnected the
chunks that fall due are discarded (counted in ``discarded_bytes``), so when data comes back
the device time has advanced like the host's.

Faults (any thread)::

    dev.silence()      # keep the connection, send nothing; returns the host time of the last byte sent
    dev.resume()       # send again
    dev.disconnect()   # close the connection and refuse new ones (the device is gone)
    dev.reopen()       # accept connections again (the device is back)

``last_write_host_s`` is ``time.monotonic()`` right after the last ``sendall`` returned.
``stop()`` ends the thread and closes every socket.
"""
from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterable, Iterator


class SocketStreamer:
    """``SocketStreamer(sim_or_chunks, host="127.0.0.1", port=0)``; ``start()``, ``stop()``, ``.url``."""

    def __init__(self, sim_or_chunks, host: str = "127.0.0.1", port: int = 0, *, speed: float = 1.0,
                 send_timeout_s: float = 1.0):
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        if not hasattr(sim_or_chunks, "chunks") and not isinstance(sim_or_chunks, Iterable):
            raise TypeError("SocketStreamer needs a SensorUnitSim or an iterable of (t_s, bytes, ...) chunks")
        self._source = sim_or_chunks
        self.host = host
        self.speed = float(speed)
        self._send_timeout_s = float(send_timeout_s)
        self._lock = threading.Lock()  # connection, listener, silence flag
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._silent = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._accepter: threading.Thread | None = None
        self.port = 0
        self._listen(port)
        self.url = f"socket://{host}:{self.port}"
        self.connections = 0
        self.bytes_written = 0
        self.discarded_bytes = 0
        self.last_write_host_s: float | None = None
        self.finished = threading.Event()
        self.error: BaseException | None = None

    # -- control ---------------------------------------------------------------------------

    def start(self) -> "SocketStreamer":
        if self._thread is not None:
            raise RuntimeError("already started")
        self._thread = threading.Thread(target=self._run, name="socket-streamer", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop writing, join the threads, close every socket (idempotent)."""
        self._stop.set()
        self._close_listener()
        self._drop_connection()
        for t in (self._thread, self._accepter):
            if t is not None:
                t.join(timeout_s)
        self._thread = self._accepter = None

    def silence(self) -> float | None:
        """Send nothing from now on (the connection stays open); the host time of the last byte sent."""
        with self._lock:
            self._silent = True
            return self.last_write_host_s

    def resume(self) -> None:
        with self._lock:
            self._silent = False

    def disconnect(self) -> float | None:
        """Close the connection and refuse new ones until :meth:`reopen`; the host time of the last
        byte sent."""
        self._close_listener()
        with self._lock:
            t = self.last_write_host_s
        self._drop_connection()
        return t

    def reopen(self) -> None:
        """Accept connections again, on the same port."""
        if self._listener is None and not self._stop.is_set():
            self._listen(self.port)

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def __enter__(self) -> "SocketStreamer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- sockets -----------------------------------------------------------------------------

    def _listen(self, port: int) -> None:
        lst = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        lst.bind((self.host, port))
        lst.listen(4)
        self.port = lst.getsockname()[1]
        with self._lock:
            self._listener = lst
        self._accepter = threading.Thread(target=self._accept_loop, args=(lst,), name="socket-streamer-accept",
                                          daemon=True)
        self._accepter.start()

    def _close_listener(self) -> None:
        with self._lock:
            lst, self._listener = self._listener, None
        if lst is not None:
            try:
                lst.shutdown(socket.SHUT_RDWR)  # wakes the accept() of the accepter thread
            except OSError:
                pass
            lst.close()

    def _accept_loop(self, lst: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = lst.accept()
            except OSError:  # the listener was closed
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(self._send_timeout_s)
            with self._lock:
                if self._listener is not lst:  # closed meanwhile: refuse
                    conn.close()
                    return
                old, self._conn = self._conn, conn
                self.connections += 1
            if old is not None:
                old.close()

    def _drop_connection(self) -> None:
        with self._lock:
            conn, self._conn = self._conn, None
        if conn is not None:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.close()

    # -- writer ------------------------------------------------------------------------------

    def _chunks(self) -> Iterator:
        if hasattr(self._source, "chunks"):
            return iter(self._source.chunks(None))
        return iter(self._source)

    def _run(self) -> None:
        try:
            t0_dev = None
            t0_host = time.monotonic()
            for chunk in self._chunks():
                if self._stop.is_set():
                    return
                t_s, data = chunk[0], chunk[1]
                if t0_dev is None:
                    t0_dev = t_s
                dt = t0_host + (t_s - t0_dev) / self.speed - time.monotonic()
                if dt > 0 and self._stop.wait(dt):
                    return
                self._send(data)
            self.finished.set()
        except BaseException as e:  # noqa: BLE001 - reported through .error
            self.error = e

    def _send(self, data: bytes) -> None:
        with self._lock:
            conn = None if self._silent else self._conn
            if conn is None:
                self.discarded_bytes += len(data)
                return
            try:
                conn.sendall(data)
            except OSError:  # the host went away (or does not read): wait for a new connection
                self.discarded_bytes += len(data)
                if self._conn is conn:
                    self._conn = None
                conn.close()
                return
            self.bytes_written += len(data)
            self.last_write_host_s = time.monotonic()


__all__ = ["SocketStreamer"]
