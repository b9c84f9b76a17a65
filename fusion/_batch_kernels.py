"""The tracker's IMU run between two camera frames in one compiled call (scalar loops, numba; run
with ``NUMBA_DISABLE_JIT=1`` for the readable reference).

A replay's inputs are arrays (:class:`pipeline.arrays.InputArrays`); between two camera frames
there are a few IMU samples (five at 250 Hz / 50 Hz), and for each of them the tracker of the
Sensor Unit alone does the same: propagate the filter (:func:`fusion._kernels.propagate`, the
kernel :meth:`fusion.filter_base.InertialFilter.propagate` calls), write the state and the pose
covariance (:func:`fusion._track_kernels.fill_pose`, the kernel of
:meth:`~fusion.filter_base.InertialFilter.propagate_pose`), check the status machine
(:meth:`fusion.track.Track.update_status`) and, every ``snapshot_every`` samples, copy the state
for the late-frame roll-back (:class:`fusion.rollback.Rollback`). :func:`imu_run` does that for
the samples from input ``i0`` on and returns to Python (the tracker, :meth:`fusion.tracker.Tracker
.run_arrays`) at the first input it cannot take: a camera frame, a sample the propagation would
not integrate as one ordinary step (non-finite, within the time tolerance, out of order, a gap,
nothing held yet), the rows or snapshot space full -- and after the sample at which the status
would change (``pending``: propagated and its row written, the rest is Python's). The numbers are
those of the per-sample calls bit for bit (the same kernels; ``tests/fusion/test_batch_kernels.py``).

Compiled at install in the ``filter`` group of :mod:`fusion._jit`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import _kernels as _fk
from fusion._layout import B_HELD, C_GAP, C_TOL, N_POSE_OUT, O_POSE_P
from fusion._track_kernels import fill_pose

_JIT = dict(cache=True, fastmath=False, error_model="numpy", nogil=True)

# ``st`` (float64, N_ST): the status machine's inputs (fusion.track.Track.update_status)
ST_ACTIVE, ST_CODE, ST_LAST_USED, ST_LOST, ST_CONFIRM, ST_COAST, ST_MAX_SIGMA = 0, 1, 2, 3, 4, 5, 6
N_ST = 7
CODE_TRACKING, CODE_COASTING = 1.0, 2.0  # pipeline.arrays.STATUS_CODE of TRACKING / COASTING
_P00, _P11, _P22 = O_POSE_P, O_POSE_P + 7, O_POSE_P + 14  # the position variances in a row


@njit(**_JIT)
def status_after(t_s, row, st):
    """The status code :meth:`fusion.track.Track.update_status` keeps at ``t_s`` for the pose
    covariance in ``row``, or -1 when it declares the track lost (an active track; the checks on
    rejected frames and divergence are the caller's: they do not depend on the sample)."""
    since = t_s - st[ST_LAST_USED]
    tr = row[_P00] + row[_P11] + row[_P22]
    sigma = math.sqrt(0.0 if 0.0 > tr else tr)  # Python's max(tr, 0.0): NaN stays NaN
    if since > st[ST_LOST]:
        return -1.0
    if sigma > st[ST_MAX_SIGMA] and since > st[ST_CONFIRM]:
        return -1.0
    if since > st[ST_COAST]:
        return CODE_COASTING
    return CODE_TRACKING


@njit(**_JIT)
def imu_run(spec, buf, A, cfg, ws, wm, kind, t, index, W, Acc, i0, t0, rows, rows_t, rows_ctx, ctx, r0, st, snaps,
            snap_pos, n_imu_rb, every):
    """The IMU samples from input ``i0`` on (``kind[i] == 0``; sample ``index[i]`` of ``W``, ``Acc``;
    filter time ``t0``): each propagated, its row ``rows[r]`` (from ``r0``) written, the status checked
    (``st``, :data:`N_ST`; inactive tracks: none), its time and context ``ctx`` in ``rows_t[r]``,
    ``rows_ctx[r]``, and, when the roll-back's IMU count ``n_imu_rb`` reaches a multiple of ``every``,
    ``buf`` copied into ``snaps[snap_pos + k]`` (``k`` from 0; the run stops when ``snaps`` is full).
    Returns ``(i, r, pending, n_steps, k, t)``: the next input, the next row, whether the last sample
    changes the status (its row written, its roll-back record and status left to the caller),
    integration steps, snapshots and the filter time."""
    n = len(kind)
    i = i0
    r = r0
    n_steps = 0
    k = 0
    pending = 0
    tol = cfg[C_TOL]
    gap = cfg[C_GAP]
    active = st[ST_ACTIVE] != 0.0
    code = st[ST_CODE]
    n_free = snaps.shape[0] - snap_pos
    while i < n and kind[i] == 0 and r < rows.shape[0] and k < n_free:
        t1 = t[i]
        j = index[i]
        w = W[j]
        a = Acc[j]
        ok = math.isfinite(t1)
        for q in range(3):
            ok = ok and math.isfinite(w[q]) and math.isfinite(a[q])
        dt = t1 - t0
        if not ok or not dt > tol or dt > gap or buf[B_HELD] == 0.0:
            break  # not one ordinary step: Python's propagate handles it
        n_steps += _fk.propagate(spec, buf, A, cfg, ws, wm, w, a, t0, t1)
        t0 = t1
        row = rows[r]
        fill_pose(spec, buf, cfg, row)
        rows_t[r] = t1
        rows_ctx[r] = ctx
        i += 1
        r += 1
        if active and status_after(t1, row, st) != code:
            pending = 1
            break
        n_imu_rb += 1
        if n_imu_rb % every == 0:
            snaps[snap_pos + k, :] = buf
            k += 1
    return i, r, pending, n_steps, k, t0


def warm_up() -> None:
    """Load (or compile, once per machine) the kernels of this module, with the argument types of
    :meth:`fusion.tracker.Tracker.run_arrays`."""
    from fusion._layout import B_Q, C_N, C_STEP, N_CFG, N_ERR, N_MASK, N_SPEC, N_WS_PRED, S_A, S_NA, n_buf

    spec = np.zeros(N_SPEC, dtype=np.int64)
    spec[S_NA] = 1
    spec[S_A:S_A + 3] = (0, 1, 1)
    nb = n_buf(N_ERR)
    buf = np.zeros(nb)
    buf[B_Q] = 1.0
    buf[B_HELD] = 1.0
    buf[24:24 + N_ERR * N_ERR:N_ERR + 1] = 1.0
    cfg = np.zeros(N_CFG)
    cfg[C_TOL], cfg[C_GAP], cfg[C_STEP], cfg[C_N] = 1e-7, 0.5, 0.005, N_ERR
    kind = np.zeros(3, dtype=np.int8)
    t = np.array([0.004, 0.008, 0.012])
    index = np.arange(3, dtype=np.int64)
    W = np.zeros((3, 3))
    Acc = np.zeros((3, 3))
    rows = np.empty((3, N_POSE_OUT))
    st = np.zeros(N_ST)
    st[ST_ACTIVE], st[ST_CODE], st[ST_LOST], st[ST_CONFIRM], st[ST_COAST], st[ST_MAX_SIGMA] = (
        1.0, CODE_TRACKING, 1.0, 0.03, 0.1, 0.05)
    snaps = np.empty((4, nb))
    imu_run(spec, buf, np.zeros((N_ERR, N_ERR)), cfg, np.zeros(N_WS_PRED), np.zeros(N_MASK, dtype=np.bool_), kind, t,
            index, W, Acc, 0, 0.0, rows, np.empty(3), np.empty(3, dtype=np.int64), 0, 0, st, snaps, 0, 0, 5)
