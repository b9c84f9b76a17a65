"""pipeline.inputs: the rig's camera time offset moves each frame to its exposure (the one place)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from fusion.types import CameraObservation, ImuSample
from pipeline.inputs import exposure_time_s, to_input, to_inputs
from sensor.frames import Blob, CameraFrame, ImuFrame


def _rig(rig, offsets):
    return replace(rig, cameras=tuple(replace(c, time_offset_s=d) for c, d in zip(rig.cameras, offsets)))


def test_frames_at_their_exposure(thesis_rig):
    rig = _rig(thesis_rig, (0.0087, 0.0121))
    cam0 = CameraFrame(3, 2_240_000, 0, (Blob(10.5, 20.25, 6),), t_s=2.24)
    cam1 = CameraFrame(4, 2_240_000, 1, (), t_s=2.24)
    imu = ImuFrame(9, 2_240_000, (1, 2, 3), (4, 5, 6), t_s=2.24)
    o0, o1, s = to_input(cam0, rig), to_input(cam1, rig), to_input(imu, rig)
    assert isinstance(o0, CameraObservation) and o0.t_s == 2.2313 and o1.t_s == 2.2279  # exact microseconds
    assert np.array_equal(o0.uv_px, [[10.5, 20.25]]) and o0.camera == 0
    assert isinstance(s, ImuSample) and s.t_s == 2.24  # the IMU is not shifted
    batch = to_inputs([imu, cam0, cam1], rig)
    assert [type(x) for x in batch] == [ImuSample, CameraObservation, CameraObservation]
    assert batch[1].t_s == o0.t_s and batch[2].t_s == o1.t_s  # wire order kept; the tracker rolls back
    # no offset: the stamp itself (unrounded); a camera the rig lacks keeps its stamp
    assert to_input(cam0, thesis_rig).t_s == cam0.t_s
    assert exposure_time_s(CameraFrame(5, 2_240_000, 7, (), t_s=2.24), rig) == 2.24
    # a negative offset (a stamp before the exposure) moves the frame later
    assert to_input(cam0, _rig(thesis_rig, (-0.002, 0.0))).t_s == 2.242
