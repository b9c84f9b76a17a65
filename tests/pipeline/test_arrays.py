"""The array forms of a replay's inputs and estimates equal their object forms, value for value."""
from __future__ import annotations

import numpy as np

from fusion.types import CameraObservation, ImuSample
from pipeline import replay as rp
from pipeline.arrays import KIND_CAMERA, KIND_IMU, STATUS_BY_CODE, EstimateColumns, InputArrays
from pipeline.inputs import to_inputs
from sensor.decoder import decode_bytes
from sim.sensor_unit import SensorUnitSim


def _recording(seconds: float = 1.0):
    sim = SensorUnitSim(None, "freehand", seed=4)
    data, _ = sim.generate(seconds)
    return data, sim.rig


def test_input_arrays_round_trip_the_inputs_exactly():
    data, rig = _recording()
    inputs = to_inputs(decode_bytes(data)[0], rig)
    arr = InputArrays.from_inputs(inputs)
    n_imu = sum(isinstance(i, ImuSample) for i in inputs)
    n_cam = len(inputs) - n_imu
    assert n_imu > 200 and n_cam > 80 and len(arr) == len(inputs)
    assert arr.omega_B_rad_s.shape == (n_imu, 3) and arr.camera.shape == (n_cam,)
    assert (arr.kind == KIND_IMU).sum() == n_imu and (arr.kind == KIND_CAMERA).sum() == n_cam
    assert arr.blob_start[-1] == len(arr.uv_px) > 4 * n_cam // 2
    back = arr.to_inputs()
    for a, b in zip(inputs, back):
        assert type(a) is type(b) and a.t_s == b.t_s
        if isinstance(a, ImuSample):
            np.testing.assert_array_equal(a.omega_B_rad_s, b.omega_B_rad_s)
            np.testing.assert_array_equal(a.a_B_m_s2, b.a_B_m_s2)
        else:
            assert a.camera == b.camera
            np.testing.assert_array_equal(np.asarray(a.uv_px).reshape(-1, 2), b.uv_px)
    empty = CameraObservation(0.5, 1, np.empty((0, 2)))
    one = InputArrays.from_inputs([empty])
    assert one.blob_start.tolist() == [0, 0] and one.to_inputs()[0].uv_px.shape == (0, 2)


def test_estimate_columns_are_the_estimates_fields():
    data, rig = _recording()
    ests = rp.replay_bytes(data, rig, "riekf").estimates
    cols = EstimateColumns.from_estimates(ests)
    assert len(cols) == len(ests) > 200 and cols.n_time_offsets == 0
    for k in (0, len(ests) // 2, len(ests) - 1):
        e = ests[k]
        assert cols.t_s[k] == e.t_s and STATUS_BY_CODE[cols.status[k]] is e.status
        np.testing.assert_array_equal(cols.p_C[k], e.p_C)
        np.testing.assert_array_equal(cols.q_BC[k], e.q_BC)
        np.testing.assert_array_equal(cols.var_pose[k], np.diag(e.P_pose))
        assert cols.nis[k] == e.nis or (np.isnan(cols.nis[k]) and np.isnan(e.nis))
