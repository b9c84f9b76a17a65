"""The pose fan-out (server.hub) on its own: encode once, frame once, direct writes only for a client
that is not behind (in order), batches for one that is, broadcasts to websocket clients only."""
from __future__ import annotations

import asyncio
import json

from server.hub import MAX_BATCH, Channel
from server.ws_direct import text_frame


def _run(coro):
    return asyncio.run(coro)


def test_encode_once_direct_when_not_behind_batch_when_behind():
    encoded = []

    def enc(i):
        encoded.append(i)
        return json.dumps({"type": "pose", "i": i})

    async def main():
        ch = Channel("pose", enc, lambda i: float(i))
        ch.attach(asyncio.get_running_loop())
        frames: list[bytes] = []
        open_ = [True]
        fast = ch.subscribe(control=True)
        fast.writer = lambda f: open_[0] and (frames.append(f) or True)
        slow = ch.subscribe(control=True)  # no direct path: its sender task batches
        tap_items = []
        ch.subscribe(want=lambda i: tap_items.append(i) and False)  # an in-process tap
        for i in range(3):
            ch.publish(i)
        await asyncio.sleep(0)
        assert encoded == [0, 1, 2]  # once per item, for all clients
        assert frames == [text_frame(json.dumps({"type": "pose", "i": i}).encode()) for i in range(3)]
        assert not fast.queue and fast.direct == 3
        text, n = await slow.next_text()  # three queued: one websocket message
        assert n == 3 and [m["i"] for m in json.loads(text)] == [0, 1, 2]
        # the fast client's transport pauses: messages queue; once it takes data again, the direct path
        # waits until the queue is empty (no message overtakes an older one)
        open_[0] = False
        ch.publish(3)
        await asyncio.sleep(0)
        assert len(fast.queue) == 1
        open_[0] = True
        ch.publish(4)
        await asyncio.sleep(0)
        assert len(fast.queue) == 2 and len(frames) == 3
        text, n = await fast.next_text()
        assert n == 2 and [m["i"] for m in json.loads(text)] == [3, 4]
        ch.publish(5)
        await asyncio.sleep(0)
        assert len(frames) == 4
        # broadcasts: to websocket clients, not to taps
        ch.broadcast('{"type":"status"}')
        await asyncio.sleep(0)
        assert frames[-1] == text_frame(b'{"type":"status"}') and list(slow.queue)[-1] == '{"type":"status"}'
        assert tap_items == [0, 1, 2, 3, 4, 5]

    _run(main())


def test_batches_are_bounded():
    async def main():
        ch = Channel("pose", lambda i: json.dumps({"i": i}), lambda i: float(i), queue_len=1000)
        ch.attach(asyncio.get_running_loop())
        s = ch.subscribe(control=True)
        for i in range(2 * MAX_BATCH + 5):
            ch.publish(i)
        await asyncio.sleep(0)
        sizes = [(await s.next_text())[1] for _ in range(3)]
        assert sizes == [MAX_BATCH, MAX_BATCH, 5]

    _run(main())
