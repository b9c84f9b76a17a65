"""Late-frame roll-back: the right snapshot, every later input in device-time order, too-late frames."""
import numpy as np
import pytest

from fusion.rollback import Rollback
from fusion.types import CameraObservation, ImuSample

Z = np.zeros(3)


def _imu(t):
    return ImuSample(t, Z, Z)


def _cam(t, c=0):
    return CameraObservation(t, c, np.zeros((0, 2)))


def _feed(rb, n, dt=0.004):
    inputs = []
    for i in range(1, n + 1):
        t = round(i * dt, 9)
        imu = _imu(t)
        rb.record(imu, t, lambda t=t: ("snap", t))
        inputs.append(imu)
        if i % 5 == 0:
            cam = _cam(t)
            rb.record(cam, t, lambda: pytest.fail("no snapshot after a camera frame"))
            inputs.append(cam)
    return inputs


def test_rewind_restores_the_last_snapshot_before_the_frame_and_orders_the_rest():
    rb = Rollback(history_s=0.3, snapshot_every=5)
    rb.start(0.0, ("snap", 0.0))
    inputs = _feed(rb, 40)  # 0.16 s
    late = _cam(0.0905, 1)  # between the snapshots at 0.08 and 0.10
    snap, redo = rb.rewind(late, tol_s=1e-6)
    assert snap == ("snap", 0.08)
    # every input applied after that snapshot (the camera frame of 0.08 came after its IMU sample)
    k = next(n for n, i in enumerate(inputs) if isinstance(i, ImuSample) and i.t_s == 0.08)
    later = inputs[k + 1:]
    assert [i for i in redo if i is not late] == later
    # device-time order, an IMU sample before a camera frame of the same instant
    times = [(i.t_s, isinstance(i, CameraObservation)) for i in redo]
    assert times == sorted(times)
    assert redo.index(late) == 3  # after the frame of 0.08 and the samples of 0.084 and 0.088


def test_a_frame_older_than_the_history_is_too_late_and_the_history_is_bounded():
    rb = Rollback(history_s=0.05, snapshot_every=5)
    rb.start(0.0, ("snap", 0.0))
    _feed(rb, 100)  # 0.4 s
    assert rb.rewind(_cam(0.2), tol_s=1e-6) is None
    snap, redo = rb.rewind(_cam(0.37), tol_s=1e-6)
    assert snap[1] <= 0.37 and len(redo) < 20


def test_bad_arguments():
    with pytest.raises(ValueError):
        Rollback(history_s=0.0)
    with pytest.raises(ValueError):
        Rollback(snapshot_every=0)
