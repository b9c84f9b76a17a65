"""The compiled bulk decoder (:func:`sensor.decoder.decode_arrays`, :func:`decode_bytes`) against the
streaming :class:`sensor.decoder.Decoder` (one ``feed`` then ``finish``): the same frames (every
field, ``t_s`` to the bit) and every counter, on the protocol's test vectors, on simulated
recordings, and on thousands of seeded damaged streams (bytes flipped, zeros inserted and removed,
truncations, oversize and zero-free runs, random garbage, stamps across the u32 wrap and backwards).
The kernel run as plain Python (``NUMBA_DISABLE_JIT=1``) gives what the compiled one gives."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sensor.clock import DeviceClock
from sensor.codec import encode, frame_packet
from sensor.decoder import MAX_ENCODED, decode_arrays, decode_bytes, decode_bytes_streaming
from sensor.frames import Blob, CameraFrame, HelloFrame, ImuFrame, StatusFrame

REPO = Path(__file__).resolve().parents[2]
VECTORS = json.loads((REPO.parent / "shared" / "protocol" / "vectors.json").read_text())


def _same(data: bytes, clock_state=None) -> list:
    """Assert bulk == streaming on ``data`` (frames, stats, the clock after); returns the frames."""
    c1, c2 = DeviceClock(), DeviceClock()
    if clock_state is not None:
        c1.set_state(*clock_state)
        c2.set_state(*clock_state)
    want, wst = decode_bytes_streaming(data, c1)
    got, gst = decode_bytes(data, c2)
    assert gst.to_dict() == wst.to_dict()
    assert got == want
    assert [f.t_s for f in got] == [f.t_s for f in want]  # == on the dataclass already; explicit
    assert c2.state() == c1.state()
    return got


def _random_frame(rng: np.random.Generator, seq: list, t_us: int):
    typ = int(rng.choice(4, p=[0.55, 0.3, 0.08, 0.07])) + 1
    s = seq[typ] = (seq[typ] + (1 if rng.random() < 0.95 else int(rng.integers(0, 256)))) & 0xFF
    t = t_us & 0xFFFFFFFF
    if typ == 1:
        g = tuple(int(v) for v in rng.integers(-32768, 32768, 3))
        a = tuple(int(v) for v in rng.integers(-32768, 32768, 3))
        return ImuFrame(s, t, g, a)
    if typ == 2:
        n = int(rng.integers(0, 17))
        blobs = tuple(Blob(int(rng.integers(0, 65536)) / 16, int(rng.integers(0, 65536)) / 16,
                           int(rng.integers(0, 256))) for _ in range(n))
        return CameraFrame(s, t, int(rng.integers(0, 3)), blobs)
    if typ == 3:
        return StatusFrame(s, t, int(rng.integers(0, 8)), int(rng.integers(0, 65536)))
    return HelloFrame(s, t, 1, 2, 250, 50, int(rng.integers(0, 65536)))


def _clean_stream(rng: np.random.Generator, n_frames: int) -> bytes:
    seq = [0] * 5
    t = int(rng.choice([0, 1_000_000, (1 << 32) - 30_000, int(rng.integers(0, 1 << 32))]))
    parts = []
    for _ in range(n_frames):
        r = rng.random()
        t += 4000 if r < 0.8 else (-int(rng.integers(0, 5000)) if r < 0.9 else int(rng.integers(0, 1 << 33)))
        parts.append(encode(_random_frame(rng, seq, t)))
        if rng.random() < 0.05:
            parts.append(b"\x00" * int(rng.integers(1, 3)))  # padding
    return b"".join(parts)


def _damage(rng: np.random.Generator, data: bytes) -> bytes:
    b = bytearray(data)
    kind = int(rng.integers(0, 9))
    if kind == 0 and b:  # flip bytes
        for i in rng.integers(0, len(b), int(rng.integers(1, 6))):
            b[i] ^= int(rng.integers(1, 256))
    elif kind == 1 and b:  # zeros inserted
        for i in sorted(rng.integers(0, len(b), int(rng.integers(1, 4))).tolist(), reverse=True):
            b.insert(i, 0)
    elif kind == 2:  # zeros removed (frames merge)
        b = bytearray(x for x in b if x != 0 or rng.random() < 0.7)
    elif kind == 3 and b:  # truncated at both ends
        i, j = sorted(rng.integers(0, len(b) + 1, 2).tolist())
        b = b[i:j]
    elif kind == 4:  # an oversize zero-free run somewhere, maybe at the end
        run = bytes(rng.integers(1, 256, int(rng.integers(MAX_ENCODED - 2, 2 * MAX_ENCODED)), dtype=np.uint8))
        i = int(rng.integers(0, len(b) + 1)) if rng.random() < 0.6 else len(b)
        b[i:i] = run
    elif kind == 5:  # pure garbage
        b = bytearray(rng.integers(0, 256, int(rng.integers(0, 600)), dtype=np.uint8).tobytes())
    elif kind == 6:  # zero-free garbage (no frame boundary at all)
        b = bytearray(rng.integers(1, 256, int(rng.integers(0, 700)), dtype=np.uint8).tobytes())
    elif kind == 7:  # valid CRC, wrong type or length (the type/length checks after the CRC)
        pkt = bytes(rng.integers(0, 256, int(rng.integers(0, 30)), dtype=np.uint8))
        if pkt and rng.random() < 0.7:
            pkt = bytes([int(rng.integers(1, 5))]) + pkt[1:]
        i = int(rng.integers(0, len(b) + 1))
        b[i:i] = b"\x00" + frame_packet(pkt)
    # kind 8: undamaged
    return bytes(b)


def test_protocol_vectors_frame_by_frame():
    for vec in VECTORS["frames"]:
        (f,) = _same(bytes.fromhex(vec["hex"]))
        assert f.t_us == vec["fields"]["t_us"] and f.seq == vec["fields"]["seq"]


def test_protocol_corrupted_stream():
    c = VECTORS["corrupted_stream"]
    data = bytes.fromhex(c["hex"])
    frames = _same(data)
    assert [f.seq for f in frames if isinstance(f, ImuFrame)] == c["expected_imu_seq"]
    assert decode_bytes(data)[1].dropped_total == c["expected_dropped"]
    all_frames = b"".join(bytes.fromhex(v["hex"]) for v in VECTORS["frames"])
    _same(all_frames + data + all_frames[:-3])


def test_edge_cases():
    for data in (b"", b"\x00", b"\x00" * 5, b"\x01", b"\x01\x00", b"\x02\x01\x00", b"\xff" * MAX_ENCODED,
                 b"\xff" * (MAX_ENCODED + 1), b"\xff" * (MAX_ENCODED + 1) + b"\x00",
                 b"\xff" * MAX_ENCODED + b"\x00", b"\x05\x01\x00", bytearray(b"\x01\x01\x00")):
        _same(bytes(data))
    # bytearray and memoryview inputs decode like bytes
    rec = b"".join(bytes.fromhex(v["hex"]) for v in VECTORS["frames"])
    assert decode_bytes(bytearray(rec))[0] == decode_bytes(memoryview(rec))[0] == decode_bytes(rec)[0]


def test_clock_state_carries_over():
    """A clock that has seen stamps (near the wrap) continues as the streaming decoder's does."""
    rng = np.random.default_rng(3)
    data = _clean_stream(rng, 200)
    # the last: beyond 2^53 us the seconds are Python's int / int (numpy's float division would round twice)
    for state in ((1, (1 << 32) - 5, (1 << 32) - 5), (1, 17, 5_000_000_017), (1, 0, -3), (1, 0, (1 << 53) + 7)):
        _same(data, state)
    clock = DeviceClock()
    arrays, _ = decode_arrays(data, clock)
    want = DeviceClock()
    for t in arrays.rec[:, 2].tolist():
        want.unwrap_us(t)
    assert clock.state() == want.state() and arrays.rec[-1, 3] == want.state()[2]


def test_simulated_recording():
    from sim.sensor_unit import SensorUnitSim

    data, _ = SensorUnitSim(None, "freehand", seed=4).generate(3.0)
    frames = _same(data)
    assert sum(isinstance(f, ImuFrame) for f in frames) >= 749
    _same(data[: len(data) // 2 + 7])


def test_fuzzed_streams_match_the_streaming_decoder():
    rng = np.random.default_rng(20261218)
    n_frames = n_dropped = 0
    for case in range(3000):
        data = _clean_stream(rng, int(rng.integers(0, 12)))
        for _ in range(int(rng.integers(0, 3))):
            data = _damage(rng, data)
        frames = _same(data)
        n_frames += len(frames)
        n_dropped += decode_bytes(data)[1].dropped_total
    assert n_frames > 5000 and n_dropped > 1000  # the cases exercise both sides


_NOJIT = r"""
import json, sys
import numpy as np
from sensor import _decode_kernels as dk
out = []
for h, st in json.loads(sys.stdin.read()):
    clock = np.array(st, dtype=np.int64)
    rec, blobs, stats = dk.decode_stream(np.frombuffer(bytes.fromhex(h), np.uint8), dk.crc_table(), clock)
    out.append([np.asarray(rec).tolist(), np.asarray(blobs).tolist(), np.asarray(stats).tolist(), clock.tolist()])
print(json.dumps(out))
"""


def test_kernel_without_jit_equals_compiled():
    from sensor import _decode_kernels as dk

    rng = np.random.default_rng(11)
    cases = [(v["hex"], [0, 0, 0]) for v in VECTORS["frames"]]
    cases.append((VECTORS["corrupted_stream"]["hex"], [0, 0, 0]))
    for _ in range(40):
        cases.append((_damage(rng, _clean_stream(rng, 8)).hex(), [1, (1 << 32) - 100, 7]))
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(REPO))
    res = subprocess.run([sys.executable, "-c", _NOJIT], input=json.dumps(cases), capture_output=True,
                         text=True, cwd=REPO, env=env, timeout=600, check=True)
    plain = json.loads(res.stdout)
    assert len(plain) == len(cases)
    for (h, st), (rec, blobs, stats, clock) in zip(cases, plain):
        c = np.array(st, dtype=np.int64)
        r, b, s = dk.decode_stream(np.frombuffer(bytes.fromhex(h), np.uint8), dk.crc_table(), c)
        assert r.tolist() == rec and b.tolist() == blobs and s.tolist() == stats and c.tolist() == clock


@pytest.mark.parametrize("n", [0, 1, 37])
def test_stats_layout_is_the_decoders(n):
    rng = np.random.default_rng(n)
    data = _clean_stream(rng, n) + b"\x03\x04"
    st = decode_bytes(data)[1]
    assert st.bytes_seen == len(data) and st.dropped["incomplete"] == 1
    assert st.frames_total == n and st.dropped_total == 1  # every clean frame accepted
