"""SerialSource over a pty and a localhost TCP socket: frames, re-plug, slow consumer, recording.

No timed assertions: every wait polls a condition with a generous deadline.
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time

import pytest

from sensor.codec import pack
from sensor.decoder import decode_bytes
from sensor.recording import read_recording, sidecar_path
from sensor.serial_source import SerialSource

DEADLINE_S = 30.0


def wait_for(cond, what: str, timeout: float = DEADLINE_S):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def sample(shared_dir):
    return (shared_dir / "samples" / "freehand-20s.bin").read_bytes()


@pytest.fixture(autouse=True)
def no_threads_left():
    yield
    left = [t for t in threading.enumerate() if t.name.startswith("oitrack-")]
    assert not left, f"threads left behind: {left}"


def frame_boundaries(data: bytes) -> list[int]:
    """Offsets just after each 0x00 (where a frame starts)."""
    out, i = [], data.find(0)
    while i >= 0:
        out.append(i + 1)
        i = data.find(0, i + 1)
    return out


class TcpServer:
    """A one-connection localhost server standing in for a USB-serial bridge."""

    def __init__(self, port: int = 0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.conn: socket.socket | None = None
        self._t = threading.Thread(target=self._accept, daemon=True)
        self._t.start()

    def _accept(self):
        try:
            self.conn, _ = self.sock.accept()
        except OSError:
            pass

    def wait_client(self):
        self._t.join(DEADLINE_S)
        assert self.conn is not None, "no client connected"

    def send(self, data: bytes):
        self.conn.sendall(data)

    def close(self):  # the listener first, so no reconnect lands in its backlog
        self.sock.close()
        if self.conn is not None:
            self.conn.close()
        self._t.join(DEADLINE_S)


def collect(src: SerialSource, n: int) -> list:
    out: list = []
    end = time.monotonic() + DEADLINE_S
    while len(out) < n and time.monotonic() < end:
        out += src.get_frames(timeout=0.05)
    return out


def test_pty_stream_equals_decode_bytes(sample):
    master, slave = os.openpty()
    src = SerialSource(os.ttyname(slave), baudrate=921600, queue_size=len(sample))  # room for every frame
    try:
        src.start()
        wait_for(lambda: src.status()["connected"], "pty open")
        expected, _ = decode_bytes(sample)
        writer = threading.Thread(target=lambda: _write_all(master, sample), daemon=True)
        writer.start()
        got = collect(src, len(expected))
        writer.join(DEADLINE_S)
        assert got == expected
        st = src.status()
        assert st["bytes"] == len(sample) and st["dropped_total"] == 0 and st["reconnects"] == 0
        assert st["frames"]["imu"] == 5000 and st["delivered"] == len(expected)
        # the stream's own rates (device time, the window ending at the newest frame); the bytes came
        # in one burst, so the rates against now fall once the burst is over (never above them)
        assert st["stream_rates_hz"]["imu"] == pytest.approx(250, rel=1e-3)
        assert st["stream_camera_rates_hz"]["0"] == pytest.approx(50, rel=1e-3)
        assert st["stream_camera_rates_hz"]["1"] == pytest.approx(50, rel=1e-3)
        assert st["rates_hz"]["imu"] <= st["stream_rates_hz"]["imu"] + 1e-9
        assert st["last_t_s"] == expected[-1].t_s
        json.dumps(st)
    finally:
        src.stop()
        os.close(master)
        os.close(slave)
    assert not src.running and not src.status()["connected"]


def _write_all(fd: int, data: bytes):
    mv = memoryview(data)
    while mv:
        n = os.write(fd, mv[:4096])
        mv = mv[n:]


def test_tcp_stream_equals_decode_bytes(sample):
    srv = TcpServer()
    src = SerialSource(f"socket://127.0.0.1:{srv.port}", queue_size=len(sample))
    try:
        src.start()
        srv.wait_client()
        wait_for(lambda: src.status()["connected"], "connected")
        srv.send(sample)
        expected, _ = decode_bytes(sample)
        assert collect(src, len(expected)) == expected
    finally:
        src.stop()
        srv.close()


def test_replug_reconnects_and_decodes_after(sample):
    bounds = frame_boundaries(sample)
    cut = bounds[len(bounds) // 3] + 5        # unplugged 5 bytes into a frame
    resume = bounds[2 * len(bounds) // 3]     # re-plugged at a frame start
    first, second = sample[:cut], sample[resume:]
    exp_first, _ = decode_bytes(first)        # its tail counts as incomplete
    exp_second, _ = decode_bytes(second)

    srv = TcpServer()
    port = srv.port
    src = SerialSource(f"socket://127.0.0.1:{port}", backoff_min_s=0.05, backoff_max_s=0.4,
                       queue_size=len(sample))
    try:
        src.start()
        srv.wait_client()
        wait_for(lambda: src.status()["connected"], "first connection")
        srv.send(first)
        got = collect(src, len(exp_first))
        assert got == exp_first
        wait_for(lambda: src.status()["bytes"] == len(first), "all bytes of the first part")
        srv.close()                                           # unplug
        wait_for(lambda: not src.status()["connected"], "disconnect noticed")
        assert src.status()["dropped"]["incomplete"] == 1     # the partial frame, counted at the reset
        wait_for(lambda: src.status()["last_error"] and "refused" in src.status()["last_error"].lower(),
                 "a failed reconnect attempt")
        srv = TcpServer(port)                                 # re-plug on the same port
        srv.wait_client()
        wait_for(lambda: src.status()["connected"] and src.status()["reconnects"] >= 1, "reconnect")
        srv.send(second)
        got2 = collect(src, len(exp_second))
        assert [pack(f) for f in got2] == [pack(f) for f in exp_second]
        assert [f.t_s for f in got2] == [f.t_s for f in exp_second]  # device clock carried on
        st = src.status()
        assert st["reconnects"] >= 1
        assert st["frames_total"] == len(exp_first) + len(exp_second)
        assert st["dropped_total"] == 1 and st["seq_gaps"]["imu"] == 0  # no gap guessed across the re-plug
    finally:
        src.stop()
        srv.close()


def test_slow_consumer_drops_are_counted_exactly(sample):
    srv = TcpServer()
    src = SerialSource(f"socket://127.0.0.1:{srv.port}", queue_size=16)
    expected, _ = decode_bytes(sample)
    try:
        src.start()
        srv.wait_client()
        wait_for(lambda: src.status()["connected"], "connected")
        srv.send(sample)
        wait_for(lambda: src.status()["frames_total"] == len(expected), "all frames decoded")
        delivered = src.get_frames(timeout=1.0)
        st = src.status()
        assert len(delivered) == 16 == st["delivered"]
        assert delivered == expected[:16]  # the newest frames are the ones dropped
        assert st["dropped_slow_consumer"] == len(expected) - 16
        assert len(delivered) + st["dropped_slow_consumer"] == st["frames_total"]
    finally:
        src.stop()
        srv.close()


def test_recording_taps_exact_bytes(sample, tmp_path):
    srv = TcpServer()
    src = SerialSource(f"socket://127.0.0.1:{srv.port}", sidecar_interval_s=0.05)
    rec = tmp_path / "live.bin"
    rig_doc = {"schema": "oitrack.rig/1", "name": "test-rig"}
    try:
        src.start()
        srv.wait_client()
        wait_for(lambda: src.status()["connected"], "connected")
        src.start_recording(rec, rig_doc)
        with pytest.raises(RuntimeError):
            src.start_recording(tmp_path / "other.bin")
        early = json.loads(sidecar_path(rec).read_text())
        assert early["complete"] is False and early["rig"] == rig_doc  # written at start
        srv.send(sample)
        wait_for(lambda: src.status()["bytes"] == len(sample), "all bytes")
        wait_for(lambda: json.loads(sidecar_path(rec).read_text())["byte_count"] == len(sample),
                 "periodic sidecar update")
        assert src.status()["recording"]["active"] is True
        final = src.stop_recording()
        assert src.stop_recording() is None
        assert src.status()["recording"] is None
    finally:
        src.stop()
        srv.close()
    data, doc = read_recording(rec)
    assert data == sample
    assert doc == final
    assert doc["byte_count"] == len(sample) and doc["complete"] is True and doc["lost_bytes"] == 0
    assert doc["rig"] == rig_doc and doc["source"].startswith("serial:socket://")


def test_recorder_overflow_counts_lost_bytes_without_blocking(sample, tmp_path):
    srv = TcpServer()
    src = SerialSource(f"socket://127.0.0.1:{srv.port}", record_queue_chunks=1)
    rec = tmp_path / "slow.bin"
    gate = threading.Event()
    try:
        src.start()
        srv.wait_client()
        wait_for(lambda: src.status()["connected"], "connected")
        src.start_recording(rec)
        writer = src._recorder.writer
        original = writer.write

        def stuck_disk(data):
            gate.wait(DEADLINE_S)
            original(data)

        writer.write = stuck_disk
        chunks = [sample[i:i + 2000] for i in range(0, 20000, 2000)]
        sent = 0
        for c in chunks:  # separate reads: the writer holds one, the queue one, the rest are lost
            srv.send(c)
            sent += len(c)
            wait_for(lambda: src.status()["bytes"] == sent, "bytes read")
        assert src.status()["frames_total"] == len(decode_bytes(sample[:sent])[0])  # acquisition went on
        lost = src.status()["recording"]["lost_bytes"]
        assert lost > 0
        gate.set()
        final = src.stop_recording()
    finally:
        gate.set()
        src.stop()
        srv.close()
    data, doc = read_recording(rec)
    assert doc["complete"] is False and doc["lost_bytes"] == lost == final["lost_bytes"]
    assert len(data) + lost == sent == doc["byte_count"] + lost


def test_unreachable_port_keeps_trying_and_stops_cleanly():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    src = SerialSource(f"socket://127.0.0.1:{port}", backoff_min_s=0.01, backoff_max_s=0.05)
    src.start()
    try:
        wait_for(lambda: src.status()["last_error"], "a connect error")
        st = src.status()
        assert st["running"] and not st["connected"] and st["reconnects"] == 0
    finally:
        src.stop()
    assert not src.running


def test_bad_url_is_reported_not_raised():
    with SerialSource("nosuchscheme://x", backoff_min_s=0.01, backoff_max_s=0.02) as src:
        wait_for(lambda: src.status()["last_error"], "an error")
        assert not src.status()["connected"]


def test_argument_checks():
    with pytest.raises(ValueError):
        SerialSource("loop://", queue_size=0)
    with pytest.raises(ValueError):
        SerialSource("loop://", backoff_min_s=2, backoff_max_s=1)
