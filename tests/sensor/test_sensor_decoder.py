"""Decoder robustness, counters, sequence gaps, bounded memory, chunking invariance."""
from __future__ import annotations

import random
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sensor.codec import CobsError, cobs_decode, cobs_encode, crc16_ccitt_false, encode, frame_packet, pack
from sensor.decoder import MAX_ENCODED, Decoder, DecoderStats, cobs_decode_fast, decode_bytes
from sensor.frames import Blob, CameraFrame, HelloFrame, ImuFrame, StatusFrame


def imu(seq, t_us=1_000_000, g=(1, 2, 3), a=(4, 5, 6)):
    return ImuFrame(seq & 0xFF, t_us, g, a)


def cam(seq, camera=0, t_us=1_000_000, n=4):
    return CameraFrame(seq & 0xFF, t_us, camera, tuple(Blob(10.0 + k, 20.5 + k, k) for k in range(n)))


def stream_frames(n=60, seed=0):
    """A plausible stream: IMU every 4 ms, both cameras every 20 ms, status and hello now and then."""
    rng = random.Random(seed)
    out = []
    s = {"imu": 0, "cam": 0, "status": 0}
    out.append(HelloFrame(0, 1_000_000, 1, 2, 250, 50, 7))
    for k in range(n):
        t = 1_000_000 + 4000 * k
        out.append(imu(s["imu"], t, tuple(rng.randint(-8192, 8191) for _ in range(3)),
                       tuple(rng.randint(-8192, 8191) for _ in range(3))))
        s["imu"] += 1
        if k % 5 == 0:
            for c in (0, 1):
                out.append(cam(s["cam"], c, t, n=rng.randint(0, 5)))
                s["cam"] += 1
        if k % 25 == 0:
            out.append(StatusFrame(s["status"] & 0xFF, t, 0, 0))
            s["status"] += 1
    return out


FRAMES = stream_frames()
WIRES = [encode(f) for f in FRAMES]
STREAM = b"".join(WIRES)


def run_counts(data: bytes) -> int:
    """Runs the contract says the decoder sees: one per 0x00, plus a non-empty tail."""
    return data.count(0) + (1 if data and data[-1] != 0 else 0)


def packets(frames):
    return [pack(f) for f in frames]


# -- COBS -------------------------------------------------------------------------------------

@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_fast_cobs_matches_reference_codec(data):
    enc = cobs_encode(data)
    assert 0 not in enc
    assert cobs_decode_fast(enc) == data == cobs_decode(enc)


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=300).map(lambda b: b.replace(b"\x00", b"\x01")))
def test_fast_cobs_agrees_with_reference_on_garbage(enc):
    try:
        ref = cobs_decode(enc)
    except CobsError:
        ref = None
    assert cobs_decode_fast(enc) == ref


# -- valid streams ----------------------------------------------------------------------------

def test_stream_roundtrip_and_counters():
    frames, stats = decode_bytes(STREAM)
    assert packets(frames) == packets(FRAMES)
    assert stats.dropped_total == 0
    assert stats.frames == {
        "imu": sum(isinstance(f, ImuFrame) for f in FRAMES),
        "camera": sum(isinstance(f, CameraFrame) for f in FRAMES),
        "status": sum(isinstance(f, StatusFrame) for f in FRAMES),
        "hello": 1,
    }
    assert stats.seq_gaps == {"imu": 0, "camera": 0, "status": 0, "hello": 0}
    assert stats.bytes_seen == len(STREAM)
    assert all(f.t_s == f.t_us / 1e6 for f in frames)
    d = stats.to_dict()
    assert d["frames_total"] == len(FRAMES) and d["dropped_total"] == 0


def test_empty_camera_frame_is_valid_and_padding_is_not_an_error():
    data = b"\x00\x00" + encode(cam(3, n=0)) + b"\x00\x00\x00" + encode(cam(4, n=16))
    frames, stats = decode_bytes(data)
    assert [len(f.blobs) for f in frames] == [0, 16]
    assert stats.dropped_total == 0
    assert stats.padding == 5


@pytest.mark.parametrize("packet, reason", [
    (struct.pack("<BBIBB", 2, 0, 0, 0, 1), "bad_length"),                      # n = 1 but no blob bytes
    (struct.pack("<BBIBB", 2, 0, 0, 0, 0) + b"\x01" * 5, "bad_length"),        # n = 0 but 5 extra bytes
    (struct.pack("<BBIBB", 2, 0, 0, 0, 17) + b"\x01" * 85, "bad_length"),      # n = 17 > 16, length fits n
    (struct.pack("<BBIBB", 2, 0, 0, 0, 0)[:7], "bad_length"),                  # camera head cut short
    (pack(imu(0))[:-1], "bad_length"),                                         # IMU one byte short
    (pack(imu(0)) + b"\x00", "bad_length"),                                    # IMU one byte long
    (pack(StatusFrame(0, 0, 0, 0)) + b"\x01", "bad_length"),
    (pack(HelloFrame(0, 0, 1, 2, 250, 50, 1))[:-2], "bad_length"),
    (b"", "bad_length"),                                                       # an empty packet with its CRC
    (b"\x05" + bytes(17), "unknown_type"),
    (b"\x00" + bytes(17), "unknown_type"),
])
def test_damaged_packet_is_dropped_with_reason_and_the_next_frame_survives(packet, reason):
    good = encode(imu(9))
    frames, stats = decode_bytes(frame_packet(packet) + good)
    assert packets(frames) == [pack(imu(9))]
    assert stats.dropped[reason] == 1 and stats.dropped_total == 1


def test_crc_and_cobs_failures():
    w = bytearray(encode(imu(1)))
    w[5] ^= 0x10  # payload bit flip: still valid COBS
    frames, stats = decode_bytes(bytes(w))
    assert frames == [] and stats.dropped["crc"] == 1 and stats.dropped_total == 1
    # code byte pointing past the end of the run
    frames, stats = decode_bytes(b"\x09\x01\x02\x00" + encode(imu(2)))
    assert stats.dropped["cobs"] == 1 and packets(frames) == [pack(imu(2))]
    # runs too short to hold a CRC
    frames, stats = decode_bytes(b"\x01\x00\x02\x07\x00")
    assert stats.dropped["crc"] == 2 and stats.dropped_total == 2


def test_incomplete_tail_only_at_finish():
    data = STREAM + WIRES[1][:7]
    dec = Decoder()
    frames = dec.feed(data)
    assert dec.stats.dropped["incomplete"] == 0 and dec.pending == 7
    assert dec.finish() == []
    assert dec.stats.dropped["incomplete"] == 1 and dec.pending == 0
    assert packets(frames) == packets(FRAMES)
    # a live receiver waits for the rest
    dec = Decoder()
    frames = dec.feed(WIRES[1][:7]) + dec.feed(WIRES[1][7:])
    assert packets(frames) == [pack(FRAMES[1])]


def test_reset_counts_partial_and_forgets_seq():
    dec = Decoder()
    dec.feed(encode(imu(10)) + encode(imu(11))[:5])
    dec.reset()
    assert dec.stats.dropped["incomplete"] == 1
    out = dec.feed(encode(imu(200)))  # seq jump across a reconnect is not a gap
    assert [f.seq for f in out] == [200] and dec.stats.seq_gaps["imu"] == 0
    dec.feed(encode(imu(202)))
    assert dec.stats.seq_gaps["imu"] == 1


def test_garbage_without_zero_keeps_memory_bounded():
    rng = random.Random(1)
    dec = Decoder()
    for _ in range(500):
        dec.feed(bytes(rng.randint(1, 255) for _ in range(97)))
        assert dec.pending <= MAX_ENCODED
    assert dec.stats.dropped["bad_length"] == 1 == dec.stats.dropped_total  # one oversize run, counted once
    out = dec.feed(b"\x00" + encode(imu(3)))   # the end of the garbage run, then a good frame
    assert packets(out) == [pack(imu(3))]
    dec.finish()
    assert dec.stats.dropped_total == 1


def test_oversize_run_byte_by_byte_equals_whole():
    data = encode(imu(1)) + bytes(range(1, 256)) * 3 + b"\x00" + encode(imu(2)) + b"\x07" * 300
    whole = decode_bytes(data)
    dec = Decoder()
    frames = []
    for b in data:
        frames += dec.feed(bytes([b]))
    frames += dec.finish()
    assert packets(frames) == packets(whole[0]) == [pack(imu(1)), pack(imu(2))]
    assert dec.stats.to_dict() == whole[1].to_dict()
    assert whole[1].dropped["bad_length"] == 2 and whole[1].dropped["incomplete"] == 0


def test_largest_legal_encoding_is_not_oversize():
    # a 255-byte packet of non-zero bytes encodes to MAX_ENCODED bytes: it must reach the type check
    packet = b"\x09" + b"\x01" * 254
    wire = frame_packet(packet)
    assert len(wire) - 1 <= MAX_ENCODED
    _, stats = decode_bytes(wire)
    assert stats.dropped["unknown_type"] == 1


# -- sequence gaps ----------------------------------------------------------------------------

def test_seq_gaps_with_wrap():
    seqs = [250, 251, 252, 253, 254, 255, 0, 1, 2]
    _, stats = decode_bytes(b"".join(encode(imu(s)) for s in seqs))
    assert stats.seq_gaps["imu"] == 0
    seqs = [253, 254, 1, 2, 5]  # missing 255, 0 across the wrap, then 3, 4
    _, stats = decode_bytes(b"".join(encode(imu(s)) for s in seqs))
    assert stats.seq_gaps["imu"] == 4


def test_seq_is_per_type_and_cameras_share_one_counter():
    data = b"".join(encode(f) for f in [
        imu(0), cam(10, camera=0), cam(11, camera=1), imu(1), StatusFrame(40, 0, 0, 0),
        cam(12, camera=0), cam(14, camera=1),  # camera packet 13 lost (whichever camera it was)
        imu(2), StatusFrame(41, 0, 0, 0),
    ])
    frames, stats = decode_bytes(data)
    assert stats.seq_gaps == {"imu": 0, "camera": 1, "status": 0, "hello": 0}
    assert stats.frames == {"imu": 3, "camera": 4, "status": 2, "hello": 0}


def test_seq_gap_counted_after_a_dropped_frame():
    w = [bytearray(encode(imu(s))) for s in range(6)]
    w[3][4] ^= 0x01
    frames, stats = decode_bytes(b"".join(bytes(x) for x in w))
    assert [f.seq for f in frames] == [0, 1, 2, 4, 5]
    assert stats.seq_gaps["imu"] == 1 and stats.dropped["crc"] == 1


# -- never raise; recovery; chunking invariance -----------------------------------------------

def _decode_chunked(data: bytes, cuts: list[int]):
    bounds = [0, *sorted(c % (len(data) + 1) for c in cuts), len(data)]
    dec = Decoder()
    frames = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        frames += dec.feed(data[a:b])
    frames += dec.finish()
    return frames, dec.stats


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=2000), cuts=st.lists(st.integers(0, 4000), max_size=30))
def test_random_bytes_never_raise_and_every_run_is_accounted(data, cuts):
    frames, stats = _decode_chunked(data, cuts)
    whole_frames, whole = decode_bytes(data)
    assert stats.to_dict() == whole.to_dict()
    assert packets(frames) == packets(whole_frames)
    assert stats.frames_total + stats.dropped_total + stats.padding == run_counts(data)
    assert stats.bytes_seen == len(data)


@st.composite
def damaged_streams(draw):
    """The valid stream with some frames replaced by damaged versions; returns (bytes, expected packets)."""
    damaged = draw(st.sets(st.integers(0, len(WIRES) - 1), max_size=8))
    garbage_head = draw(st.binary(max_size=40))
    parts = [garbage_head]
    expected = []
    prev_ok = not garbage_head or garbage_head.endswith(b"\x00")
    for i, w in enumerate(WIRES):
        if i in damaged:
            kind = draw(st.sampled_from(["flip", "truncate", "insert", "garbage"]))
            b = bytearray(w)
            if kind == "flip":
                pos = draw(st.integers(0, len(b) - 2))
                b[pos] ^= 1 << draw(st.integers(0, 7))
            elif kind == "truncate":
                b = b[:draw(st.integers(0, len(b) - 1))]
            elif kind == "insert":
                pos = draw(st.integers(0, len(b) - 1))
                b[pos:pos] = draw(st.binary(min_size=1, max_size=10))
            else:
                b = bytearray(draw(st.binary(max_size=300)))
            parts.append(bytes(b))
            prev_ok = bytes(b).endswith(b"\x00")  # else the next frame merges with the damage
        else:
            parts.append(w)
            if prev_ok:
                expected.append(pack(FRAMES[i]))
            prev_ok = True
    return b"".join(parts), expected


def is_subsequence(sub, seq):
    it = iter(seq)
    return all(any(x == y for y in it) for x in sub)


@settings(max_examples=200, deadline=None)
@given(stream=damaged_streams(), cuts=st.lists(st.integers(0, 10_000), max_size=20))
def test_damaged_stream_never_raises_and_intact_frames_are_recovered(stream, cuts):
    data, expected = stream
    frames, stats = _decode_chunked(data, cuts)
    got = packets(frames)
    assert is_subsequence(expected, got)
    assert stats.frames_total + stats.dropped_total + stats.padding == run_counts(data)


def test_feed_rejects_non_bytes_clearly():
    with pytest.raises(TypeError):
        Decoder().feed(12)  # a caller's bug, not wire input


def test_stats_to_dict_is_plain():
    d = DecoderStats().to_dict()
    assert set(d) == {"bytes_seen", "frames", "frames_total", "dropped", "dropped_total", "seq_gaps", "padding"}
    assert set(d["dropped"]) == {"cobs", "crc", "unknown_type", "bad_length", "incomplete"}
    assert crc16_ccitt_false(b"") == 0xFFFF
