"""The scenario switch's handle (:class:`sim.sensor_unit.ScenarioSwitch`): from which device time the frames
show the new scenario.

The reference is physics, not the handle's own arithmetic: with noise and biases off, a Sensor Unit at rest
reports the same counts and the same blobs at every instant, so every frame stamped from ``t_new_s`` on
must equal the last frame of its kind, byte for byte; and frames the generator made before the switch
applied (it works a block ahead) still come after the request, which is why a consumer must skip by
device time and not from the moment it asked.
"""
from __future__ import annotations

import pytest
import serial

from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame, ImuFrame
from sim.options import SimOptions
from sim.pty_stream import PtyStreamer
from sim.sensor_unit import SensorUnitSim

QUIET = dict(imu_noise=False, bias=False, bias_walk=False, pixel_noise_px=0.0)


def _content(f) -> tuple:
    if isinstance(f, ImuFrame):
        return ("imu", f.gyro, f.accel)
    return (f"cam{f.camera}", tuple(sorted((b.x, b.y, b.size) for b in f.blobs)))  # unlabelled: any order


def _frames(data: bytes) -> list:
    frames, stats = decode_bytes(data)
    assert stats.dropped_total == 0
    return [f for f in frames if isinstance(f, (ImuFrame, CameraFrame))]


@pytest.mark.parametrize("opts", [
    {},  # point-sampled IMU, cameras without latency
    {"imu_sampling": "average", "cam_time_offset_s": (0.004, 0.011)},  # frames that look back before their stamp
], ids=["point", "average+latency"])
def test_every_frame_from_t_new_shows_the_new_scenario(thesis_rig, opts):
    sim = SensorUnitSim(thesis_rig, "freehand", 4, SimOptions(**QUIET, **opts))
    data, sw, t_req = bytearray(), None, None
    for t_s, b, _ in sim.chunks(9.0):
        data += b
        if sw is None and t_s >= 2.1:  # mid-block: the generator has made this block already
            sw, t_req = sim.switch_scenario("static"), t_s
            assert not sw.applied.is_set() and sw.t_new_s is None
    assert sw.applied.is_set() and not sw.abandoned and sim.scenario_name == "static"
    block = sim.options.block_s
    assert t_req <= sw.t_begin_s < t_req + block  # applied where generation was: the next block
    assert sw.t_begin_s < sw.t_motion_s <= sw.t_new_s < sw.t_motion_s + 0.012
    frames = _frames(bytes(data))
    last = {}
    for f in frames:
        last[_content(f)[0]] = _content(f)
    after = [f for f in frames if f.t_s >= sw.t_new_s]
    assert len(after) > 5 * 250  # 5 s at rest
    assert all(_content(f) == last[_content(f)[0]] for f in after)  # at rest: every frame the same
    # the hazard the handle is for: after the request, the old motion (made ahead) and the move still come
    between = [f for f in frames if t_req < f.t_s < sw.t_new_s]
    moving = [f for f in between if _content(f) != last[_content(f)[0]]]
    assert any(f.t_s < sw.t_begin_s for f in moving) and any(f.t_s > sw.t_begin_s + 0.6 for f in moving)


def test_a_reader_behind_the_simulator_sees_the_old_scenario_after_the_switch(thesis_rig):
    """Through the pty with real pyserial, the simulator producing ahead of a reader that has stopped reading:
    frames stamped long before the switch arrive after it; from ``t_new_s`` on, only the new scenario."""
    sim = SensorUnitSim(thesis_rig, "freehand", 5, SimOptions(**QUIET))
    st = PtyStreamer(sim, realtime=False, duration_s=8.0)
    with serial.Serial(st.port, 921600, timeout=0.2) as ser:
        st.start()
        got = bytearray()
        while len(got) < 20_000:
            got += ser.read(20_000 - len(got))
        # the writer waits for us: the pty's buffer is full of frames made before the switch
        sw = st.switch_scenario("static")
        n_before = len(got)
        while not st.finished.is_set() or ser.in_waiting:
            got += ser.read(max(1, ser.in_waiting))
    st.stop()
    assert st.error is None and sw.applied.is_set()
    frames = _frames(bytes(got))
    seen_before_switch = [f for f in decode_bytes(bytes(got[:n_before]))[0] if isinstance(f, ImuFrame)][-1].t_s
    late_old = [f for f in frames if seen_before_switch < f.t_s < sw.t_begin_s]
    assert late_old  # made before the switch, read after it
    last = {}
    for f in frames:
        last[_content(f)[0]] = _content(f)
    assert all(_content(f) == last[_content(f)[0]] for f in frames if f.t_s >= sw.t_new_s)


def test_a_switch_the_simulator_never_reached_is_abandoned(thesis_rig):
    sim = SensorUnitSim(thesis_rig, "freehand", 1)
    st = PtyStreamer(sim, realtime=True)  # never started: nothing generated
    sw = st.switch_scenario("static")
    st.stop()
    assert sw.applied.is_set() and sw.abandoned and sw.t_new_s is None
    assert "abandoned" in repr(sw)
