"""Decoded wire frames -> filter inputs, through the rig (the one place this happens).

- IMU frame: raw counts -> calibrated ``ImuSample`` with :func:`rig.imu.counts_to_physical`
  (scale, ``A``, biases, g-sensitivity), at the frame's unwrapped device time ``t_s``.
- Camera frame: blob centres (pixels, OpenCV convention) -> ``CameraObservation``.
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


def camera_observation(frame: CameraFrame) -> CameraObservation:
    return CameraObservation(t_s=frame.t_s, camera=frame.camera, uv_px=frame.xy())


def to_input(frame, rig: Rig) -> ImuSample | CameraObservation | None:
    """The filter input carried by a frame, or ``None`` for status/hello frames."""
    if isinstance(frame, ImuFrame):
        return imu_sample(frame, rig)
    if isinstance(frame, CameraFrame):
        return camera_observation(frame)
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
            out[i] = camera_observation(f)
    return out
