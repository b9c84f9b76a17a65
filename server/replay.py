"""Replay a recording through the live pipeline: its bytes go into a pseudo-terminal at the
recording's own pace (device time ``t_s``, times ``speed``) through the simulator's
:class:`sim.pty_stream.PtyStreamer`, and the console reads the pty with the same
:class:`sensor.serial_source.SerialSource` as a real device.

Pacing: the byte stream is cut after every ``0x00`` (one wire frame each); each
frame is due at its decoded device time ``t_s`` (bytes that decode to nothing,
garbage or padding, go with the neighbouring frame); frames of one instant form
one chunk (one ``write``).

With ``loop=True`` the recording starts over at its end: the pacing times go on
(``+ duration + one frame period`` per pass) while the bytes, and so the device
clock the console decodes, start over, which the console treats like a device
reboot (a new stream).
"""
from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from sensor.decoder import Decoder


def frame_schedule(data: bytes) -> tuple[np.ndarray, np.ndarray]:
    """``(ends, t_s)``: byte offset after each frame's ``0x00`` and the device time it is due.

    Bytes after the last ``0x00`` form a final chunk due with the last frame.
    """
    dec = Decoder()
    ends: list[int] = []
    times: list[float] = []
    start = 0
    last_t = float("nan")
    n = len(data)
    while start < n:
        z = data.find(b"\x00", start)
        end = n if z < 0 else z + 1
        frames = dec.feed(data[start:end])
        if frames:
            last_t = frames[-1].t_s
        ends.append(end)
        times.append(last_t)
        start = end
    t = np.array(times, dtype=float)
    # chunks before the first decodable frame are due with it
    finite = np.isfinite(t)
    if finite.any():
        first = int(np.argmax(finite))
        t[:first] = t[first]
        # carry the last good time forward over undecodable chunks (kept in order)
        for i in range(first + 1, len(t)):
            if not np.isfinite(t[i]):
                t[i] = t[i - 1]
    else:
        t[:] = 0.0
    # a recording's device clock is monotonic up to small camera/IMU reordering: never schedule backwards
    t = np.maximum.accumulate(t) if len(t) else t
    return np.array(ends, dtype=np.int64), t


def replay_chunks(data: bytes, *, loop: bool = False) -> Iterator[tuple[float, bytes]]:
    """``(t_s, bytes)`` per device instant of a recording, for :class:`sim.pty_stream.PtyStreamer`."""
    ends, t = frame_schedule(data)
    if not len(ends):
        return
    starts = np.r_[0, ends[:-1]]
    # group the frames of one instant
    cut = np.flatnonzero(np.diff(t) > 0) + 1
    groups = np.split(np.arange(len(ends)), cut)
    period = float(np.median(np.diff(t[cut - 1]))) if len(cut) > 1 else 0.004
    duration = float(t[-1] - t[0]) + period
    k = 0
    while True:
        off = k * duration
        for g in groups:
            yield float(t[g[0]]) + off, data[int(starts[g[0]]):int(ends[g[-1]])]
        if not loop:
            return
        k += 1


class Replay:
    """One replay: a :class:`sim.pty_stream.PtyStreamer` playing a recording, and what it did."""

    def __init__(self, data: bytes, *, rec_id: str, speed: float = 1.0, loop: bool = False):
        from sim.pty_stream import PtyStreamer

        if not data:
            raise ValueError("nothing to replay: the recording is empty")
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"replay speed must be a positive number, got {speed}")
        self.id = rec_id
        self.size = len(data)
        self.speed = float(speed)
        self.loop = bool(loop)
        _, t = frame_schedule(data)
        self.duration_s = float(t[-1] - t[0]) if len(t) else 0.0
        # realtime with a backlog as large as the recording: a replay never loses bytes
        self.streamer = PtyStreamer(replay_chunks(data, loop=loop), realtime=True, speed=speed,
                                    max_backlog_bytes=max(len(data), 1 << 16))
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
