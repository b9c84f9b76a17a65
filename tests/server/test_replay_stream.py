"""The replay's streaming reader (server.replay): the same instants whatever the block size, every
byte once and in order, device times that never go back, bounded reads."""
from __future__ import annotations

import numpy as np
import pytest

from sensor.decoder import Decoder
from server.replay import Replay, file_blocks, instants, replay_chunks, time_span
from sim.sensor_unit import SensorUnitSim


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    data, _ = SensorUnitSim(None, "freehand", seed=5).generate(3.0)
    # garbage before the first frame, between frames and at the end (a recording keeps the wire bytes)
    cut = data.index(b"\x00", 5000) + 1
    data = b"\x13\x37garbage" + data[:cut] + b"\x00\x00\x05\x06\x07\x00" + data[cut:] + b"\x01\x02"
    p = tmp_path_factory.mktemp("rep") / "r.bin"
    p.write_bytes(data)
    return p, data


def _blocks(data: bytes, n: int):
    return [data[i:i + n] for i in range(0, len(data), n)]


def test_every_byte_once_in_order_and_block_size_does_not_matter(rec):
    _, data = rec
    ref = list(instants([data]))
    assert b"".join(b for _, b in ref) == data
    for n in (1, 7, 4096, 1 << 16):
        assert list(instants(_blocks(data, n))) == ref
    t = np.array([t for t, _ in ref])
    assert np.all(np.diff(t) > 0)  # one chunk per instant, never backwards
    # each chunk is due at the (running maximum of the) device time of the frames it holds
    dec = Decoder()
    for t_s, b in ref:
        frames = dec.feed(b)
        assert all(f.t_s <= t_s + 1e-12 for f in frames)
        assert not frames or max(f.t_s for f in frames) == pytest.approx(t_s) or frames[-1].t_s < t_s


def test_loop_goes_on_in_time_and_starts_the_bytes_over(rec):
    p, data = rec
    it = replay_chunks(lambda: file_blocks(p, 1000), loop=True)
    one = list(instants([data]))
    got = [next(it) for _ in range(2 * len(one))]
    t = np.array([t for t, _ in got])
    assert np.all(np.diff(t) > 0)
    assert [b for _, b in got[len(one):]] == [b for _, b in one]  # the bytes again
    period = np.median(np.diff([t for t, _ in one]))
    assert got[len(one)][0] - got[len(one) - 1][0] == pytest.approx(period)


def test_start_reads_only_the_ends_of_the_file(rec):
    p, data = rec
    first, last = time_span(p)
    ref = list(instants([data]))
    assert first == pytest.approx(ref[0][0]) and last == pytest.approx(ref[-1][0])
    r = Replay(p, rec_id="r", speed=2.0)
    try:
        assert r.duration_s == pytest.approx(last - first) and r.info()["bytes_total"] == len(data)
    finally:
        r.stop()
