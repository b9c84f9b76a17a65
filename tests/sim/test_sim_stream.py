"""The byte stream: protocol v1 framing, rates, sequence counters, clock wrap, determinism, truth."""
from __future__ import annotations

import numpy as np
import pytest

from sensor.decoder import Decoder, decode_bytes
from sensor.frames import CameraFrame, HelloFrame, ImuFrame, StatusFrame
from sim.options import NEAR_WRAP_START_T_US, SimOptions
from sim.sensor_unit import SensorUnitSim
from sim.truth import TRUTH_COLUMNS, read_truth_csv


def _by_type(frames):
    out = {ImuFrame: [], CameraFrame: [], StatusFrame: [], HelloFrame: []}
    for f in frames:
        out[type(f)].append(f)
    return out


def test_same_seed_same_bytes_other_seed_other_bytes(thesis_rig):
    opt = SimOptions(spurious_prob=0.1, drop_prob=0.01)
    a, ta = SensorUnitSim(thesis_rig, "freehand", 42, opt).generate(3.0)
    b, tb = SensorUnitSim(thesis_rig, "freehand", 42, opt).generate(3.0)
    c, _ = SensorUnitSim(thesis_rig, "freehand", 43, opt).generate(3.0)
    assert a == b and np.array_equal(ta.rows(), tb.rows())
    assert a != c
    # a shorter run is an exact prefix of a longer one
    d, _ = SensorUnitSim(thesis_rig, "freehand", 42, opt).generate(1.3)
    assert a.startswith(d) and len(d) < len(a)


def test_decodes_cleanly_at_the_nominal_rates(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "slow_linear", 1).generate(20.0)
    frames, st = decode_bytes(data)
    assert st.dropped_total == 0 and sum(st.seq_gaps.values()) == 0
    assert st.frames == {"imu": 5000, "camera": 2000, "status": 20, "hello": 4}
    ft = _by_type(frames)
    t_imu = np.array([f.t_s for f in ft[ImuFrame]])
    assert t_imu[0] == 1.0 and np.allclose(np.diff(t_imu), 0.004, atol=1e-9)
    assert np.array_equal(t_imu, truth.t_s)
    for cam in (0, 1):
        t = np.array([f.t_s for f in ft[CameraFrame] if f.camera == cam])
        assert np.allclose(np.diff(t), 0.02, atol=1e-9) and len(t) == 1000
    t0 = [f.t_us for f in ft[CameraFrame] if f.camera == 0]
    t1 = [f.t_us for f in ft[CameraFrame] if f.camera == 1]
    assert t0 == t1  # triggered together
    assert np.allclose(np.diff([f.t_s for f in ft[StatusFrame]]), 1.0)
    assert [f.t_s for f in ft[HelloFrame]] == [1.0, 6.0, 11.0, 16.0]
    h = ft[HelloFrame][0]
    assert (h.protocol, h.n_cameras, h.imu_rate_hz, h.camera_rate_hz) == (1, 2, 250, 50)
    # device-time order, and per-type seq counters that wrap 255 -> 0
    ts = [f.t_s for f in frames]
    assert ts == sorted(ts)
    seqs = [f.seq for f in ft[ImuFrame]]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0 and all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))
    cseq = [f.seq for f in ft[CameraFrame]]
    assert all((b - a) % 256 == 1 for a, b in zip(cseq, cseq[1:]))  # one counter for both cameras
    assert frames[0].type == 4 and frames[1].type == 3  # hello, status, then the samples


def test_seq_gaps_exactly_where_frames_were_dropped(thesis_rig):
    data, truth = SensorUnitSim(thesis_rig, "freehand", 7, SimOptions(drop_prob=0.03)).generate(10.0)
    frames, st = decode_bytes(data)
    lost_imu = int((~truth.imu_sent).sum())
    lost_cam = int((~truth.cam_sent).sum())
    assert lost_imu > 30 and lost_cam > 10
    assert st.seq_gaps["imu"] == lost_imu and st.seq_gaps["camera"] == lost_cam
    assert st.seq_gaps["status"] == 0 and st.dropped_total == 0
    got = np.array([f.t_s for f in frames if isinstance(f, ImuFrame)])
    assert np.array_equal(got, truth.t_s[truth.imu_sent])


def test_start_near_the_clock_wrap(thesis_rig):
    opt = SimOptions(start_t_us=NEAR_WRAP_START_T_US)
    data, truth = SensorUnitSim(thesis_rig, "static", 2, opt).generate(6.0)
    frames, st = decode_bytes(data)
    assert st.dropped_total == 0
    t = np.array([f.t_s for f in frames])
    t_us = np.array([f.t_us for f in frames])
    assert np.all(np.diff(t) >= 0) and t[0] == NEAR_WRAP_START_T_US / 1e6
    assert t[-1] > 2 ** 32 / 1e6 and t_us.max() < 2 ** 32 and t_us[-1] < 4_000_000  # wrapped on the wire
    imu_t = np.array([f.t_s for f in frames if isinstance(f, ImuFrame)])
    assert np.array_equal(imu_t, truth.t_s)  # the truth is on the unwrapped device clock too


def test_chunks_are_the_same_stream(thesis_rig):
    sim = SensorUnitSim(thesis_rig, "fast_oscillation", 3, SimOptions(drop_prob=0.02))
    data, truth = sim.generate(2.0)
    chunks = list(sim.chunks(2.0))
    assert b"".join(c[1] for c in chunks) == data
    ts = [c[0] for c in chunks]
    assert ts == sorted(ts) and len(set(ts)) == len(ts)
    rows = np.array([c[2] for c in chunks if c[2] is not None])
    assert np.array_equal(rows, truth.rows())
    dec = Decoder()
    for t_s, b, _ in chunks:  # each chunk holds whole frames of its instant
        assert all(f.t_s == t_s for f in dec.feed(b))
    # an endless run goes on past any duration
    it = sim.chunks(None)
    last = None
    for _ in range(3000):
        last = next(it)
    assert last[0] > 3.0


def test_truth_csv_matches_the_sample_format(tmp_path, thesis_rig, shared_dir):
    _, truth = SensorUnitSim(thesis_rig, "freehand", 1).generate(1.0)
    path = tmp_path / "t.csv"
    truth.to_csv(path)
    header = path.read_text().splitlines()[0]
    assert header == (shared_dir / "samples" / "freehand-20s.truth.csv").read_text().splitlines()[0]
    assert tuple(header.split(",")) == TRUTH_COLUMNS
    back = read_truth_csv(path)
    assert np.allclose(back.rows(), truth.rows(), rtol=1e-8, atol=1e-12)
    assert path.read_text().splitlines()[1].startswith("1,")


def test_live_scenario_switch(thesis_rig):
    sim = SensorUnitSim(thesis_rig, "static", 0, SimOptions(imu_noise=False, bias=False))
    rows = []
    for k, (t_s, _, row) in enumerate(sim.chunks(12.0)):
        if k == 400:
            sim.switch_scenario("fast_oscillation")
        if row is not None:
            rows.append(row)
    rows = np.array(rows)
    assert sim.scenario_name == "fast_oscillation"
    p = rows[:, 1:4]
    assert np.ptp(p[-500:] @ np.array([0.98, 0, 0.2]) / np.linalg.norm([0.98, 0, 0.2])) > 0.009  # oscillating
    assert np.abs(np.diff(p, axis=0)).max() < 0.22 * 0.004 * 1.1  # no jumps: |v| <= 0.22 m/s
    with pytest.raises(ValueError, match="valid: static"):
        sim.switch_scenario("nope")


@pytest.mark.parametrize("bad", [dict(drop_prob=1.5), dict(pixel_noise_px=-1.0), dict(pixel_quantum_px=0.01),
                                 dict(max_blobs=0), dict(start_t_us=-1), dict(cam_rate_hz=0.0),
                                 dict(accel_bias0_m_s2=(1.0, 2.0))])
def test_bad_options_are_refused(bad):
    with pytest.raises(ValueError):
        SimOptions(**bad)


def test_bad_arguments(thesis_rig):
    with pytest.raises(ValueError, match="valid: static, slow_linear"):
        SensorUnitSim(thesis_rig, "walk", 0)
    with pytest.raises(ValueError):
        SensorUnitSim(thesis_rig, "static", -1)
    with pytest.raises(ValueError):
        SensorUnitSim(thesis_rig, "static", 0).generate(-1.0)
