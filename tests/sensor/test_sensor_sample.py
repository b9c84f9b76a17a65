"""The shared sample from an independent simulator decodes cleanly on the contract's clock."""
from __future__ import annotations

import numpy as np
import pytest

from sensor.decoder import Decoder, decode_bytes
from sensor.frames import CameraFrame, HelloFrame, ImuFrame


@pytest.fixture(scope="module")
def sample(shared_dir):
    data = (shared_dir / "samples" / "freehand-20s.bin").read_bytes()
    return data, *decode_bytes(data)


@pytest.fixture(scope="module")
def truth_t_s(shared_dir):
    path = shared_dir / "samples" / "freehand-20s.truth.csv"
    with path.open() as f:
        header = f.readline().strip().split(",")
        assert header[0] == "t_s"
        return np.array([float(line.split(",", 1)[0]) for line in f])


def test_sample_has_no_drops_or_gaps(sample):
    data, frames, stats = sample
    assert stats.dropped_total == 0
    assert all(v == 0 for v in stats.seq_gaps.values())
    assert stats.bytes_seen == len(data)
    assert stats.frames["imu"] > 0 and stats.frames["camera"] > 0


def test_sample_rates_on_the_device_clock(sample):
    _, frames, _ = sample
    t_imu = np.array([f.t_s for f in frames if isinstance(f, ImuFrame)])
    assert np.all(np.diff(t_imu) > 0)
    assert np.allclose(np.diff(t_imu), 1 / 250, atol=2e-6)
    assert (len(t_imu) - 1) / (t_imu[-1] - t_imu[0]) == pytest.approx(250, rel=1e-6)
    cams = {}
    for f in frames:
        if isinstance(f, CameraFrame):
            cams.setdefault(f.camera, []).append(f.t_s)
    assert sorted(cams) == [0, 1]
    for t in cams.values():
        t = np.array(t)
        assert np.allclose(np.diff(t), 1 / 50, atol=2e-6)
    hello = [f for f in frames if isinstance(f, HelloFrame)]
    assert hello and hello[0].imu_rate_hz == 250 and hello[0].camera_rate_hz == 50 and hello[0].n_cameras == 2


def test_sample_imu_times_equal_truth_csv(sample, truth_t_s):
    _, frames, _ = sample
    t_imu = np.array([f.t_s for f in frames if isinstance(f, ImuFrame)])
    assert t_imu[0] == truth_t_s[0] == 1.0
    assert len(t_imu) == len(truth_t_s)
    assert np.allclose(t_imu, truth_t_s, rtol=0, atol=1e-9)


def test_sample_seq_counters_increment_per_type(sample):
    _, frames, _ = sample
    for typ in (ImuFrame, CameraFrame):
        seqs = np.array([f.seq for f in frames if isinstance(f, typ)])
        assert np.all((np.diff(seqs) % 256) == 1)


def test_sample_in_odd_chunks_equals_whole(sample):
    data, frames, stats = sample
    dec = Decoder()
    out = []
    i, step = 0, 1
    while i < len(data):
        out += dec.feed(data[i:i + step])
        i += step
        step = step * 7 % 1001 + 1
    out += dec.finish()
    assert out == frames
    assert dec.stats.to_dict() == stats.to_dict()
