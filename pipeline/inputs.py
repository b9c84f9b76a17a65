"""Decoded wire frames -> filter inputs, through the rig (the one place this happens).

- IMU frame: raw counts -> calibrated ``ImuSample`` with :func:`rig.imu.counts_to_physical`
  (scale, ``A``, biases, g-sensitivity), at the frame's unwrapped device time ``t_s``.
- Camera frame: blob centres (pixels, OpenCV convention) -> ``CameraObservation`` at the
  frame's true exposure time ``t_s - rig.cameras[i].time_offset_s`` (``shared/rigs/README.md``:
  a frame stamped ``t`` shows the scene at ``t - time_offset_s``). This is the only place the
  offset is applied, so every filter, the optical tracker, the initialisation and the
  calibrations see the same instants; a frame whose exposure precedes IMU samples already
  applied reaches the tracker out of sequence and is fitted in by its roll-back
  (``fusion.tracker``, ``TrackerConfig.oosm_history_s``).
Status and hello frames carry no measurement (``None``).

:func:`input_arrays` is the same conversion of a whole recording's bytes in column form
(:class:`pipeline.arrays.InputArrays`): decoded in compiled code (:func:`sensor.decoder.decode_arrays`),
converted by the same vectorised functions, so every double equals the object path's.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from fusion.types import CameraObservation, ImuSample
from pipeline.arrays import KIND_CAMERA, KIND_IMU, InputArrays
from rig.imu import counts_to_physical
from rig.model import Rig
from sensor.decoder import DecoderStats, decode_arrays
from sensor.frames import BLOB_SCALE, TYPE_CAMERA, TYPE_IMU, CameraFrame, ImuFrame


def imu_sample(frame: ImuFrame, rig: Rig) -> ImuSample:
    w, a = counts_to_physical(rig.imu, np.asarray(frame.gyro, dtype=float), np.asarray(frame.accel, dtype=float))
    return ImuSample(t_s=frame.t_s, omega_B_rad_s=w, a_B_m_s2=a)


def exposure_time_s(frame: CameraFrame, rig: Rig) -> float:
    """Device time the frame's blobs were exposed: its stamp minus the camera's time offset
    (a camera index the rig lacks keeps its stamp; the tracker refuses that frame anyway).

    Rounded to the device clock's microsecond: ``2.24 - 0.02`` is ``2.2199999999999998`` in
    floating point, which would sort a frame exposed with the IMU sample at 2.22 s before it
    instead of after it (the order of the wire without latency) and change how the filter
    integrates the 4 ms before it."""
    cams = rig.cameras
    if 0 <= frame.camera < len(cams) and cams[frame.camera].time_offset_s != 0.0:
        return round(frame.t_s - cams[frame.camera].time_offset_s, 6)
    return frame.t_s


def camera_observation(frame: CameraFrame, rig: Rig) -> CameraObservation:
    return CameraObservation(t_s=exposure_time_s(frame, rig), camera=frame.camera, uv_px=frame.xy())


def to_input(frame, rig: Rig) -> ImuSample | CameraObservation | None:
    """The filter input carried by a frame, or ``None`` for status/hello frames."""
    if isinstance(frame, ImuFrame):
        return imu_sample(frame, rig)
    if isinstance(frame, CameraFrame):
        return camera_observation(frame, rig)
    return None


def to_inputs(frames: Iterable, rig: Rig) -> list[ImuSample | CameraObservation]:
    """All inputs of a frame sequence, in order; IMU conversion vectorised (for replay)."""
    frames = [f for f in frames if isinstance(f, (ImuFrame, CameraFrame))]
    imu_idx = [i for i, f in enumerate(frames) if isinstance(f, ImuFrame)]
    out: list = [None] * len(frames)
    if imu_idx:
        g = np.array([frames[i].gyro for i in imu_idx], dtype=float)
        a = np.array([frames[i].accel for i in imu_idx], dtype=float)
        w_B, a_B = counts_to_physical(rig.imu, g, a)
        for k, i in enumerate(imu_idx):
            out[i] = ImuSample(t_s=frames[i].t_s, omega_B_rad_s=w_B[k], a_B_m_s2=a_B[k])
    for i, f in enumerate(frames):
        if out[i] is None:
            out[i] = camera_observation(f, rig)
    return out


def round_us(t_s: np.ndarray) -> np.ndarray:
    """``[round(t, 6) for t in t_s]`` vectorised, the same doubles: Python rounds the exact binary value
    to 6 decimals (half to even) and returns the double nearest that decimal; ``rint(t * 1e6) / 1e6``
    is that double whenever the product's rounding error cannot move ``t * 1e6`` across a half
    (``k / 1e6`` of two exact doubles is correctly rounded). The few values within that error of a
    half, and any beyond 2^52 us, are rounded by Python itself."""
    t_s = np.asarray(t_s, dtype=float)
    y = t_s * 1e6
    out = np.rint(y) / 1e6
    with np.errstate(invalid="ignore"):  # inf - inf
        near = np.abs(np.abs(y - np.floor(y)) - 0.5) <= 4e-16 * np.abs(y) + 1e-300
    near |= ~(np.abs(y) < 2.0 ** 52)  # also inf, nan
    for i in np.flatnonzero(near).tolist():
        out[i] = round(float(t_s[i]), 6)
    return out


def exposure_times_s(camera: np.ndarray, t_s: np.ndarray, rig: Rig) -> np.ndarray:
    """:func:`exposure_time_s` of camera frames given as arrays (camera index, stamp in s)."""
    cams = rig.cameras
    out = np.array(t_s, dtype=float)
    for c, cam in enumerate(cams):
        if cam.time_offset_s != 0.0:
            sel = camera == c
            if sel.any():
                out[sel] = round_us(out[sel] - cam.time_offset_s)
    return out


def input_arrays(data: bytes, rig: Rig) -> tuple[InputArrays, DecoderStats]:
    """Every filter input of a recording's bytes in wire order, as arrays, and the decoder's counters:
    ``input_arrays(data, rig)[0].to_inputs()`` equals ``to_inputs(decode_bytes(data)[0], rig)``
    (the same doubles), the stats equal :func:`sensor.decoder.decode_bytes`'. Status and hello frames
    carry no input (counted in the stats only)."""
    dec, stats = decode_arrays(data)
    rec = dec.rec
    typ = rec[:, 0]
    rows = np.flatnonzero((typ == TYPE_IMU) | (typ == TYPE_CAMERA))
    r = rec[rows]
    is_cam = r[:, 0] == TYPE_CAMERA
    kind = np.where(is_cam, KIND_CAMERA, KIND_IMU).astype(np.int8)
    n_cam = np.cumsum(is_cam)
    index = np.where(is_cam, n_cam - 1, np.arange(len(r)) - n_cam).astype(np.int64)
    t_s = dec.t_s(rows)
    counts = r[~is_cam, 4:10].astype(float)  # gyro x y z, accel x y z
    w_B, a_B = counts_to_physical(rig.imu, counts[:, :3], counts[:, 3:])
    cam = r[is_cam]
    camera = np.ascontiguousarray(cam[:, 4])
    t_s[is_cam] = exposure_times_s(camera, t_s[is_cam], rig)
    # a camera frame's blobs are contiguous in ``blobs`` and the frames follow each other (status and
    # hello frames have none): the starts are the running sum of the counts
    blob_start = np.zeros(len(cam) + 1, np.int64)
    np.cumsum(cam[:, 5], out=blob_start[1:])
    uv_px = dec.blobs[:, :2] * (1.0 / BLOB_SCALE)
    return InputArrays(kind, t_s, index, np.ascontiguousarray(w_B).reshape(-1, 3),
                       np.ascontiguousarray(a_B).reshape(-1, 3), camera, blob_start,
                       np.ascontiguousarray(uv_px).reshape(-1, 2)), stats


_new = object.__new__


def inputs_of(arrays: InputArrays) -> list[ImuSample | CameraObservation]:
    """:meth:`InputArrays.to_inputs`, twice as fast (the same objects, value for value): each array of
    the objects is a row view of one fresh copy of the columns (none shares memory with ``arrays``;
    nothing writes into an input), and the frozen dataclasses are built without their ``__init__``
    (as :func:`fusion.types.make_estimate` does)."""
    w = list(np.array(arrays.omega_B_rad_s, dtype=float).reshape(-1, 3))
    a = list(np.array(arrays.a_B_m_s2, dtype=float).reshape(-1, 3))
    uv = np.array(arrays.uv_px, dtype=float).reshape(-1, 2)
    bs = arrays.blob_start.tolist()
    cam = arrays.camera.tolist()
    out: list[ImuSample | CameraObservation] = []
    append = out.append
    for k, t, j in zip(arrays.kind.tolist(), arrays.t_s.tolist(), arrays.index.tolist()):
        if k == KIND_IMU:
            o = _new(ImuSample)
            o.__dict__.update(t_s=t, omega_B_rad_s=w[j], a_B_m_s2=a[j])
        else:
            o = _new(CameraObservation)
            o.__dict__.update(t_s=t, camera=cam[j], uv_px=uv[bs[j]:bs[j + 1]])
        append(o)
    return out


assert tuple(ImuSample.__dataclass_fields__) == ("t_s", "omega_B_rad_s", "a_B_m_s2") and \
    tuple(CameraObservation.__dataclass_fields__) == ("t_s", "camera", "uv_px"), \
    "pipeline.inputs.inputs_of: the input types' fields changed (update inputs_of)"


def replay_inputs(data: bytes, rig: Rig) -> tuple[list[ImuSample | CameraObservation], DecoderStats]:
    """A recording's tracker inputs as objects, and the decoder's counters: :func:`input_arrays` then
    :func:`inputs_of` (the same objects as ``to_inputs(decode_bytes(data)[0], rig)``)."""
    arrays, stats = input_arrays(data, rig)
    return inputs_of(arrays), stats
