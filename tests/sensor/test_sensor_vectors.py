"""Protocol v1 test vectors (shared/protocol/vectors.json), each entry read from the file."""
from __future__ import annotations

import json
from binascii import crc_hqx
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sensor.codec import crc16_ccitt_false, encode, pack
from sensor.decoder import Decoder, decode_bytes
from sensor.frames import Blob, CameraFrame, HelloFrame, ImuFrame, StatusFrame

VECTORS_PATH = Path(__file__).resolve().parents[3] / "shared" / "protocol" / "vectors.json"
VECTORS = json.loads(VECTORS_PATH.read_text())
FRAMES = VECTORS["frames"]
CORRUPT = VECTORS["corrupted_stream"]
CORRUPT_BYTES = bytes.fromhex(CORRUPT["hex"])


def frame_from_fields(f: dict):
    t = f["type"]
    if t == 1:
        return ImuFrame(f["seq"], f["t_us"], tuple(f["gyro"]), tuple(f["accel"]))
    if t == 2:
        return CameraFrame(f["seq"], f["t_us"], f["camera"], tuple(Blob(b["x"], b["y"], b["size"]) for b in f["blobs"]))
    if t == 3:
        return StatusFrame(f["seq"], f["t_us"], f["flags"], f["dropped"])
    if t == 4:
        return HelloFrame(f["seq"], f["t_us"], f["protocol"], f["n_cameras"], f["imu_rate_hz"],
                          f["camera_rate_hz"], f["firmware"])
    raise AssertionError(f"unknown type in vectors: {t}")


def fields_of(frame) -> dict:
    d = {"type": frame.type, "seq": frame.seq, "t_us": frame.t_us}
    if isinstance(frame, ImuFrame):
        d.update(gyro=list(frame.gyro), accel=list(frame.accel))
    elif isinstance(frame, CameraFrame):
        d.update(camera=frame.camera, blobs=[{"x": b.x, "y": b.y, "size": b.size} for b in frame.blobs])
    elif isinstance(frame, StatusFrame):
        d.update(flags=frame.flags, dropped=frame.dropped)
    else:
        d.update(protocol=frame.protocol, n_cameras=frame.n_cameras, imu_rate_hz=frame.imu_rate_hz,
                 camera_rate_hz=frame.camera_rate_hz, firmware=frame.firmware)
    return d


def test_crc16_check_value():
    c = VECTORS["crc16_check"]
    want = int(c["crc"], 16)
    data = c["ascii"].encode("ascii")
    assert crc16_ccitt_false(data) == want
    assert crc_hqx(data, 0xFFFF) == want  # what the decoder uses


@pytest.mark.parametrize("vec", FRAMES, ids=[v["name"] for v in FRAMES])
def test_vector_decodes_to_fields(vec):
    frames, stats = decode_bytes(bytes.fromhex(vec["hex"]))
    assert stats.dropped_total == 0
    assert len(frames) == 1
    assert fields_of(frames[0]) == vec["fields"]
    assert frames[0].t_s == vec["fields"]["t_us"] / 1e6  # first stamp taken as is, never re-based
    assert pack(frames[0]).hex() == vec["packet_hex"]


@pytest.mark.parametrize("vec", FRAMES, ids=[v["name"] for v in FRAMES])
def test_vector_fields_encode_to_hex(vec):
    frame = frame_from_fields(vec["fields"])
    assert pack(frame).hex() == vec["packet_hex"]
    assert encode(frame).hex() == vec["hex"]


def _check_corrupted(frames, stats):
    assert [pack(f).hex() for f in frames] == CORRUPT["expected_packets_hex"]
    assert [f.seq for f in frames if isinstance(f, ImuFrame)] == CORRUPT["expected_imu_seq"]
    assert stats.dropped_total == CORRUPT["expected_dropped"]
    assert stats.bytes_seen == len(CORRUPT_BYTES)


def test_corrupted_stream_whole():
    _check_corrupted(*decode_bytes(CORRUPT_BYTES))


def test_corrupted_stream_byte_by_byte():
    dec = Decoder()
    frames = []
    for b in CORRUPT_BYTES:
        frames += dec.feed(bytes([b]))
    frames += dec.finish()
    _check_corrupted(frames, dec.stats)


@settings(max_examples=150, deadline=None)
@given(cuts=st.lists(st.integers(0, len(CORRUPT_BYTES)), max_size=40))
def test_corrupted_stream_random_chunks(cuts):
    bounds = [0, *sorted(cuts), len(CORRUPT_BYTES)]
    dec = Decoder()
    frames = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        frames += dec.feed(CORRUPT_BYTES[a:b])
    frames += dec.finish()
    _check_corrupted(frames, dec.stats)
    assert dec.stats.to_dict() == decode_bytes(CORRUPT_BYTES)[1].to_dict()
