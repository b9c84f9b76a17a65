"""Replay a recording through the live pipeline: its bytes go into a pseudo-terminal at the
recording's own pace (device time ``t_s``, times ``speed``) through the simulator's
:class:`sim.pty_stream.PtyStreamer`, and the console reads the pty with the same
:class:`sensor.serial_source.SerialSource` as a real device.

Streaming: the file is read block by block by the streamer's thread while it plays (never
whole, never under the console's control lock); memory stays bounded whatever its size.
Starting a replay only looks at the file's size and at its first and last blocks (duration).

Pacing: the byte stream is cut after every ``0x00`` (one wire frame each); each
frame is due at its decoded device time ``t_s`` (bytes that decode to nothing,
garbage or padding, go with the neighbouring frame: before the first decodable
frame with it, later ones with the previous one); times never go backwards (a
recording's device clock is monotonic up to small camera/IMU reordering); frames
of one instant form one chunk (one ``write``).

With ``loop=True`` the recording starts over at its end: the pacing times go on
(``+ duration + one frame period`` per pass) while the bytes, and so the device
clock the console decodes, start over, which the console treats like a device
reboot (a new stream).

Lazy imports (deliberate, start time): the simulator's pty streamer when a replay starts.
"""
from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from sensor.decoder import Decoder

BLOCK_BYTES = 1 << 16
DEFAULT_PERIOD_S = 0.004


def _pieces(blocks: Iterable[bytes]) -> Iterator[bytes]:
    """The byte stream cut after every ``0x00`` (the last piece may lack it)."""
    carry = b""
    for blk in blocks:
        data = carry + blk if carry else blk
        start = 0
        while True:
            z = data.find(b"\x00", start)
            if z < 0:
                carry = data[start:]
                break
            yield data[start:z + 1]
            start = z + 1
    if carry:
        yield carry


def instants(blocks: Iterable[bytes]) -> Iterator[tuple[float, bytes]]:
    """``(t_s, bytes)`` per device instant of a byte stream given as blocks (see module doc)."""
    dec = Decoder()
    cur = bytearray()
    cur_t: float | None = None
    for piece in _pieces(blocks):
        frames = dec.feed(piece)
        if not frames:  # garbage, padding, a partial frame: with the current instant
            cur += piece
            continue
        t = float(frames[-1].t_s)
        if cur_t is None:
            cur_t = t
            cur += piece
            continue
        t = max(t, cur_t)
        if t == cur_t:
            cur += piece
        else:
            yield cur_t, bytes(cur)
            cur, cur_t = bytearray(piece), t
    if cur:
        yield (cur_t if cur_t is not None else 0.0), bytes(cur)


def file_blocks(path: str | os.PathLike, block: int = BLOCK_BYTES) -> Iterator[bytes]:
    with open(path, "rb") as f:
        while True:
            b = f.read(block)
            if not b:
                return
            yield b


def replay_chunks(blocks_of_pass, *, loop: bool = False) -> Iterator[tuple[float, bytes]]:
    """``(t_s, bytes)`` chunks for :class:`sim.pty_stream.PtyStreamer`; ``blocks_of_pass()`` gives the
    recording's blocks anew for every pass (a file is read again, from the start)."""
    k, offset = 0, 0.0
    period = DEFAULT_PERIOD_S
    while True:
        first = last = None
        steps: list[float] = []
        for t, data in instants(blocks_of_pass()):
            if first is None:
                first = t
            elif len(steps) < 10_000:
                steps.append(t - last)
            last = t
            yield t + offset, data
        if not loop or first is None:
            return
        if steps:
            period = float(np.median(steps))
        offset += (last - first) + period
        k += 1


def time_span(path: str | os.PathLike, probe: int = BLOCK_BYTES) -> tuple[float | None, float | None]:
    """Device times of the first and last frame, from the first and the last ``probe`` bytes only."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(probe)
        f.seek(max(0, size - probe))
        tail = f.read(probe)
    first = next((float(fr.t_s) for fr in Decoder().feed(head)), None)
    frames = Decoder().feed(tail)  # a partial first frame fails its CRC and is dropped
    last = float(frames[-1].t_s) if frames else None
    return first, last


class Replay:
    """One replay of the recording at ``path``: a :class:`sim.pty_stream.PtyStreamer`, and what it did."""

    def __init__(self, path: str | os.PathLike, *, rec_id: str, speed: float = 1.0, loop: bool = False):
        from sim.pty_stream import PtyStreamer

        self.path = Path(path)
        self.size = self.path.stat().st_size
        if not self.size:
            raise ValueError("nothing to replay: the recording is empty")
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"replay speed must be a positive number, got {speed}")
        self.id = rec_id
        self.speed = float(speed)
        self.loop = bool(loop)
        first, last = time_span(self.path)
        self.duration_s = float(last - first) if first is not None and last is not None and last >= first else 0.0
        # realtime with a backlog as large as the recording: a replay loses no bytes to a reader that
        # stalls (the backlog only fills while the reader does not read)
        self.streamer = PtyStreamer(replay_chunks(lambda: file_blocks(self.path), loop=loop), realtime=True,
                                    speed=speed, max_backlog_bytes=max(self.size, 1 << 16))
        self.port = self.streamer.port

    def start(self) -> None:
        self.streamer.start()

    def stop(self) -> None:
        self.streamer.stop()

    def info(self) -> dict:
        st = self.streamer
        written = st.bytes_written
        err = st.error
        return {"id": self.id, "name": self.id, "port": self.port, "speed": self.speed, "loop": self.loop,
                "duration_s": self.duration_s, "bytes_total": self.size, "bytes_written": written,
                "loops": written // self.size, "progress": round(min(1.0, written / self.size) if not self.loop
                                                                  else (written % self.size) / self.size, 4),
                "finished": st.finished.is_set(), "error": f"{type(err).__name__}: {err}" if err else None}
