"""A live session through a pseudo-terminal, read with pyserial like a real port."""
from __future__ import annotations

import os
import threading
import time

import pytest
import serial

from sensor.decoder import decode_bytes
from sim.pty_stream import PtyStreamer
from sim.sensor_unit import SensorUnitSim


def _fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def _read_all(ser, streamer, limit_s=30.0) -> bytes:
    buf = bytearray()
    t_end = time.monotonic() + limit_s  # a guard against hanging, not a timing assertion
    while time.monotonic() < t_end:
        chunk = ser.read(4096)
        buf += chunk
        if streamer.finished.is_set() and not chunk and ser.in_waiting == 0:
            break
    return bytes(buf)


def test_realtime_pty_stream_equals_generate(thesis_rig):
    fds, threads = _fds(), threading.active_count()
    sim = SensorUnitSim(thesis_rig, "freehand", 9)
    st = PtyStreamer(sim, realtime=True, duration_s=2.0)
    try:
        with serial.Serial(st.port, 921600, timeout=0.2) as ser:
            t0 = time.monotonic()
            st.start()
            got = _read_all(ser, st)
            elapsed = time.monotonic() - t0
    finally:
        st.stop()
    assert st.error is None
    ref, _ = SensorUnitSim(thesis_rig, "freehand", 9).generate(2.0)
    assert got == ref  # byte for byte: raw mode, nothing translated or lost
    frames, stats = decode_bytes(got)
    assert stats.dropped_total == 0 and stats.frames["imu"] == 500
    assert elapsed > 1.5  # paced (a lower bound only: the machine may be slow, never fast)
    assert st.dropped_bytes == 0 and st.bytes_written == len(ref)
    assert threading.active_count() == threads and _fds() == fds  # nothing left behind


def test_switch_scenario_through_the_streamer(thesis_rig):
    sim = SensorUnitSim(thesis_rig, "static", 1)
    st = PtyStreamer(sim, realtime=False, duration_s=3.0)
    with serial.Serial(st.port, 921600, timeout=0.2) as ser:
        st.switch_scenario("tumbling")  # before the run starts: applied at its first block
        with pytest.raises(ValueError):
            st.switch_scenario("nope")
        st.start()
        got = _read_all(ser, st)
    st.stop()
    st.stop()  # idempotent
    assert sim.scenario_name == "tumbling"
    frames, stats = decode_bytes(got)
    assert stats.dropped_total == 0 and stats.frames["imu"] == 750


def test_plain_chunks_and_stop_midway(thesis_rig):
    fds = _fds()
    chunks = SensorUnitSim(thesis_rig, "static", 1).chunks(None)  # endless
    st = PtyStreamer(chunks, realtime=True).start()
    with serial.Serial(st.port, 921600, timeout=0.2) as ser:
        data = ser.read(2000)
    st.stop()
    assert len(data) > 0 and not st.running
    with pytest.raises(TypeError):
        st.switch_scenario("static")
    with pytest.raises(RuntimeError):
        st.start()
    assert _fds() == fds
