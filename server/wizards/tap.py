"""A tap on a console :class:`server.hub.Channel`: the live items themselves, for a wizard session.

The console publishes every decoded frame (``frame_channel``) and every estimate
(``pose_channel``) through the hub; a websocket client gets them JSON-encoded. A
wizard needs the objects (``ImuFrame`` with raw counts, ``CameraFrame``,
``Estimate``), so the tap subscribes with an item filter (``want``, the hub's own
mechanism for e.g. frame types) that copies each wanted item into a bounded
deque and answers "not for me": nothing is encoded or queued for it on the
event loop, and the producer (the fusion thread) pays only the usual
``deque.append`` of a publication. The session's feeder thread drains the deque
(:meth:`take`); all wizard work happens there, never on the event loop, never in
the acquisition or fusion threads.

When the feeder falls behind by more than ``maxlen`` items, the oldest are lost
and counted (``dropped``), like a slow websocket client.

Subscribing changes the channel's subscriber list, which the hub expects on the
event loop: :meth:`start` / :meth:`stop` hand the change to the loop with
``call_soon_threadsafe`` (or do it directly when called on the loop, or when the
channel is not attached to one).
"""
from __future__ import annotations

import asyncio
import threading
from collections import deque
from collections.abc import Callable
from typing import Any


class ChannelTap:
    """``ChannelTap(channel, accept, peer, maxlen)``; ``start()``, ``take() -> list``, ``stop()``."""

    def __init__(self, channel, accept: Callable[[Any], Any], peer: str, maxlen: int = 200_000):
        self.channel = channel
        self._accept = accept  # item -> what to keep (None: skip)
        self.peer = peer
        self._q: deque = deque()
        self._maxlen = int(maxlen)
        self._sub = None
        self._lock = threading.Lock()
        self.received = 0
        self.dropped = 0

    # -- event-loop side ----------------------------------------------------------------------
    def _want(self, item) -> bool:
        kept = self._accept(item)
        if kept is not None:
            q = self._q
            if len(q) >= self._maxlen:
                q.popleft()
                self.dropped += 1
            q.append(kept)
            self.received += 1
        return False  # never encoded nor queued for a socket

    # -- any thread ---------------------------------------------------------------------------
    def _on_loop(self, fn) -> None:
        loop = getattr(self.channel, "_loop", None)
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if loop is None or running is loop:
            fn()
            return
        done = threading.Event()

        def run():
            try:
                fn()
            finally:
                done.set()
        try:
            loop.call_soon_threadsafe(run)
        except RuntimeError:  # the loop is closed (shutdown): nobody publishes any more
            fn()
            return
        done.wait(2.0)

    def start(self) -> None:
        with self._lock:
            if self._sub is not None:
                return

            def sub():
                self._sub = self.channel.subscribe(None, self.peer, want=self._want)
            self._on_loop(sub)

    def stop(self) -> None:
        with self._lock:
            s = self._sub
            if s is None:
                return
            self._on_loop(lambda: self.channel.unsubscribe(s))
            self._sub = None

    @property
    def active(self) -> bool:
        return self._sub is not None

    def take(self) -> list:
        """Everything received since the last call, oldest first."""
        q = self._q
        out = []
        while q:
            try:
                out.append(q.popleft())
            except IndexError:
                break
        return out

    def clear(self) -> None:
        self._q.clear()


__all__ = ["ChannelTap"]
