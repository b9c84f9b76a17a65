"""End to end without hardware: the simulator on a pty, read by the serial source like a device,
recorded; the recording decodes to exactly the frames the simulator writes for the same seed."""
import time

from rig.io import rig_to_dict
from sensor.decoder import decode_bytes
from sensor.recording import read_recording
from sensor.serial_source import SerialSource
from sim.options import SimOptions
from sim.pty_stream import PtyStreamer
from sim.sensor_unit import SensorUnitSim


def _wait(cond, timeout_s=20.0):
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError("timed out")
        time.sleep(0.01)


def _key(f):
    d = dict(vars(f))
    d.pop("t_s", None)
    return (type(f).__name__, tuple(sorted((k, str(v)) for k, v in d.items())), round(f.t_s, 6))


def test_live_pty_recording_equals_simulator_file(thesis_rig, tmp_path):
    duration = 2.0
    opts = SimOptions(spurious_prob=0.2)
    expected, _ = SensorUnitSim(thesis_rig, "freehand", 11, opts).generate(duration)
    streamer = PtyStreamer(SensorUnitSim(thesis_rig, "freehand", 11, opts), realtime=True, duration_s=duration)
    src = SerialSource(streamer.port)
    rec = tmp_path / "live.bin"
    try:
        src.start()
        _wait(lambda: src.status()["connected"])
        src.start_recording(rec, rig_to_dict(thesis_rig))
        streamer.start()
        _wait(lambda: streamer.finished)
        _wait(lambda: src.status()["bytes"] >= len(expected))
        side = src.stop_recording()
    finally:
        src.stop()
        streamer.stop()
    data, sidecar = read_recording(rec)
    assert sidecar["complete"] and sidecar["byte_count"] == len(data) == side["byte_count"]
    assert data == expected  # the wire bytes themselves
    live, st_live = decode_bytes(data)
    ref, st_ref = decode_bytes(expected)
    assert st_live.dropped_total == 0 and st_live.to_dict()["frames"] == st_ref.to_dict()["frames"]
    assert [_key(f) for f in live] == [_key(f) for f in ref]
