"""Camera latency: every filter and the optical tracker correct a frame at its exposure time.

The simulator's frames stamped ``t`` show the scene at ``t - offset`` (its convention is tested
against first principles in tests/sim/test_sim_cameras.py). With the rig's
``cameras[i].time_offset_s`` equal to that offset, ``pipeline.inputs`` moves each frame back to its
exposure, every frame then reaches the tracker out of sequence and the roll-back fits it in: the
error must come back to that of a recording without latency, while the same recording replayed
without the offset is clearly worse.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fusion.tracker import Tracker, TrackerConfig
from fusion.types import ImuSample
from pipeline.inputs import to_inputs
from pipeline.replay import replay_bytes
from sensor.decoder import decode_bytes
from sim.options import SimOptions
from sim.sensor_unit import SensorUnitSim


def with_offsets(rig, offsets):
    offsets = offsets if isinstance(offsets, tuple) else (offsets,) * len(rig.cameras)
    return replace(rig, cameras=tuple(replace(c, time_offset_s=d) for c, d in zip(rig.cameras, offsets)))


def _rmse_mm(res, truth, skip_s=1.5):
    t = np.array([e.t_s for e in res.estimates])
    p = np.array([e.p_C for e in res.estimates])
    k = (t > truth.t_s[0] + skip_s) & np.all(np.isfinite(p), axis=1)
    pt, _ = truth.interp(t[k])
    return float(np.sqrt(np.mean(np.sum((p[k] - pt) ** 2, axis=1)))) * 1e3


@pytest.fixture(scope="module")
def recordings(thesis_rig):
    """fast_oscillation (1 cm at 7.1 Hz, 0.22 m/s peak): 20 ms of latency moves the markers ~4 mm."""
    def sim(td):
        return SensorUnitSim(thesis_rig, "fast_oscillation", 11, SimOptions(cam_time_offset_s=td)).generate(4.0)
    return {0.0: sim(0.0), 0.02: sim(0.02), (0.0, 0.012): sim((0.0, 0.012))}


@pytest.mark.parametrize("filter_name", ["riekf", "riekf-indirect"])
def test_late_frames_end_where_in_order_processing_ends(thesis_rig, recordings, filter_name):
    """First principles of the roll-back: feeding the shifted frames in wire order (each arrives
    20 ms after its exposure, out of sequence) must end in the same state as feeding the same
    inputs sorted by device time (nothing late). Both runs share an in-order first second (the
    initialisation's static check looks at the IMU samples at hand, which differ when the first
    exposure arrives late); fixed pixel noise (the adaptive estimate updates at other moments when
    the order differs)."""
    data, _ = recordings[0.02]
    rig = with_offsets(thesis_rig, 0.02)
    inputs = to_inputs(decode_bytes(data)[0], rig)
    cams = [i for i in inputs if not isinstance(i, ImuSample)]
    assert all(abs(c.t_s - round(c.t_s / 0.02) * 0.02) < 1e-9 for c in cams)  # stamps minus 20 ms: same grid
    t0 = inputs[0].t_s + 1.0

    def in_order(items):
        return sorted(items, key=lambda i: (i.t_s, not isinstance(i, ImuSample)))
    prefix = in_order([i for i in inputs if i.t_s < t0])
    wire = [i for i in inputs if i.t_s >= t0]
    assert in_order(wire) != wire
    cfg = TrackerConfig(adaptive_pixel_noise=False)
    ends = []
    for seq in (prefix + wire, prefix + in_order(wire)):
        tr = Tracker(rig, filter_name, config=cfg)
        for i in seq:
            tr.step(i)
        ends.append((tr.filter.state, tr.filter.P.copy(), tr.health()))
    (x1, P1, h1), (x2, P2, h2) = ends
    n_late = sum(1 for i in wire if not isinstance(i, ImuSample))
    assert h1["out_of_sequence_applied"] >= 0.9 * n_late / (2 if filter_name == "riekf-indirect" else 1)
    assert h2["out_of_sequence_applied"] == 0 and h1["corrections"] == h2["corrections"]
    for a, b in ((x1.p_C, x2.p_C), (x1.q_BC, x2.q_BC), (x1.v_C, x2.v_C), (x1.a_b_B_m_s2, x2.a_b_B_m_s2)):
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12)
    assert np.allclose(P1, P2, rtol=1e-7, atol=1e-16)


@pytest.mark.parametrize("filter_name", ["riekf", "riekf-indirect", "optical"])
def test_offset_compensated_like_no_latency(thesis_rig, recordings, filter_name):
    if filter_name == "optical":  # ~10 ms per exposure: 2 s suffice, the optical tracker needs no convergence
        (data0, truth0), (data, truth) = (SensorUnitSim(thesis_rig, "fast_oscillation", 11, SimOptions(
            cam_time_offset_s=td)).generate(2.0) for td in (0.0, 0.02))
        skip = 0.5
    else:
        (data0, truth0), (data, truth), skip = recordings[0.0], recordings[0.02], 1.5
    ref = _rmse_mm(replay_bytes(data0, thesis_rig, filter_name), truth0, skip)
    res = replay_bytes(data, with_offsets(thesis_rig, 0.02), filter_name)
    comp = _rmse_mm(res, truth, skip)
    unc = _rmse_mm(replay_bytes(data, thesis_rig, filter_name), truth, skip)
    assert res.health["status"] == "tracking"
    assert res.health["out_of_sequence_dropped"] == 0
    if filter_name != "optical":  # every frame was late and fitted in by the roll-back
        n_late = res.health["out_of_sequence_applied"]
        per_exposure = 2 if filter_name == "riekf" else 1
        assert n_late >= per_exposure * 0.9 * 4.0 * thesis_rig.camera_rate_hz
    else:  # the optical tracker's poses carry the exposure time, 20 ms before the stamps
        t = np.array([e.t_s for e in res.estimates])
        stamps = np.round((t + 0.02) / 0.02) * 0.02
        assert np.allclose(t, stamps - 0.02, atol=1e-9) and np.allclose(np.diff(t), 0.02)
    # The 250 Hz output with a compensated latency still carries 20 ms less vision than without
    # latency (a frame arrives 20 ms after its exposure; the IMU extrapolates meanwhile): a little
    # worse, never like the uncompensated replay.
    assert comp < 1.5 * ref + 0.02, (comp, ref)
    assert unc > 2.0 * comp, (unc, comp)


def test_per_camera_offsets(thesis_rig, recordings):
    """Cameras with different latencies: the direct filter corrects each at its own exposure (and
    the initialisation still pairs the frames of one trigger for its stereo start)."""
    data0, truth0 = recordings[0.0]
    data, truth = recordings[(0.0, 0.012)]
    ref = _rmse_mm(replay_bytes(data0, thesis_rig, "riekf"), truth0)
    res = replay_bytes(data, with_offsets(thesis_rig, (0.0, 0.012)), "riekf")
    comp = _rmse_mm(res, truth)
    unc = _rmse_mm(replay_bytes(data, thesis_rig, "riekf"), truth)
    assert comp < 1.5 * ref + 0.02 and unc > 1.5 * comp, (ref, comp, unc)
    # the camera clock still measures the 50 Hz trigger: camera 1's frame, moved 12 ms back, arrives after
    # camera 0's of the same trigger and is the same instant (it restarted the clock on every frame)
    cam = res.health["rates"]["camera"]
    assert cam["interval_s"] == pytest.approx(0.02, abs=1e-6), cam


def test_history_covers_fifty_ms(thesis_rig):
    """``oosm_history_s`` reaches far enough back for a 50 ms latency: no frame dropped, and the
    track survives its start (the next frames are exposed 50 ms before they arrive; at most one
    restart while the pixel noise is still the rig's 10.6 px tuning and the first velocity poor)."""
    data, truth = SensorUnitSim(thesis_rig, "freehand", 4, SimOptions(cam_time_offset_s=0.05)).generate(3.0)
    res = replay_bytes(data, with_offsets(thesis_rig, 0.05), "riekf")
    h = res.health
    assert h["out_of_sequence_dropped"] == 0 and h["status"] == "tracking" and h["losses"] <= 1
    assert h["out_of_sequence_applied"] > 280 and h["corrections"] > 280
    assert _rmse_mm(res, truth) < 1.5


def test_negative_offset_waits_for_the_imu(thesis_rig, recordings):
    """A frame stamped BEFORE its exposure (negative offset, e.g. stamped at the trigger): it is exposed
    after the latest IMU sample; the tracker holds it until the IMU has caught up instead of
    propagating past samples that the filter would then ignore as out of order."""
    data0, truth0 = recordings[0.0]
    data, truth = SensorUnitSim(thesis_rig, "fast_oscillation", 11, SimOptions(cam_time_offset_s=-0.008)).generate(4.0)
    res = replay_bytes(data, with_offsets(thesis_rig, -0.008), "riekf")
    h = res.health
    # (without the hold: 201 of 1000 samples ignored; with it only the two between the stamp and the exposure
    # of the frame the track starts from)
    assert h["status"] == "tracking" and h["filter_out_of_order"] <= 2 and h["out_of_sequence_dropped"] == 0
    assert len(res.estimates) >= 0.95 * 4.0 * thesis_rig.imu.rate_hz  # no IMU sample lost
    ref = _rmse_mm(replay_bytes(data0, thesis_rig, "riekf"), truth0)
    assert _rmse_mm(res, truth) < 1.25 * ref + 0.02
    assert _rmse_mm(replay_bytes(data, thesis_rig, "riekf"), truth) > 2.0 * ref  # uncompensated


def test_latency_just_above_a_frame_interval(thesis_rig, recordings):
    """20.05 ms: each frame is exposed just before the stamp of the frame before it, i.e. just before the
    snapshot at the end of the previous re-application. The roll-back must still reach back only the
    latency plus a few IMU samples (it grew to the whole history frame after frame: a replay without
    end), and the result is that of the 20 ms compensation."""
    from fusion import rollback

    data, truth = recordings[0.02]
    lengths: list[int] = []
    rewind = rollback.Rollback.rewind

    def counting(self, late, tol_s):  # the real rewind; only the lengths are noted
        out = rewind(self, late, tol_s)
        if out is not None:
            lengths.append(len(out[1]))
        return out

    mp = pytest.MonkeyPatch()
    mp.setattr(rollback.Rollback, "rewind", counting)
    try:
        res = replay_bytes(data, with_offsets(thesis_rig, 0.02005), "riekf")
    finally:
        mp.undo()
    h = res.health
    assert h["status"] == "tracking" and h["out_of_sequence_dropped"] == 0 and len(lengths) > 150
    assert max(lengths) <= 20, max(lengths)  # ~6 IMU samples of latency, 5 between snapshots, the frames among them
    ref = _rmse_mm(replay_bytes(data, with_offsets(thesis_rig, 0.02), "riekf"), truth)
    assert _rmse_mm(res, truth) < 1.1 * ref + 0.02
