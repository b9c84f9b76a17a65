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


def test_a_run_logged_by_rows_is_the_log_of_one_record_per_sample():
    """record_imu_run (a replay's compiled IMU run: samples logged by their input rows, one entry per
    run) keeps the snapshots of one record() per sample and rewinds to the same inputs, splitting a
    run that the late frame falls into."""
    dt = 0.004
    ts = [round(i * dt, 9) for i in range(1, 301)]
    samples = {i: _imu(t) for i, t in enumerate(ts)}
    # the inputs: runs of IMU samples (rows 0..299) between frames every 5th sample, as a replay has them
    runs, k = [], 0
    while k < 300:
        n = 3 + (k // 7) % 5  # runs of 3..7 samples
        runs.append(list(range(k, min(k + n, 300))))
        k += n

    def fed(by_rows: bool):
        rb = Rollback(0.1, 5)
        rb.source = lambda row: samples[row]
        rb.start(0.0, ("snap", 0.0))
        for run in runs:
            if by_rows:
                n0 = rb.n_imu
                snaps = [(j, ("snap", ts[r])) for j, r in enumerate(run) if (n0 + j + 1) % 5 == 0]
                rb.record_imu_run([ts[r] for r in run], run[0], snaps)
            else:
                for r in run:
                    rb.record(samples[r], ts[r], lambda t=ts[r]: ("snap", t))
            rb.record(_cam(ts[run[-1]]), ts[run[-1]], lambda: pytest.fail("no snapshot after a camera frame"))
        return rb

    a, b = fed(True), fed(False)
    assert list(a._snaps) == list(b._snaps) and a.n_imu == b.n_imu == 300
    for late_t in (ts[-1] - 0.0005, ts[-3] + 0.001, ts[-12] - 0.0017, ts[-20] + 0.0002):
        a, b = fed(True), fed(False)
        late = _cam(late_t, 1)
        ra, rb_ = a.rewind(late, 1e-7), b.rewind(late, 1e-7)
        assert ra is not None and ra[0] == rb_[0]
        assert [(type(x), x.t_s) for x in ra[1]] == [(type(x), x.t_s) for x in rb_[1]]
        assert all(x is samples[round(x.t_s / dt) - 1] for x in ra[1] if isinstance(x, ImuSample))
        # what stays logged is the same: a second late frame, older still, rewinds alike
        late2 = _cam(late_t - 0.006, 0)
        r2a, r2b = a.rewind(late2, 1e-7), b.rewind(late2, 1e-7)
        assert (r2a is None) == (r2b is None)
        if r2a is not None:
            assert r2a[0] == r2b[0] and [x.t_s for x in r2a[1]] == [x.t_s for x in r2b[1]]
