"""The OpenIGTLink server: every estimate to any number of clients (3D Slicer, PLUS, ...).

Threads and data flow::

    fusion thread --Published--> Channel "igtl" (server.hub) --IgtlItem--> per-client bounded queue
                                  (an append; nothing          (encoded once,     -> sender task -> socket
                                   without clients)             packed once per       (drops the oldest when
                                                                header version)       the client is slow)

The server runs its own asyncio loop in the thread ``oitrack-igtl`` (uvloop when installed),
apart from the HTTP server's, so neither stalls the other; the fusion thread only appends to
the channel (:mod:`server.hub`), so no client can slow acquisition or fusion. Each client has
a reader task (queries) and a sender task, its own queue of ``queue_len`` estimates and its
own drop counter; a client that never reads fills its socket's small send buffer (32 kB) and
then loses its own oldest estimates, nobody else's.

What a client receives (all names PLUS-style, :mod:`server.igtl.transforms`):

- ``TRANSFORM`` per transform for every estimate (the IMU rate, 250 Hz on the thesis rig),
  translations in mm, time stamp = the device instant on the host clock (UTC, as PLUS), from
  the device clock mapped by the runtime's :class:`sensor.clock_map.DeviceHostClock` (fed with
  every estimate, clients or not);
- header version 1 until the client sends any message with header version 2 (PLUS does the
  same: the C++ 1.11 library reads version-2 bodies as garbage); from then on version 2 with
  metadata ``TransformStatus`` (``OK`` / ``INVALID``), ``TransformValid`` (1 / 0),
  ``TrackingStatus`` (the tracker's word), ``PoseCovariance`` (36 numbers, row-major,
  ``[dp (mm), dtheta (rad)]`` in the "To" frame) and ``DeviceTime_s``;
- ``STATUS`` when the device (name ``Tracker``) or a body (its frame name, e.g. ``Tool``)
  changes state, and the current ones on connecting; while no data flows, the device status
  every second (a keep-alive, as PLUS's);
- ``TDATA`` (all transforms in one message, PLUS's layout and metadata) after ``STT_TDATA``, at
  most every ``resolution`` ms of *device* time (0: every estimate), until ``STP_TDATA``; both
  answered with ``RTS_TDATA``;
- answers: ``GET_TRANS`` (a name, or empty for all) -> ``TRANSFORM``; ``GET_STATUS`` -> ``STATUS``;
  a query this server does not know -> ``STATUS`` 12 (unknown instruction); a wrong CRC ->
  ``STATUS`` 9.

``send_valid_only`` (default, PLUS's ``SendValidTransformsOnly``): a transform that is not valid
is not sent at all (a version-1 client could not tell it from a valid one). Off: it is sent with
``TransformStatus INVALID`` (version 2 only can see that; ``STATUS`` tells every client).

Freshness: the device status is ``OK`` only while the data is current, as the runtime judges it
(``runtime.freshness()``, :mod:`server.freshness`: host clock, timeouts from the measured IMU and
camera intervals): its reason is the STATUS name and sets the code (stopped 15, disconnected 16,
warming up 13, no IMU / no estimate / fusion behind / no camera 7), and an estimate the runtime
publishes as ``stale`` is ``INVALID`` here. Every body goes to ``TIME_OUT`` (``NO_DATA``) when no
estimate flows (none for the freshness IMU timeout); a query is then answered with the device's
status, never with the last pose.

OpenIGTLink has no authentication: the server binds to loopback unless told otherwise.

Lazy imports (deliberate): ``uvloop`` where the event loop starts (optional).
"""
from __future__ import annotations

import asyncio
import dataclasses
import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any
import ipaddress

import numpy as np

from server.hub import Channel, Subscriber
from server.igtl import messages as m
from server.igtl.transforms import (NamedTransform, bodies_of, frame_name, named_transforms, position_sigma_m,
                                    rig_bodies, transform_names)
from server.launch import bind_socket

DEFAULT_PORT = 18944  # the conventional OpenIGTLink port (3D Slicer's default)
SEND_BUFFER_BYTES = 32 * 1024  # per client socket (the kernel doubles it)
WRITE_HIGH_WATER = 16 * 1024  # asyncio transport buffer before the sender waits
MAX_BODY_BYTES = 1 << 20  # a client message larger than this closes the connection
WATCHDOG_S = 0.05
KEEPALIVE_S = 1.0
RATE_WINDOW_S = 2.0
DEVICE_NAME = "Tracker"
# the runtime's freshness reasons (server.freshness, when the runtime has it) -> STATUS codes
FRESHNESS_CODES = {"device_stopped": m.Code.DISABLED, "warming_up": m.Code.NOT_READY,
                   "fusion_stopped": m.Code.UNKNOWN_ERROR, "device_disconnected": m.Code.NOT_PRESENT,
                   "no_imu": m.Code.TIME_OUT, "fusion_behind": m.Code.TIME_OUT, "no_estimate": m.Code.TIME_OUT,
                   "no_camera": m.Code.TIME_OUT}


@dataclass(frozen=True)
class IgtlOptions:
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    queue_len: int = 250
    send_valid_only: bool = True
    coast_max_sigma_m: float = 2e-3


def is_loopback(host: str) -> bool:
    """True for a loopback address or ``localhost`` (a name that may resolve elsewhere is not)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class StatusInfo:
    """A ``STATUS`` to send: who, code, short name, text, when (UTC seconds)."""

    device_name: str
    code: int
    error_name: str
    text: str
    t_unix: float

    def key(self) -> tuple[int, str]:
        return (self.code, self.error_name)

    def pack(self, version: int) -> bytes:
        msg = m.StatusMessage(self.code, 0, self.error_name, self.text, timestamp=self.t_unix,
                              device_name=self.device_name[:m.NAME_LEN])
        msg.header_version = version
        return msg.pack()


def _count(d: dict[str, int], key: str, n: int = 1) -> None:
    d[key] = d.get(key, 0) + n


def _fmt_cov(P) -> str:
    return " ".join(format(float(x), ".7g") for x in P.ravel())


def pack_transform(tf: NamedTransform, version: int, t_unix: float, t_s: float) -> bytes:
    msg = m.TransformMessage(tf.M_mm, timestamp=t_unix, device_name=tf.name[:m.NAME_LEN])
    if version >= 2:
        msg.header_version = 2
        md = {"TransformStatus": "OK" if tf.valid else "INVALID", "TransformValid": "1" if tf.valid else "0",
              "TrackingStatus": tf.status, "DeviceTime_s": f"{t_s:.6f}"}
        if tf.P_mm_rad is not None:
            md["PoseCovariance"] = _fmt_cov(tf.P_mm_rad)
        if len(tf.name) > m.NAME_LEN:
            md["IGTL_DEVICE_NAME"] = tf.name
        msg.metadata = md
    return msg.pack()


def _sendable(tf: NamedTransform, send_valid_only: bool) -> bool:
    return (tf.valid or not send_valid_only) and bool(np.all(np.isfinite(tf.M_mm)))


class IgtlItem:
    """One estimate as OpenIGTLink messages; each form is packed once, on first use, per header version."""

    __slots__ = ("t_s", "t_unix", "transforms", "statuses", "send_valid_only", "_cache")

    def __init__(self, t_s: float | None, t_unix: float, transforms: list[NamedTransform],
                 statuses: list[StatusInfo], send_valid_only: bool):
        self.t_s = t_s
        self.t_unix = t_unix
        self.transforms = transforms
        self.statuses = statuses
        self.send_valid_only = send_valid_only
        self._cache: dict[tuple, tuple[bytes, dict[str, int]]] = {}

    def stream(self, version: int) -> tuple[bytes, dict[str, int]]:
        """``STATUS`` changes, then one ``TRANSFORM`` per sendable transform."""
        key = ("stream", version)
        hit = self._cache.get(key)
        if hit is None:
            parts: list[bytes] = []
            counts: dict[str, int] = {}
            for st in self.statuses:
                parts.append(st.pack(version))
                _count(counts, "STATUS")
            for tf in self.transforms:
                if _sendable(tf, self.send_valid_only):
                    parts.append(pack_transform(tf, version, self.t_unix, self.t_s))
                    _count(counts, "TRANSFORM")
            hit = self._cache[key] = (b"".join(parts), counts)
        return hit

    def tdata(self, version: int) -> bytes:
        """``TDATA`` with every sendable transform (PLUS: device name ``TDATA_<n>Elem``, metadata per element)."""
        key = ("tdata", version)
        hit = self._cache.get(key)
        if hit is None:
            tfs = [tf for tf in self.transforms if _sendable(tf, self.send_valid_only)]
            msg = m.TrackingDataMessage([(tf.name, tf.M_mm) for tf in tfs], timestamp=self.t_unix,
                                        device_name=f"TDATA_{len(tfs)}Elem")
            if version >= 2:
                msg.header_version = 2
                md = {"DeviceTime_s": f"{self.t_s:.6f}"}
                for i, tf in enumerate(tfs):
                    md[f"{tf.name}Status"] = "OK" if tf.valid else "INVALID"
                    md[f"{tf.name}Index"] = str(i)
                    if tf.P_mm_rad is not None:
                        md[f"{tf.name}PoseCovariance"] = _fmt_cov(tf.P_mm_rad)
                msg.metadata = md
            hit = self._cache[key] = (msg.pack(), {"TDATA": 1})
        return hit[0]


class IgtlClient:
    """One connection: its queue (a :class:`server.hub.Subscriber`), header version, TDATA schedule, counters."""

    def __init__(self, server: "IgtlServer", reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                 sub: Subscriber):
        self.server = server
        self.reader = reader
        self.writer = writer
        self.sub = sub
        self.id = sub.id
        self.peer = sub.peer
        self.header_version = 1
        # TDATA decimation on device time: a Subscriber used only for its schedule (hub.Subscriber.due),
        # so TDATA and the websocket's rate_hz keep time the same way
        self.tdata: Subscriber | None = None
        self.tdata_resolution_ms: int | None = None
        self.replies: list[tuple[bytes, str]] = []
        self.sent = 0
        self.bytes_sent = 0
        self.sent_by_type: dict[str, int] = {}
        self.received_by_type: dict[str, int] = {}
        self.answered_by_type: dict[str, int] = {}
        self.bad_messages = 0
        self.closed_reason: str | None = None
        self._rate = deque(maxlen=int(RATE_WINDOW_S / 0.5) + 1)  # (host s, sent, transforms sent)
        self.rate_hz = 0.0
        self.transform_rate_hz = 0.0

    # ------------------------------------------------------------------ sending

    def reply(self, data: bytes, mtype: str) -> None:
        self.replies.append((data, mtype))
        self.sub.event.set()

    async def send_loop(self) -> None:
        sub, w = self.sub, self.writer
        while True:
            while not sub.queue and not self.replies:
                sub.event.clear()
                await sub.event.wait()
            parts: list[bytes] = []
            counts: dict[str, int] = {}
            if self.replies:
                replies, self.replies = self.replies, []
                for data, mtype in replies:
                    parts.append(data)
                    _count(counts, mtype)
            items = list(sub.queue)
            sub.queue.clear()
            v = self.header_version
            for it in items:
                if type(it) is not IgtlItem:  # a channel broadcast meant for websockets (JSON text)
                    continue
                data, c = it.stream(v)
                parts.append(data)
                for k, n in c.items():
                    _count(counts, k, n)
                if self.tdata is not None and it.transforms and self.tdata.due(it.t_s):
                    parts.append(it.tdata(v))
                    _count(counts, "TDATA")
            if not parts:
                continue
            data = b"".join(parts)
            w.write(data)
            self.bytes_sent += len(data)
            for k, n in counts.items():
                _count(self.sent_by_type, k, n)
                self.sent += n
            sub.sent = self.sent
            await w.drain()

    # ------------------------------------------------------------------ receiving

    async def read_loop(self) -> None:
        r = self.reader
        while True:
            header = await r.readexactly(m.HEADER_SIZE)
            try:
                fields = m.parse_header(header)
            except m.BadMessage as e:
                self.bad_messages += 1
                raise ConnectionError(f"unreadable message header ({e})") from None
            size = int(fields["body_size"])
            if size > MAX_BODY_BYTES:
                self.reply(self.server.status_reply(fields["device_name"], m.Code.OVERFLOW, "TOO_LARGE",
                                                    f"message body of {size} bytes (limit {MAX_BODY_BYTES})",
                                                    self.header_version), "STATUS")
                raise ConnectionError(f"message body of {size} bytes")
            body = await r.readexactly(size) if size else b""
            hv = int(fields["header_version"])
            if hv >= 2 and self.header_version < 2:
                self.header_version = 2  # PLUS: the highest version the client sent, up to ours
            _count(self.received_by_type, fields["message_type"] or "?")
            try:
                msg = m.decode(fields, body)
            except m.BadMessage as e:
                self.bad_messages += 1
                self.reply(self.server.status_reply(e.device_name, e.code, "BAD_MESSAGE", str(e), self.header_version),
                           "STATUS")
                continue
            self.server.handle(self, msg)

    # ------------------------------------------------------------------ statistics

    def sample_rate(self, now: float) -> None:
        self._rate.append((now, self.sent, self.sent_by_type.get("TRANSFORM", 0)))
        if len(self._rate) >= 2:
            t0, s0, x0 = self._rate[0]
            dt = now - t0
            if dt > 0:
                self.rate_hz = (self.sent - s0) / dt
                self.transform_rate_hz = (self.sent_by_type.get("TRANSFORM", 0) - x0) / dt

    def info(self) -> dict[str, Any]:
        return {"id": self.id, "peer": self.peer, "header_version": self.header_version,
                "connected_s": round(time.monotonic() - self.sub.connected_host_s, 3),
                "sent": self.sent, "bytes_sent": self.bytes_sent, "dropped": self.sub.dropped,
                "queued": len(self.sub.queue), "rate_hz": round(self.rate_hz, 2),
                "transform_rate_hz": round(self.transform_rate_hz, 2),
                "tdata": {"active": self.tdata is not None, "resolution_ms": self.tdata_resolution_ms},
                "sent_by_type": dict(self.sent_by_type), "received_by_type": dict(self.received_by_type),
                "answered_by_type": dict(self.answered_by_type), "bad_messages": self.bad_messages}


class IgtlServer:
    """OpenIGTLink server fed from the runtime's estimates (module doc). ``start()`` / ``stop()``."""

    def __init__(self, runtime, options: IgtlOptions = IgtlOptions(), sock: socket.socket | None = None):
        self.runtime = runtime
        self.opt = options
        self.channel = Channel("igtl", self._encode, lambda p: p.est.t_s, options.queue_len)
        self._sock = sock
        self.port: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._stop_req: asyncio.Event | None = None
        self._clients: list[IgtlClient] = []  # copy-on-write (read from other threads)
        self._tasks: set[asyncio.Task] = set()
        self._latest: IgtlItem | None = None
        self._last_item_host = -math.inf  # host time the last estimate was encoded
        self._device: StatusInfo | None = None
        self._bodies: dict[str, StatusInfo] = {}
        self._mono_to_unix = time.time() - time.monotonic()
        self._stale_s = 0.25  # no estimate encoded for this long = none flows (the freshness IMU timeout)
        self._last_keepalive = 0.0
        self._stopping = False
        self.clients_total = 0
        self.watchdog_errors = 0
        self.last_error: str | None = None
        self._closed = {"sent_by_type": {}, "received_by_type": {}, "answered_by_type": {}, "bad_messages": 0}
        self.running = False

    # ------------------------------------------------------------------ lifecycle

    def start(self, timeout_s: float = 10.0) -> "IgtlServer":
        """Bind (unless given a socket), start the thread and its loop; OSError when the port is busy."""
        if self._thread is not None:
            return self
        if self._sock is None:
            self._sock = bind_socket(self.opt.host, self.opt.port)
        self.port = self._sock.getsockname()[1]
        self._thread = threading.Thread(target=self._run, name="oitrack-igtl", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise RuntimeError("the OpenIGTLink server did not start")
        if self._start_error is not None:
            raise self._start_error
        self.running = True
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Tell the clients (``STATUS`` 19, shut down), close every connection and join the thread."""
        loop, thread = self._loop, self._thread
        if thread is None:
            return
        if loop is not None and self._stop_req is not None:
            try:
                loop.call_soon_threadsafe(self._stop_req.set)
            except RuntimeError:
                pass
        thread.join(timeout_s)
        self._thread = None
        self.running = False
        self.channel.detach()
        if self._sock is not None:
            self._sock.close()

    def _run(self) -> None:
        try:
            import uvloop

            loop = uvloop.new_event_loop()
        except ImportError:  # pragma: no cover - uvicorn[standard] brings uvloop
            loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._main())
        except BaseException as e:  # noqa: BLE001 - reported to start()
            self._start_error = e
            self._ready.set()
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stop_req = asyncio.Event()
        self._sock.listen(64)
        self._sock.setblocking(False)
        server = await asyncio.start_server(self._on_connect, sock=self._sock)
        self.channel.attach(asyncio.get_running_loop())
        watchdog = asyncio.create_task(self._watchdog())
        self._ready.set()
        try:
            await self._stop_req.wait()
        finally:
            self._stopping = True
            watchdog.cancel()
            self.channel.detach()
            server.close()
            bye = StatusInfo(DEVICE_NAME, m.Code.SHUT_DOWN, "SHUT_DOWN", "the console is shutting down", time.time())
            for c in list(self._clients):
                try:
                    c.writer.write(bye.pack(c.header_version))
                except Exception:  # noqa: BLE001 - best effort
                    pass
            drains = [asyncio.ensure_future(c.writer.drain()) for c in list(self._clients)]
            if drains:  # all at once, bounded: a client that does not read must not hold up the stop
                _, pending = await asyncio.wait(drains, timeout=0.5)
                for d in pending:
                    d.cancel()
            for t in list(self._tasks):
                t.cancel()
            if self._tasks:
                await asyncio.wait(self._tasks, timeout=2.0)

    # ------------------------------------------------------------------ clients

    async def _on_connect(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        self._tasks.add(task)
        sock = writer.get_extra_info("socket")
        try:
            if sock is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            pass
        writer.transport.set_write_buffer_limits(high=WRITE_HIGH_WATER)
        peer = writer.get_extra_info("peername")
        peer_s = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) and len(peer) >= 2 else str(peer or "")
        sub = self.channel.subscribe(None, peer_s)
        client = IgtlClient(self, reader, writer, sub)
        self.clients_total += 1
        self._clients = [*self._clients, client]
        for st in self._current_statuses():
            client.reply(st.pack(client.header_version), "STATUS")
        sender = asyncio.create_task(client.send_loop())
        receiver = asyncio.create_task(client.read_loop())
        try:
            done, _ = await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                exc = t.exception() if not t.cancelled() else None
                client.closed_reason = (f"{type(exc).__name__}: {exc}" if exc is not None else "closed")
        except asyncio.CancelledError:
            client.closed_reason = "server stopped"
        finally:
            self.channel.unsubscribe(sub)
            self._clients = [c for c in self._clients if c is not client]
            for t in (sender, receiver):
                t.cancel()
            await asyncio.gather(sender, receiver, return_exceptions=True)
            try:
                writer.close()
            except Exception:  # noqa: BLE001
                pass
            for k in ("sent_by_type", "received_by_type", "answered_by_type"):
                for typ, n in getattr(client, k).items():
                    _count(self._closed[k], typ, n)
            self._closed["bad_messages"] += client.bad_messages
            self._tasks.discard(task)

    def status_reply(self, device_name: str, code: int, error_name: str, text: str, version: int) -> bytes:
        return StatusInfo(device_name, int(code), error_name, text, time.time()).pack(version)

    def handle(self, client: IgtlClient, msg) -> None:
        """A decoded message from a client (on the loop)."""
        t = msg.message_type
        v = client.header_version
        name = msg.device_name
        if t == "GET_TRANS":
            for data, mtype in self._answer_get_transform(name, v):
                client.reply(data, mtype)
        elif t == "GET_STATUS":
            fn = {st.device_name: st for st in self._bodies.values()}
            st = fn.get(name) or self._device_status_now()
            client.reply(st.pack(v), "STATUS")
        elif t == "STT_TDATA":
            res = int(msg.resolution_ms)
            if res < 0:
                client.reply(self._rts(1, v), "RTS_TDATA")
            else:
                client.tdata = Subscriber(queue_len=1, rate_hz=(1000.0 / res) if res > 0 else None)
                client.tdata_resolution_ms = res
                client.reply(self._rts(0, v), "RTS_TDATA")
        elif t == "STP_TDATA":
            client.tdata = None
            client.tdata_resolution_ms = None
            client.reply(self._rts(0, v), "RTS_TDATA")
        elif t.startswith(("GET_", "STT_", "STP_")):
            client.reply(self.status_reply(name, m.Code.ILLEGAL_INSTRUCTION, "NOT_SUPPORTED",
                                           f"{t} is not supported here "
                                           "(GET_TRANS, GET_STATUS, STT_TDATA, STP_TDATA are)",
                                           v), "STATUS")
        else:
            return  # data pushed by the client (CLIENTINFO, STRING, TRANSFORM, ...): noted, not acted on
        _count(client.answered_by_type, t)

    def _rts(self, status: int, version: int) -> bytes:
        msg = m.RtsTrackingDataMessage(status, timestamp=time.time(), device_name=DEVICE_NAME)
        msg.header_version = version
        return msg.pack()

    def _answer_get_transform(self, name: str, version: int) -> list[tuple[bytes, str]]:
        dev = self._device_status_now()
        item = self._latest
        if dev.code != m.Code.OK or item is None:
            return [(self.status_reply(name or DEVICE_NAME, dev.code, dev.error_name,
                                       f"no current pose: {dev.text}", version), "STATUS")]
        tfs = [tf for tf in item.transforms if not name or tf.name == name or tf.name[:m.NAME_LEN] == name]
        if not tfs:
            return [(self.status_reply(name, m.Code.NOT_FOUND, "UNKNOWN_TRANSFORM",
                                       f"no transform {name!r}; there are {', '.join(t.name for t in item.transforms)}",
                                       version), "STATUS")]
        out = []
        for tf in tfs:
            if _sendable(tf, self.opt.send_valid_only):
                out.append((pack_transform(tf, version, item.t_unix, item.t_s), "TRANSFORM"))
            else:
                out.append((self.status_reply(tf.name, m.Code.NOT_FOUND, tf.status.upper()[:20],
                                              f"{tf.name} is not valid ({tf.status})", version), "STATUS"))
        return out

    # ------------------------------------------------------------------ estimates -> items

    def _encode(self, pub) -> IgtlItem:
        """Channel encoder (on the loop, once per estimate while a client is connected)."""
        try:
            return self._encode_item(pub)
        except Exception as e:  # noqa: BLE001 - the channel counts it and skips the estimate; say why here
            self.last_error = f"encode: {type(e).__name__}: {e}"
            raise

    def _encode_item(self, pub) -> IgtlItem:
        est = pub.est
        rig = self.runtime.rig
        bodies = bodies_of(est, rig)
        override = getattr(pub, "status", None)  # the runtime's freshness verdict on this estimate ("stale")
        if override:
            why = getattr(pub, "reason", None) or override
            bodies = [dataclasses.replace(b, status=f"{override}: {why}") for b in bodies]
        tfs = named_transforms(bodies, getattr(rig, "reference", None), self.opt.coast_max_sigma_m)
        t_host = self.runtime.host_clock.to_host(est.t_s)
        t_host = pub.t_read_host_s if t_host is None else min(t_host, pub.t_read_host_s)
        t_unix = t_host + self._mono_to_unix
        statuses = []
        for tf in tfs:
            if tf.name == f"{tf.body}ToTracker":
                st = self._body_status(tf, bodies, t_unix)
                old = self._bodies.get(tf.body)
                if old is None or old.key() != st.key():
                    statuses.append(st)
                self._bodies[tf.body] = st
        item = IgtlItem(float(est.t_s), t_unix, tfs, statuses, self.opt.send_valid_only)
        self._latest = item
        self._last_item_host = time.monotonic()
        return item

    def _body_status(self, tf: NamedTransform, bodies, t_unix: float) -> StatusInfo:
        b = next((b for b in bodies if frame_name(b.name) == tf.body), None)
        sigma_mm = position_sigma_m(b.P_pose) * 1e3 if b is not None else math.inf
        s = tf.status
        if tf.valid:
            code, name = m.Code.OK, s.upper()
        elif s == "initialising":
            code, name = m.Code.NOT_READY, "INITIALISING"
        elif s in ("lost", "coasting"):
            code, name = m.Code.NOT_FOUND, s.upper()
        elif s.startswith("stale"):
            code, name = m.Code.TIME_OUT, "STALE"
        else:
            code, name = m.Code.UNKNOWN_ERROR, s.upper()[:20]
        sig = f", position sigma {sigma_mm:.2f} mm" if math.isfinite(sigma_mm) else ""
        return StatusInfo(tf.body, code, name, f"{tf.body} {s}{sig}", t_unix)

    # ------------------------------------------------------------------ device state, watchdog

    def _device_status_now(self) -> StatusInfo:
        """The device's state: the runtime's freshness verdict (:mod:`server.freshness`) as a STATUS."""
        now_unix = time.time()
        if self._stopping:
            return StatusInfo(DEVICE_NAME, m.Code.SHUT_DOWN, "SHUT_DOWN", "the console is shutting down", now_unix)
        rt = self.runtime
        v = rt.freshness()
        self._stale_s = max(v.imu_timeout_ms * 1e-3, WATCHDOG_S) if v.imu_timeout_ms else self._stale_s
        if v.fresh:
            src = rt.source_status() or {}
            return StatusInfo(DEVICE_NAME, m.Code.OK, "STREAMING", f"{rt.mode} {src.get('url') or ''}".strip(),
                              now_unix)
        code = v.reason_code or "unknown"
        return StatusInfo(DEVICE_NAME, FRESHNESS_CODES.get(code, m.Code.UNKNOWN_ERROR), code.upper()[:20],
                          f"{v.state}: {v.reason or code}", now_unix)

    def _current_statuses(self) -> list[StatusInfo]:
        """The device's and every body's state now (for a client that just connected)."""
        dev = self._device_status_now()
        out = [dev]
        latest = self.runtime.latest
        if dev.code == m.Code.OK and latest is not None:
            rig = self.runtime.rig
            bodies = bodies_of(latest.est, rig)
            tfs = named_transforms(bodies, getattr(rig, "reference", None), self.opt.coast_max_sigma_m)
            for tf in tfs:
                if tf.name == f"{tf.body}ToTracker":
                    st = self._body_status(tf, bodies, dev.t_unix)
                    self._bodies[tf.body] = st
                    out.append(st)
        else:
            out += [self._body_no_data(name, dev) for name in self._body_frame_names()]
        return out

    def _body_frame_names(self) -> list[str]:
        names, _, _ = rig_bodies(self.runtime.rig)
        return [frame_name(n) for n in names]

    def _body_no_data(self, body: str, dev: StatusInfo) -> StatusInfo:
        code = m.Code.DISABLED if dev.code in (m.Code.DISABLED, m.Code.SHUT_DOWN) else m.Code.TIME_OUT
        return StatusInfo(body, code, "NO_DATA", f"{body}: no current pose ({dev.text})", dev.t_unix)

    def _broadcast(self, statuses: list[StatusInfo]) -> None:
        if not statuses:
            return
        item = IgtlItem(None, statuses[0].t_unix, [], statuses, self.opt.send_valid_only)
        for c in self._clients:
            if not c.sub.put(item):
                self.channel.dropped_total += 1

    async def _watchdog(self) -> None:
        """Device state, freshness, keep-alive, rates (every 50 ms of host time)."""
        last_rate = last_sample = 0.0
        while True:
            await asyncio.sleep(WATCHDOG_S)
            now = time.monotonic()
            try:
                if now - last_rate >= 1.0:
                    last_rate = now
                    self._mono_to_unix = time.time() - time.monotonic()
                if now - last_sample >= 0.5:
                    last_sample = now
                    for c in self._clients:
                        c.sample_rate(now)
                dev = self._device_status_now()
                out = []
                changed = self._device is None or self._device.key() != dev.key()
                if changed:
                    out.append(dev)
                    self._last_keepalive = now
                elif dev.code != m.Code.OK and now - self._last_keepalive >= KEEPALIVE_S:
                    out.append(dev)  # keep-alive while nothing flows
                    self._last_keepalive = now
                self._device = dev
                # bodies have no current pose when the device is not OK and no estimate flows (a stale
                # estimate that still flows says so itself, per body, as it passes: no flapping)
                if dev.code != m.Code.OK and now - self._last_item_host > self._stale_s:
                    for body in self._body_frame_names():
                        st = self._body_no_data(body, dev)
                        old = self._bodies.get(body)
                        if old is None or old.key() != st.key():
                            out.append(st)
                        self._bodies[body] = st
                self._broadcast(out)
            except Exception as e:  # noqa: BLE001 - the watchdog must not die (a runtime being rebuilt)
                self.watchdog_errors += 1
                self.last_error = f"watchdog: {type(e).__name__}: {e}"

    # ------------------------------------------------------------------ reading (any thread)

    def info(self) -> dict[str, Any]:
        clients = [c.info() for c in list(self._clients)]
        tot: dict[str, dict[str, int]] = {k: dict(v) for k, v in self._closed.items() if isinstance(v, dict)}
        for c in clients:
            for k in ("sent_by_type", "received_by_type", "answered_by_type"):
                for typ, n in c[k].items():
                    _count(tot[k], typ, n)
        names, ref, tips = rig_bodies(self.runtime.rig)
        dev = self._device
        return {"enabled": True, "host": self.opt.host, "port": self.port, "running": self.running,
                "send_valid_transforms_only": self.opt.send_valid_only, "queue_len": self.opt.queue_len,
                "coast_max_sigma_mm": self.opt.coast_max_sigma_m * 1e3,
                "clients": clients, "clients_total": self.clients_total,
                "dropped_total": self.channel.dropped_total, "encode_errors": self.channel.encode_errors,
                "watchdog_errors": self.watchdog_errors, "last_error": self.last_error,
                "sent_by_type": tot["sent_by_type"], "received_by_type": tot["received_by_type"],
                "answered_by_type": tot["answered_by_type"],
                "bad_messages": self._closed["bad_messages"] + sum(c["bad_messages"] for c in clients),
                "transforms": transform_names(names, ref, tips),
                "device_status": None if dev is None else {"code": dev.code, "name": dev.error_name, "text": dev.text},
                "bodies": {k: {"code": v.code, "name": v.error_name, "text": v.text} for k, v in
                           dict(self._bodies).items()},
                "clock_skew_ppm": self.runtime.host_clock.skew_ppm, "stale_after_s": self._stale_s}
