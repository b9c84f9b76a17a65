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
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from fusion.types import CameraObservation, ImuSample
from rig.imu import counts_to_physical
from rig.model import Rig
from sensor.frames import CameraFrame, ImuFrame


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
