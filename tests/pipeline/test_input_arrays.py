"""``pipeline.inputs.input_arrays`` (bytes -> InputArrays by the compiled decoder) equals the object
path ``InputArrays.from_inputs(to_inputs(decode_bytes(...)))`` exactly (the same doubles, dtypes and
shapes), with the streaming decoder as the reference, on a simulated recording, on the independent
simulator's sample and on rigs with camera time offsets (the exposure's microsecond rounding)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.arrays import InputArrays
from pipeline.inputs import exposure_time_s, input_arrays, inputs_of, replay_inputs, round_us, to_inputs
from sensor.decoder import decode_bytes, decode_bytes_streaming
from sensor.frames import CameraFrame
from sensor.recording import read_recording

SAMPLES = Path(__file__).resolve().parents[3] / "shared" / "samples"


def _assert_same_arrays(got: InputArrays, want: InputArrays) -> None:
    for f in dataclasses.fields(InputArrays):
        a, b = getattr(got, f.name), getattr(want, f.name)
        assert a.dtype == b.dtype and a.shape == b.shape, f.name
        assert a.tobytes() == b.tobytes(), f.name  # bit for bit (also -0.0 and NaN payloads)


def _check(data: bytes, rig) -> InputArrays:
    frames, st = decode_bytes_streaming(data)
    inputs = to_inputs(frames, rig)
    got, gst = input_arrays(data, rig)
    _assert_same_arrays(got, InputArrays.from_inputs(inputs))
    assert gst.to_dict() == st.to_dict()
    # and the object forms: the array path's objects (both builders) equal the old path's
    old = to_inputs(decode_bytes(data)[0], rig)
    replayed, rst = replay_inputs(data, rig)
    assert rst.to_dict() == st.to_dict()
    for a, b, c in zip(got.to_inputs(), old, replayed, strict=True):
        assert type(a) is type(b) is type(c) and a.t_s == b.t_s == c.t_s
        assert list(vars(a)) == list(vars(b)) == list(vars(c))
        for x, y, z in zip(vars(a).values(), vars(b).values(), vars(c).values()):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(z, y)
            assert type(z) is type(y) and np.asarray(z).dtype == np.asarray(y).dtype
    fast = inputs_of(got)
    for f in fast:
        for v in vars(f).values():
            if isinstance(v, np.ndarray):
                assert not any(np.shares_memory(v, getattr(got, c.name)) for c in dataclasses.fields(got))
    return got


@pytest.fixture(scope="module")
def sim3():
    from sim.sensor_unit import SensorUnitSim

    sim = SensorUnitSim(None, "freehand", seed=4)
    data, _ = sim.generate(3.0)
    return data, sim.rig


def test_simulated_recording(sim3):
    data, rig = sim3
    got = _check(data, rig)
    assert len(got) > 900 and len(got.uv_px) > 500


def test_independent_sample(thesis_rig):
    data, _ = read_recording(SAMPLES / "freehand-20s.bin")  # no sidecar: the thesis rig (its README)
    got = _check(data, thesis_rig)
    assert len(got.omega_B_rad_s) == 5000


@pytest.mark.parametrize("offsets", [(0.02, 0.0), (0.0137, -0.0041), (1e-7, 2.5e-7)])
def test_camera_time_offsets(sim3, offsets):
    data, rig = sim3
    cams = tuple(dataclasses.replace(c, time_offset_s=o) for c, o in zip(rig.cameras, offsets))
    rig = dataclasses.replace(rig, cameras=cams)
    got = _check(data, rig)
    frames = [f for f in decode_bytes(data)[0] if isinstance(f, CameraFrame)]
    t_cam = got.t_s[got.kind == 1]
    assert t_cam.tolist() == [exposure_time_s(f, rig) for f in frames]


def test_truncated_and_damaged(sim3):
    data, rig = sim3
    b = bytearray(data[101:-13])
    for i in range(50, len(b), 997):
        b[i] ^= 0x5A
    _check(bytes(b), rig)
    _check(b"", rig)


def test_round_us_is_pythons_round():
    rng = np.random.default_rng(5)
    t = np.concatenate([
        rng.uniform(-10, 5000, 20000),
        np.round(rng.uniform(0, 300, 5000), 6) - 0.02,  # stamps minus an offset: near whole us
        (rng.integers(0, 10**9, 5000) + 0.5) / 1e6,  # decimal halves (not exact in binary)
        np.array([0.5e-6, 1.5e-6, 2.5e-6, -0.5e-6, 0.0, -0.0, 2.0**52 / 1e6, 1e300, np.inf, -np.inf]),
        np.arange(-2000, 2000) * 2.0**-21, np.arange(-200, 200) * 2.0**-7,  # exact binary; k 2^-7 s: exact halves of a us
    ])
    got = round_us(t)
    want = np.array([round(float(x), 6) for x in t])
    assert got.tobytes() == want.tobytes()
    assert np.isnan(round_us(np.array([np.nan]))).all()
