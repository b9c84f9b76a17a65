"""Publisher: fan-out from the fusion thread to websocket clients without ever blocking it.

The producer (a plain thread) calls :meth:`Channel.publish`, which costs a
``deque.append`` and, at most once per event-loop turn, one
``loop.call_soon_threadsafe`` (and nothing at all when nobody listens). On the
event loop, :meth:`Channel._drain` encodes each item to JSON *once* and offers
it to every subscriber, which keeps its own bounded queue:

- a subscriber that asked for a lower rate takes an item when its device-time
  schedule is due (``next_due += 1/rate``: the mean rate is exact, not rounded
  to a multiple of the sample period);
- a subscriber whose queue is full loses its *oldest* message (it gets fresh
  data when it catches up); the loss is counted on the subscriber and on the
  channel (``dropped_total`` keeps the drops of clients that have left).

Each websocket has its own sender task awaiting its own socket, so a slow or
dead client stalls only itself: nothing upstream waits on a socket. A sender
that finds several messages queued (its client fell behind) sends them as ONE
websocket message, a JSON array of the objects oldest first (at most
``MAX_BATCH``): the client's rate is kept, the per-message cost (framing,
system call, the client's wake-up) is paid once.

:meth:`Channel.broadcast` hands a ready JSON text (a freshness ``status``
message) to every websocket subscriber in order with the items, whatever its
rate or item filter.

Encode once, frame once: the drain encodes an item to JSON once and, for every
client with nothing queued whose transport takes data, writes one shared
websocket frame of it directly (:mod:`server.ws_direct`: no per-client framing,
no sender-task wake-up); only clients that are behind (or paused by TCP flow
control) go through their queue and sender task.
"""
from __future__ import annotations

import asyncio
import itertools
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from server.ws_direct import text_frame

_ids = itertools.count(1)
MAX_BATCH = 50  # messages in one websocket message at most (~60 kB of poses)


class _Frame:
    """The websocket frame of one message, built on first use and shared by every client."""

    __slots__ = ("text", "_frame")

    def __init__(self, text: str):
        self.text = text
        self._frame: bytes | None = None

    def __call__(self) -> bytes:
        f = self._frame
        if f is None:
            f = self._frame = text_frame(self.text.encode())
        return f


class _Broadcast:
    """A text for every websocket subscriber (not rate-limited, not filtered)."""

    __slots__ = ("text",)

    def __init__(self, text: str):
        self.text = text


@dataclass(eq=False)
class Subscriber:
    """One client of a channel (lives on the event loop)."""

    queue_len: int
    rate_hz: float | None = None
    peer: str = ""
    id: int = field(default_factory=lambda: next(_ids))
    sent: int = 0
    dropped: int = 0
    connected_host_s: float = field(default_factory=time.monotonic)
    want: Callable[[Any], bool] | None = None  # item filter (e.g. frame types)
    control: bool = False  # receives broadcasts (a websocket client; not an in-process tap)
    max_batch: int = MAX_BATCH  # items in one websocket message at most (1: never batch)
    writer: Callable[[bytes], bool] | None = None  # direct frame writer (server.ws_direct); None: sender task only
    sending: bool = False  # the sender task holds messages it has not written yet (keeps the order)
    direct: int = 0  # messages written by the drain itself
    messages: int = 0  # websocket messages sent (``sent`` counts the items in them)
    _next_due: float | None = None
    _last_t: float | None = None

    def __post_init__(self):
        self.queue: deque[str] = deque()
        self.event = asyncio.Event()

    def set_rate(self, rate_hz: float | None) -> None:
        self.rate_hz = rate_hz
        self._next_due = None

    def due(self, t_s: float) -> bool:
        """Device-time decimation to ``rate_hz`` (every item when ``None``)."""
        if self._last_t is not None and t_s < self._last_t:
            self._next_due = None  # time went backwards: a new stream
        self._last_t = t_s
        if not self.rate_hz:
            return True
        period = 1.0 / self.rate_hz
        if self._next_due is None or t_s >= self._next_due + period:  # first item, or after a gap: resync
            self._next_due = t_s + period
            return True
        if t_s >= self._next_due - 1e-9:
            self._next_due += period
            return True
        return False

    def put(self, msg: str) -> bool:
        """Queue ``msg``; returns False when the oldest message had to go."""
        lost = len(self.queue) >= self.queue_len
        if lost:
            self.queue.popleft()
            self.dropped += 1
        self.queue.append(msg)
        self.event.set()
        return not lost

    async def next_messages(self, limit: int | None = None) -> list[str]:
        """Wait for and take what is queued, oldest first (at most ``limit``)."""
        q = self.queue
        while not q:
            self.event.clear()
            await self.event.wait()
        if limit is None or len(q) <= limit:
            out = list(q)
            q.clear()
        else:
            out = [q.popleft() for _ in range(limit)]
        return out

    async def next_text(self) -> tuple[str, int]:
        """The next websocket message and how many items it holds: one JSON object, or a JSON array
        of the objects queued (oldest first, at most ``MAX_BATCH``) when the client fell behind."""
        msgs = await self.next_messages(self.max_batch)
        if len(msgs) == 1:
            return msgs[0], 1
        return "[" + ",".join(msgs) + "]", len(msgs)

    def offer(self, msg: str, frame: Callable[[], bytes]) -> bool:
        """Deliver ``msg``: written at once as the shared ``frame()`` when this client has a direct
        writer, nothing queued or in hand, and a transport that takes data; else queued (False when
        the oldest queued message had to go)."""
        w = self.writer
        if w is not None and not self.queue and not self.sending and w(frame()):
            self.sent += 1
            self.messages += 1
            self.direct += 1
            return True
        return self.put(msg)

    def info(self) -> dict[str, Any]:
        return {"id": self.id, "peer": self.peer, "rate_hz": self.rate_hz, "sent": self.sent,
                "messages": self.messages, "direct": self.direct, "dropped": self.dropped,
                "queued": len(self.queue), "connected_s": round(time.monotonic() - self.connected_host_s, 3)}


class Channel:
    """One stream of items (estimates, frames) from producer threads to asyncio subscribers.

    ``encode(item) -> str`` makes the JSON text; ``t_of(item) -> float`` its device time
    (for rate limiting).
    """

    def __init__(self, name: str, encode: Callable[[Any], str], t_of: Callable[[Any], float],
                 queue_len: int = 500):
        self.name = name
        self._encode = encode
        self._t_of = t_of
        self.queue_len = int(queue_len)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending: deque = deque()
        self._scheduled = False
        self._subs: list[Subscriber] = []
        self.published = 0
        self.dropped_total = 0  # over all subscribers, also those that left
        self.encode_errors = 0

    # -- producer side (any thread) ------------------------------------------------------

    @property
    def n_subscribers(self) -> int:
        return len(self._subs)

    def publish(self, item: Any) -> None:
        """Hand an item to the subscribers; never blocks, never raises on a closed loop."""
        self.published += 1
        self._hand_over(item)

    def broadcast(self, text: str) -> None:
        """Hand a ready JSON text to every websocket subscriber (in order with the items)."""
        self._hand_over(_Broadcast(text))

    def _hand_over(self, item: Any) -> None:
        loop = self._loop
        if loop is None or not self._subs:
            return
        self._pending.append(item)
        if not self._scheduled:
            self._scheduled = True
            try:
                loop.call_soon_threadsafe(self._drain)
            except RuntimeError:  # loop closed during shutdown
                self._scheduled = False
                self._pending.clear()

    # -- event-loop side --------------------------------------------------------------------

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def detach(self) -> None:
        self._loop = None
        self._pending.clear()

    def subscribe(self, rate_hz: float | None = None, peer: str = "",
                  want: Callable[[Any], bool] | None = None, control: bool = False) -> Subscriber:
        """A new subscriber; ``control``: it also gets the broadcasts (the websocket routes ask for them;
        an in-process subscriber such as a wizard tap or the OpenIGTLink server gets items only)."""
        sub = Subscriber(queue_len=self.queue_len, rate_hz=rate_hz, peer=peer, want=want, control=control)
        self._subs = [*self._subs, sub]  # copy-on-write: the drain iterates a snapshot
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self._subs = [s for s in self._subs if s is not sub]

    def _drain(self) -> None:
        self._scheduled = False  # before popping: an item appended from now on schedules a new drain
        pending = self._pending
        subs = self._subs
        while pending:
            item = pending.popleft()
            if not subs:
                continue
            if type(item) is _Broadcast:
                frame = _Frame(item.text)
                for s in subs:
                    if s.control and not s.offer(item.text, frame):
                        self.dropped_total += 1
                continue
            t = self._t_of(item)
            msg = frame = None
            for s in subs:
                if (s.want is not None and not s.want(item)) or not s.due(t):
                    continue
                if msg is None:
                    try:
                        msg = self._encode(item)  # once per item, for every client
                    except Exception:  # noqa: BLE001 - a bad item must not stop the stream
                        self.encode_errors += 1
                        break
                    frame = _Frame(msg)  # and framed once, when a client takes it directly
                if not s.offer(msg, frame):
                    self.dropped_total += 1

    def info(self) -> dict[str, Any]:
        return {"clients": [s.info() for s in self._subs], "published": self.published,
                "dropped_total": self.dropped_total, "encode_errors": self.encode_errors}
