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


def test_a_re_application_is_logged_again_so_the_next_late_frame_rewinds_a_short_way():
    """Frames exposed just before the stamp of the frame before them (a latency of one frame interval
    plus a little: 20.05 ms at 50 Hz / 250 Hz). The caller records each re-applied input again; the next
    late frame then finds a snapshot taken during the previous re-application, and the inputs to
    re-apply stay a few, frame after frame (without it they grew to the whole history)."""
    dt, td = 0.004, 0.02005
    rb = Rollback(history_s=0.3, snapshot_every=5)
    rb.start(0.0, ("snap", 0.0))
    lengths = []
    for i in range(1, 301):  # 1.2 s
        t = round(i * dt, 9)
        rb.record(_imu(t), t, lambda t=t: ("snap", t))
        if i % 5 == 0 and t - td > 0.0:
            late = _cam(round(t - td, 9))
            snap, redo = rb.rewind(late, tol_s=1e-6)
            assert snap[1] <= late.t_s + 1e-6 and late in redo
            assert len({id(x) for x in redo}) == len(redo)  # re-applied inputs left the log: none twice
            lengths.append(len(redo))
            t_filter = snap[1]
            for inp in redo:  # re-applied in this order, each logged again
                t_filter = max(t_filter, inp.t_s)
                rb.record(inp, t_filter, lambda t=t_filter: ("snap", t))
    assert len(lengths) == 59 and max(lengths) <= 12, lengths
