"""Live acquisition: read a Sensor Unit byte stream, decode it, hand frames to one consumer.

:class:`SerialSource` owns one reader thread that opens any pyserial URL or
device path (``serial.serial_for_url``: ``/dev/ttyACM0``, ``/dev/pts/N``,
``socket://host:port``, ``loop://``, ``rfc2217://...``), decodes the bytes with
:class:`sensor.decoder.Decoder` and puts typed frames into a bounded queue.

Guarantees:

- Acquisition never waits for the consumer: when the frame queue is full the
  *newest* frame is dropped and counted in ``dropped_slow_consumer`` (so
  ``delivered + dropped_slow_consumer == decoded frames``).
- Unplug / re-plug: on ``SerialException``/``OSError``/EOF the port is closed,
  the decoder is reset (the partial frame counts as ``incomplete``, ``seq``
  history is forgotten) and the source reconnects with exponential back-off
  (``backoff_min_s`` doubling up to ``backoff_max_s``; reset once data flows
  again). ``reconnects`` counts successful connections after the first one.
  The device clock is kept across reconnects (see :mod:`sensor.clock`).
- Recording taps the raw bytes (a recording is exactly the wire bytes) into a
  :class:`sensor.recording.RecordingWriter` run by its own writer thread and
  queue, so a slow disk never blocks acquisition; if that queue overflows the
  lost bytes are counted and the sidecar says ``complete: false``. The sidecar
  is written at start, every ``sidecar_interval_s`` and at stop. Byte offsets
  of reconnects within the recording are listed in the sidecar
  (``reconnect_offsets``), since the bytes are kept exactly as received.
- :meth:`stop` joins every thread it started and closes the port.

Rates in :meth:`status` are measured over a sliding window of *device* time
(``t_s``), never host arrival time.

API (all methods are thread-safe)::

    src = SerialSource(url, baudrate=921600, queue_size=4096)
    src.start()
    frames = src.get_frames(timeout=0.1)      # [] on timeout; or src.queue (queue.Queue)
    src.start_recording("rec.bin", rig_doc)    # raises OSError if the file cannot be created
    sidecar = src.stop_recording()             # final sidecar dict (None if not recording)
    src.status()                               # dict, see SerialSource.status
    src.stop()
    # or: with SerialSource(url) as src: ...

``src.queue`` may be replaced by another bounded ``queue.Queue`` (e.g. one that stamps
host arrival time) *before* :meth:`start`; the reader only calls ``put_nowait`` on it.

Lazy imports (deliberate, start time): pyserial is imported when a port opens.
"""
from __future__ import annotations

import collections
import itertools
import os
import queue
import threading
import time
from typing import Any

import numpy as np

from sensor.clock import DeviceClock
from sensor.decoder import TYPE_NAMES, Decoder
from sensor.frames import CameraFrame, Frame, HelloFrame
from sensor.recording import RecordingWriter

_STOP = object()
INTERVAL_SAMPLES = 512  # frames the measured interval is the median over


class _Recorder:
    """One recording: a writer thread draining a bounded queue of byte chunks."""

    def __init__(self, path: str | os.PathLike, rig_doc: dict | None, source: str, extra: dict | None,
                 queue_chunks: int, sidecar_interval_s: float):
        self.writer = RecordingWriter(path, rig_doc=rig_doc, source=source, extra=extra)  # raises in caller
        self.path = str(path)
        self.queue: queue.Queue = queue.Queue(maxsize=queue_chunks)
        self.lost_bytes = 0          # incremented by the reader thread only
        self.offered_bytes = 0       # bytes the reader offered (recorded + lost)
        self.reconnect_offsets: list[int] = []
        self.error: str | None = None
        self.final: dict[str, Any] | None = None
        self._write_failed_bytes = 0  # bytes the writer thread could not write (disk error)
        self._interval = sidecar_interval_s
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._run, name="oitrack-recorder", daemon=True)
        self.thread.start()

    def offer(self, data: bytes) -> None:
        """Called by the reader thread; never blocks."""
        self.offered_bytes += len(data)
        try:
            self.queue.put_nowait(data)
        except queue.Full:
            with self._lock:
                self.lost_bytes += len(data)

    def mark_reconnect(self) -> None:
        with self._lock:
            self.reconnect_offsets.append(self.offered_bytes)

    def _sync_extra(self) -> None:
        w = self.writer
        with self._lock:
            lost = self.lost_bytes
            w.extra["reconnect_offsets"] = list(self.reconnect_offsets)
        if self.error:
            w.extra["error"] = self.error
        w.lost_bytes = lost + self._write_failed_bytes

    def _run(self) -> None:
        w = self.writer
        next_sidecar = time.monotonic() + self._interval
        while True:
            try:
                item = self.queue.get(timeout=min(0.5, self._interval))
            except queue.Empty:
                item = None
            if item is _STOP:
                break
            if item is not None:
                if self.error is None:
                    try:
                        w.write(item)
                    except (OSError, ValueError) as e:
                        self.error = f"{type(e).__name__}: {e}"
                        self._write_failed_bytes += len(item)
                else:
                    self._write_failed_bytes += len(item)
            if time.monotonic() >= next_sidecar:
                next_sidecar = time.monotonic() + self._interval
                self._sync_extra()
                try:
                    w.update_sidecar()
                except (OSError, ValueError) as e:
                    self.error = self.error or f"{type(e).__name__}: {e}"
        self._sync_extra()
        try:
            self.final = w.close()
        except (OSError, ValueError) as e:
            self.error = self.error or f"{type(e).__name__}: {e}"
            self.final = w.sidecar(complete=False)

    def stop(self, timeout: float) -> dict[str, Any]:
        self.queue.put(_STOP)  # blocking is fine here: this is the caller's thread, not the reader
        self.thread.join(timeout)
        final = self.final
        if final is None:  # writer thread stuck on a dead disk
            final = self.writer.sidecar(complete=False)
        return final

    def state(self) -> dict[str, Any]:
        with self._lock:
            lost = self.lost_bytes
        return {"active": True, "path": self.path, "bytes_offered": self.offered_bytes,
                "bytes_written": self.writer.byte_count, "lost_bytes": lost, "error": self.error}


class _Rates:
    """Frame rates per key over a sliding window of device time, measured against *now*.

    Each key keeps the device times ``t_s`` of its frames of the last ``window_s`` and the host
    time its newest frame arrived. The rate is counted in device time (transport jitter is not
    part of it); the window ends at the device's "now": the newest device time plus the host time
    elapsed since it arrived, less a grace of two frame intervals (at least ``grace_s``: the normal
    spacing and jitter of arrivals). So a stream that stops shows its rate falling to 0 within a
    window, instead of keeping its last value until a new frame arrives.
    """

    def __init__(self, window_s: float, grace_s: float = 0.05):
        self.window_s = window_s
        self.grace_s = grace_s
        self._t: dict[str, collections.deque] = {}
        self._host: dict[str, float] = {}
        self._iv: dict[str, tuple[float, float | None]] = {}  # key -> (host time computed, interval)

    def add(self, key: str, t_s: float, host_s: float | None = None) -> None:
        dq = self._t.get(key)
        if dq is None:
            dq = self._t[key] = collections.deque()
        if dq and t_s < dq[-1] - self.window_s:  # device clock jumped back (reboot): start over
            dq.clear()
        dq.append(t_s)
        self._host[key] = time.monotonic() if host_s is None else host_s
        lo = t_s - self.window_s
        while dq[0] < lo:
            dq.popleft()

    def clear(self) -> None:
        self._t.clear()
        self._host.clear()
        self._iv.clear()

    @staticmethod
    def _span(dq) -> tuple[float, int]:
        """``(t_first, n_first)``: the first stamp and how many frames share it."""
        t0, n0 = dq[0], 0
        for t in dq:
            if t != t0:
                break
            n0 += 1
        return t0, n0

    def interval_s(self, key: str) -> float | None:
        """Median device-time interval between successive distinct stamps of ``key`` over the newest
        ``INTERVAL_SAMPLES`` frames of the window (None: too few). The median, not the mean: a gap in
        the window (the device was silent) must not stretch the interval a timeout is made of.
        Recomputed at most every 0.25 s of host time (a watchdog asks ~100 times a second)."""
        dq = self._t.get(key)
        if not dq or len(dq) < 3:
            return None
        now = time.monotonic()
        cached = self._iv.get(key)
        if cached is not None and now - cached[0] < 0.25:
            return cached[1]
        n = min(len(dq), INTERVAL_SAMPLES)
        t = np.fromiter(itertools.islice(dq, len(dq) - n, None), dtype=float, count=n)
        d = np.diff(t)
        d = d[d > 0]  # frames of one exposure share a stamp
        iv = float(np.median(d)) if len(d) else None
        self._iv[key] = (now, iv)
        return iv

    def last_host_s(self) -> dict[str, float]:
        return dict(self._host)

    def rates_hz(self, now_host_s: float | None = None) -> dict[str, float]:
        # frames after the first stamp over the span: unbiased also when several frames share a
        # stamp (both cameras of one exposure)
        out = {}
        for key, dq in self._t.items():
            if not dq:
                out[key] = 0.0
                continue
            t_end = dq[-1]
            if now_host_s is not None and key in self._host:
                iv = self.interval_s(key)
                grace = max(self.grace_s, 2.0 * iv) if iv is not None else self.grace_s
                t_end += max(0.0, now_host_s - self._host[key] - grace)
                lo = t_end - self.window_s
                while dq and dq[0] < lo:
                    dq.popleft()
                if not dq:
                    out[key] = 0.0
                    continue
            t0, n0 = self._span(dq)
            span = t_end - t0
            out[key] = (len(dq) - n0) / span if span > 0 else 0.0
        return out


def _counts_waiting(port) -> bool:
    """True for pyserial's native port class, whose ``in_waiting`` is a byte count (TIOCINQ)."""
    import serial

    return isinstance(port, serial.Serial)


class SerialSource:
    """Reader thread + decoder + bounded frame queue for one Sensor Unit stream.

    Parameters: ``url`` (pyserial URL or device path), ``baudrate`` (ignored by
    ``socket://``), ``queue_size`` (frames), ``read_size``/``read_timeout_s`` (one
    read returns after ``read_timeout_s`` at the latest, which bounds the latency
    and the reaction time of :meth:`stop`), ``backoff_min_s``/``backoff_max_s``
    (reconnect back-off), ``rate_window_s`` (device-time window of the measured
    rates), ``record_queue_chunks`` and ``sidecar_interval_s`` (recorder).
    """

    def __init__(self, url: str, *, baudrate: int = 921600, queue_size: int = 4096, read_size: int = 4096,
                 read_timeout_s: float = 0.02, backoff_min_s: float = 0.1, backoff_max_s: float = 2.0,
                 rate_window_s: float = 2.0, record_queue_chunks: int = 1024, sidecar_interval_s: float = 2.0):
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        if not (0 < backoff_min_s <= backoff_max_s):
            raise ValueError("need 0 < backoff_min_s <= backoff_max_s")
        self.url = str(url)
        self.baudrate = int(baudrate)
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._read_size = int(read_size)
        self._read_timeout_s = float(read_timeout_s)
        self._backoff_min_s = float(backoff_min_s)
        self._backoff_max_s = float(backoff_max_s)
        self._record_queue_chunks = int(record_queue_chunks)
        self._sidecar_interval_s = float(sidecar_interval_s)

        self._lock = threading.Lock()          # decoder, stats, rates, recorder reference
        self._decoder = Decoder(DeviceClock())
        self._rates = _Rates(rate_window_s)
        self._camera_rates = _Rates(rate_window_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port = None
        self._recorder: _Recorder | None = None

        self.connected = False
        self.last_error: str | None = None
        self.reconnects = 0
        self.connections = 0
        self.bytes_read = 0
        self.dropped_slow_consumer = 0
        self.delivered = 0                     # frames put into the queue
        self.last_t_s: float | None = None
        self.hello: dict[str, Any] | None = None  # the device's last hello (its own rates), if any
        self.reader_errors = 0                 # unexpected errors in the reader loop (caught, retried)
        self.last_error_host_s: float | None = None  # host time (monotonic) of last_error

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Start the reader thread (connects in the background; see ``status()['connected']``)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"oitrack-serial-reader[{self.url}]", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop reading, finish a recording, join the threads and close the port."""
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout)
            if t.is_alive():  # pragma: no cover - a driver stuck in a read; closing the port unblocks it
                self._close_port()
                t.join(timeout)
        self._thread = None
        self._close_port()
        self.stop_recording(timeout)

    def __enter__(self) -> "SerialSource":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- consumer side -----------------------------------------------------------------------

    def get_frames(self, timeout: float | None = 0.1, max_frames: int | None = None) -> list[Frame]:
        """Wait up to ``timeout`` s for a frame, then return it and all others already queued
        (at most ``max_frames``); ``[]`` on timeout."""
        try:
            first = self.queue.get(timeout=timeout) if timeout is None or timeout > 0 else self.queue.get_nowait()
        except queue.Empty:
            return []
        out = [first]
        while max_frames is None or len(out) < max_frames:
            try:
                out.append(self.queue.get_nowait())
            except queue.Empty:
                break
        return out

    # -- recording ---------------------------------------------------------------------------

    def start_recording(self, path: str | os.PathLike, rig_doc: dict | None = None, *,
                        extra: dict | None = None) -> None:
        """Record the raw bytes from now on into ``path`` (+ sidecar). Raises if already recording
        or if the file cannot be created."""
        with self._lock:
            if self._recorder is not None:
                raise RuntimeError(f"already recording to {self._recorder.path}")
            ex = {"url": self.url, **(extra or {})}
            self._recorder = _Recorder(path, rig_doc, f"serial:{self.url}", ex, self._record_queue_chunks,
                                       self._sidecar_interval_s)

    def stop_recording(self, timeout: float = 10.0) -> dict[str, Any] | None:
        """Finish the recording; returns its final sidecar (``None`` if none was running)."""
        with self._lock:
            rec, self._recorder = self._recorder, None
        if rec is None:
            return None
        return rec.stop(timeout)

    # -- status ------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """A JSON-ready snapshot: ``url, running, connected, last_error, reconnects, bytes,
        frames{type}, frames_total, dropped{reason}, dropped_total, seq_gaps{type}, padding,
        dropped_slow_consumer, delivered, queued, queue_max, rates_hz{type},
        camera_rates_hz{index}`` (device time, the window ending now: they fall to 0 when the
        stream stops), ``stream_rates_hz{type}, stream_camera_rates_hz{index}`` (the window ending
        at the newest frame: the stream's own rates, also for a replay sent faster than real
        time), ``last_t_s, recording`` (``None`` or
        ``{active, path, bytes_offered, bytes_written, lost_bytes, error}``)."""
        with self._lock:
            st = self._decoder.stats.to_dict()
            now = time.monotonic()
            span_rates = self._rates.rates_hz()  # over the window ending at the newest frame
            span_cam_rates = self._camera_rates.rates_hz()
            rates = self._rates.rates_hz(now)  # the window ends now: a silent stream falls to 0
            cam_rates = self._camera_rates.rates_hz(now)
            intervals = {name: self._rates.interval_s(name) for name in TYPE_NAMES.values()}
            ages = {k: now - h for k, h in self._rates.last_host_s().items()}
            rec = self._recorder.state() if self._recorder is not None else None
            out = {
                "url": self.url,
                "running": self.running,
                "connected": self.connected,
                "last_error": self.last_error,
                "reconnects": self.reconnects,
                "bytes": self.bytes_read,
                "frames": st["frames"],
                "frames_total": st["frames_total"],
                "dropped": st["dropped"],
                "dropped_total": st["dropped_total"],
                "seq_gaps": st["seq_gaps"],
                "padding": st["padding"],
                "dropped_slow_consumer": self.dropped_slow_consumer,
                "delivered": self.delivered,
                "queued": self.queue.qsize(),
                "queue_max": self.queue.maxsize,
                "rates_hz": {name: rates.get(name, 0.0) for name in TYPE_NAMES.values()},
                "camera_rates_hz": {k: v for k, v in sorted(cam_rates.items())},
                "stream_rates_hz": {name: span_rates.get(name, 0.0) for name in TYPE_NAMES.values()},
                "stream_camera_rates_hz": {k: v for k, v in sorted(span_cam_rates.items())},
                "last_t_s": self.last_t_s,
                "interval_s": intervals,
                "age_s": ages,
                "hello": dict(self.hello) if self.hello is not None else None,
                "reader_errors": self.reader_errors,
                "last_error_host_s": self.last_error_host_s,
                "recording": rec,
            }
        return out

    def activity(self) -> dict[str, Any]:
        """What a freshness watchdog needs, cheaply (called ~100 times a second): ``connected``,
        ``running``, ``last_host_s{type}`` (host ``time.monotonic()`` the newest frame of each type
        arrived), ``interval_s{imu, camera}`` (device time over the rate window; for cameras the
        exposure interval: the shortest of any one camera), ``hello``, ``last_error``."""
        with self._lock:
            cams = [iv for iv in (self._camera_rates.interval_s(k) for k in self._camera_rates.last_host_s())
                    if iv is not None]
            return {"connected": self.connected, "running": self.running,
                    "last_host_s": self._rates.last_host_s(),
                    "interval_s": {"imu": self._rates.interval_s("imu"), "camera": min(cams) if cams else None},
                    "hello": self.hello, "last_error": self.last_error}

    # -- reader thread -----------------------------------------------------------------------

    def _open(self):
        import serial  # pyserial

        return serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=self._read_timeout_s)

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing a dead port
                pass

    def _set_error(self, err: BaseException | str) -> None:
        self.last_error = err if isinstance(err, str) else f"{type(err).__name__}: {err}"
        self.last_error_host_s = time.monotonic()

    def _disconnected(self, err: BaseException | str) -> None:
        self._set_error(err)
        self._close_port()
        with self._lock:
            self.connected = False
            self._decoder.reset()

    def _run(self) -> None:
        backoff = self._backoff_min_s
        stop = self._stop
        while not stop.is_set():
            if self._port is None:
                try:
                    self._port = self._open()
                except Exception as e:  # noqa: BLE001 - SerialException, OSError, ValueError for bad URLs
                    self._set_error(e)
                    stop.wait(backoff)
                    backoff = min(2 * backoff, self._backoff_max_s)
                    continue
                with self._lock:
                    self.connections += 1
                    if self.connections > 1:
                        self.reconnects += 1
                        if self._recorder is not None:
                            self._recorder.mark_reconnect()
                    self.connected = True
            try:
                # pyserial's read(n) waits for n bytes or the timeout. On a native port (device,
                # pty) in_waiting is a byte count: read one byte (returns as soon as it arrives),
                # then what is waiting, so a frame is decoded when its last byte lands (a plain
                # read(4096) held each frame up to read_timeout_s: ~10 ms mean latency). URL
                # handlers (socket://, loop://) report 0/1 "something waiting", not a count: for
                # them read(read_size) as before (latency up to read_timeout_s).
                port = self._port
                if _counts_waiting(port):
                    data = port.read(1)
                    if data:
                        waiting = port.in_waiting
                        if waiting:
                            data += port.read(min(waiting, self._read_size))
                else:
                    data = port.read(self._read_size)
            except Exception as e:  # noqa: BLE001 - unplugged, EOF ('socket disconnected'), EIO on a pty
                self._disconnected(e)
                stop.wait(backoff)
                backoff = min(2 * backoff, self._backoff_max_s)
                continue
            if not data:
                continue
            backoff = self._backoff_min_s
            try:
                self._handle(data)
            except Exception as e:  # noqa: BLE001 - nothing that arrives may stop the receiver (protocol)
                self.reader_errors += 1
                self._set_error(f"reader: {type(e).__name__}: {e}")
                with self._lock:
                    self._decoder.reset()
        self._close_port()
        with self._lock:
            self.connected = False

    def _handle(self, data: bytes) -> None:
        q = self.queue
        now = time.monotonic()
        with self._lock:
            self.bytes_read += len(data)
            rec = self._recorder
            if rec is not None:
                rec.offer(data)
            frames = self._decoder.feed(data)
            add, add_cam = self._rates.add, self._camera_rates.add
            for f in frames:
                add(TYPE_NAMES[f.type], f.t_s, now)
                if isinstance(f, CameraFrame):
                    add_cam(str(f.camera), f.t_s, now)
                elif isinstance(f, HelloFrame):
                    self.hello = {"protocol": f.protocol, "n_cameras": f.n_cameras, "imu_rate_hz": f.imu_rate_hz,
                                  "camera_rate_hz": f.camera_rate_hz, "firmware": f.firmware, "t_s": f.t_s}
                try:
                    q.put_nowait(f)
                    self.delivered += 1
                except queue.Full:
                    self.dropped_slow_consumer += 1
            if frames:
                self.last_t_s = frames[-1].t_s


__all__ = ["SerialSource"]
