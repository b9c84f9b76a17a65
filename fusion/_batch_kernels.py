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

:func:`frame_run` is that run with the Sensor Unit's ordinary camera frames in it
(:func:`camera_frame`: what :meth:`fusion.tracker.Tracker.step` does with such a frame, on the
tracker's state as arrays -- the pixel-noise estimator's own, :mod:`fusion.pixel_noise`); a frame
it cannot take exactly as the per-input path would is left untouched and the run returns there
(``tests/pipeline/test_replay_rows.py``: the estimates and health of one ``step()`` per input).

Compiled at install in the ``filter`` group of :mod:`fusion._jit`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from fusion import _kernels as _fk
from fusion._layout import B_HELD, C_GAP, C_R, C_TOL, N_POSE_OUT, O_POSE_P
from fusion._track_kernels import correct_post_fit_gated, fill_pose, gate_blobs
from fusion.pixel_noise import N_NS, N_Q, N_SCH, NS_SIGMA, SC_N_MAX, noise_fit, noise_wants, quant_observe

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
    # :func:`frame_run` without camera frames (one implementation; the arguments of the frames empty,
    # of the types the tracker passes: the one compiled signature)
    e_i, e_f, e_2 = np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 2))
    i, r, pending, n_steps, k, t_f, _, _, _ = frame_run(
        spec, buf, A, cfg, ws, wm, kind, t, index, W, Acc, e_i, e_i, e_2, e_f, i0, t0, rows, rows_t, rows_ctx, ctx, r0,
        st, snaps, snap_pos, np.zeros(snaps.shape[0], np.int64), n_imu_rb, every, False, np.zeros(N_FS),
        np.zeros(N_NS), np.zeros(N_Q), np.zeros(N_SCH), np.zeros((0, 21)), np.zeros((0, 3)), e_i, np.zeros((0, 6)),
        e_f, e_2, e_f, e_f, np.zeros((0, 0)), np.zeros((0, N_CS)), e_i, e_2, e_f, e_f, e_f, np.zeros((0, N_CX)),
        np.zeros(N_HB, np.int64))
    return i, r, pending, n_steps, k, t_f


# ---------------------------------------------------------------------------- camera frames too

# ``fs`` (float64, N_FS): what the Sensor Unit's ordinary camera frame reads and books besides the
# filter (fusion.tracker.Tracker._camera_frame -> _correct_direct -> _correct_unit -> Track.correct,
# Track.after_correction; the camera clock of Tracker._on_camera), loaded from and stored back into
# the Python objects by the tracker around each run (Tracker._load_frame_state / _store_frame_state)
(F_TRACKING_SINCE, F_SETTLE, F_ADAPTIVE, F_REJ_TOTAL, F_N_CORR, F_LAST_NIS, F_LAST_DOF, F_NIS_SUM, F_NIS_DOF,
 F_NIS_N, F_RMS_PX, F_RMS_MM, F_Q_LEN, F_SIGMA_FILTER, F_MIN_DEPTH, F_GATE2, F_R_PX, F_CLK_LAST, F_CLK_N,
 F_CLK_TOL, F_INTERVAL, F_N_FRAMES, F_N_CORRECT, F_REJ_RUN, F_MAX_REJECTED, F_LATENCY, F_CFG_COAST,
 F_CFG_COAST_FRAMES, F_CFG_LOST, F_CFG_LOST_FRAMES, F_CFG_CONFIRM, F_CFG_CONFIRM_FRAMES, F_CFG_SPAN,
 F_CFG_SPAN_FRAMES, F_INIT_SPAN) = range(35)
N_FS = 35
# ``cam_st`` (float64, (n_cam, N_CS)): per camera, the health's markers used, rejected blobs (each with
# whether the dict has the camera) and the last correction's quality (TrackHealth.set_quality)
CS_MU, CS_MU_SET, CS_REJ, CS_REJ_SET, CS_QA, CS_QB, CS_QN = range(7)
N_CS = 7
# ``ctx_out`` (float64, (cap, N_CX + n_cam)): the row context after each compiled frame
# (Track.row_context; the loss reason does not change in a run), then the markers used per camera
CX_RMS_PX, CX_RMS_MM, CX_NIS, CX_DOF, CX_LAST_USED, CX_STATUS = range(6)
N_CX = 6
# why a frame went back to Python (counts in ``hb``; 0: frames compiled)
(HB_DONE, HB_OFF, HB_CLOCK, HB_LATE, HB_CAMERA, HB_PROPAGATION, HB_ASSOCIATION, HB_SIGMA, HB_UPDATE,
 HB_DIVERGENCE, HB_STATUS, HB_SPACE) = range(12)
HB_UNUSED = 12  # (not a reason: frames compiled that used no marker -- no blob, none associated)
N_HB = 13
HB_NAMES = ("compiled", "not allowed", "frame clock", "late", "camera", "propagation", "association",
            "pixel noise moves", "update refused", "divergence test", "status", "space", "compiled, no marker used")


@njit(**_JIT)
def clock_interval(dts, n, window, dt):
    """The interval :class:`fusion.frame_clock.FrameClock` reports after a new difference ``dt``
    with the last ``n`` differences ``dts[:n]`` (arrival order) kept: the median of the last
    ``window`` (the longer one while there are fewer than three)."""
    m = n + 1 if n < window else window
    v = np.empty(m)
    o = n + 1 - m  # the oldest kept
    for k in range(m - 1):
        v[k] = dts[o + k]
    v[m - 1] = dt
    v.sort()
    if m <= 2:
        return v[m - 1]
    return v[m // 2] if m % 2 else 0.5 * (v[m // 2 - 1] + v[m // 2])


@njit(**_JIT)
def square_as_pow(s):
    """``(s * s, ok)``: ``ok`` when ``s * s`` (correctly rounded) is certainly what Python's ``s ** 2``
    gives. CPython's ``**`` calls the C library's ``pow``, which is not correctly rounded (glibc: an
    error below 0.52 ulp; it differs from ``s * s`` for ~0.08 % of pixel noises in [0.05, 5]); the
    filter's ``sigma_px ** 2`` (FilterParams -> InertialFilter.params) must be bit for bit the same, so
    the square is trusted only when the exact square (Dekker's product: ``s * s - p`` exactly) lies
    more than 0.02 ulp from a rounding midpoint -- then every result within 0.52 ulp is ``p``. Else
    (~4 %) the caller leaves the frame to Python."""
    p = s * s
    c = 134217729.0 * s  # Veltkamp's split: s = hi + lo, 26 bits each
    hi = c - (c - s)
    lo = s - hi
    e = ((hi * hi - p) + 2.0 * hi * lo) + lo * lo
    if not (math.isfinite(p) and p > 2.2250738585072014e-308):
        return p, False
    _, ex = math.frexp(p)
    return p, abs(e) < 0.48 * math.ldexp(1.0, ex - 53)


@njit(**_JIT)
def camera_frame(spec, buf, A, cfg, ws, wm, t_f, cam, y, yflat, t0, fs, st, ns, q, sch, cams, mB, idx_all, Hs,
                 y_ws, uvh, depth, ws_upd, rm, S, buf_save, ns_new, q_new, Hf, yf, uvk, row, cam_st, q_ord, nisw,
                 dts, nis_lim, mm_px):
    """One ordinary camera frame of the Sensor Unit alone at device time ``t_f`` (camera ``cam``,
    blobs ``y (m, 2)``, ``yflat`` the same flat; filter time ``t0``), or nothing: what
    :meth:`fusion.tracker.Tracker.step` does with it -- the camera clock's tick (a moved interval
    moves the status limits, :class:`fusion.track.TrackTimeouts`), the propagation to the frame
    (zero-order hold: :func:`fusion._kernels.integrate_held`), :func:`fusion._track_kernels.gate_blobs`,
    the quantisation detector and the pixel-noise fit (:mod:`fusion.pixel_noise`'s njit functions),
    :func:`fusion._track_kernels.correct_post_fit_gated`, the health and the status machine (tracking and
    coasting; a frame without blobs or with none associated is booked as one) -- when the frame is
    ordinary; otherwise nothing changes (``buf`` restored) and the frame is Python's. Returns
    ``(code, t, steps, span_moved)``: :data:`HB_DONE` or why not, the filter time, integration steps,
    and whether the moved frame interval moved the initialisation's span (the run then ends: the
    recent IMU samples are pruned by it, run by run). A moved pixel noise is in ``cfg`` and ``fs``
    (``F_SIGMA_FILTER``, ``F_R_PX``), a moved interval in ``fs`` and ``st``: the caller sets the
    filter's parameters and the track's limits from them after the run."""
    tol = cfg[C_TOL]
    if not math.isfinite(t_f):
        return HB_PROPAGATION, t0, 0, False
    # the camera clock (Tracker._on_camera)
    clk_last = fs[F_CLK_LAST]
    clk_tick = False
    iv = fs[F_INTERVAL]
    if clk_last == clk_last:
        dtc = t_f - clk_last
        if dtc < -fs[F_CLK_TOL]:
            return HB_CLOCK, t0, 0, False
        if dtc > fs[F_CLK_TOL]:
            iv = clock_interval(dts, int(fs[F_CLK_N]), dts.shape[0], dtc)
            clk_tick = True
    moved_iv = not iv == fs[F_INTERVAL]
    if moved_iv and not iv == iv:
        return HB_CLOCK, t0, 0, False
    # Tracker._correct_direct: a late frame is the roll-back's
    if t_f < t0 - tol:
        return HB_LATE, t0, 0, False
    if cam < 0 or cam >= cams.shape[0]:
        return HB_CAMERA, t0, 0, False
    m = y.shape[0]
    # InertialFilter.propagate_to(t_f) without the next sample (the zero-order hold)
    dt = t_f - t0
    moved = dt > tol
    if moved and (dt > cfg[C_GAP] or buf[B_HELD] == 0.0):
        return HB_PROPAGATION, t0, 0, False
    buf_save[:] = buf
    steps = 0
    t1 = t0
    if moved:
        steps = _fk.integrate_held(spec, buf, A, cfg, ws, wm, dt)
        t1 = t_f
    ns_new[:] = ns
    q_new[:] = q
    adaptive = fs[F_ADAPTIVE] != 0.0
    keep_r = cfg[C_R]
    keep_sigma = fs[F_SIGMA_FILTER]
    keep_r_px = fs[F_R_PX]
    k = 0
    n = 0
    n_rej = 0
    n_blobs = 0  # what counts towards "blobs seen but none associated" (Track.after_correction)
    nis = np.nan
    qa = qb = 0.0
    qn = 0
    if m > 0:
        d2, matching, spd, bi, mj, rej, dv = gate_blobs(spec, buf, cfg, cams, cam, mB, idx_all, Hs, uvh, depth, S, y,
                                                        fs[F_MIN_DEPTH], fs[F_GATE2])
        if not (spd and matching):
            buf[:] = buf_save
            return HB_ASSOCIATION, t0, 0, False
        k = len(bi)
        if adaptive:  # the quantisation detector: every frame with blobs, after the association
            quant_observe(q_new, sch[SC_N_MAX], yflat)
        if k == 0:
            n_rej = m
            n_blobs = m
        else:
            # the pixel-noise estimate (Tracker._observe_noise), before the correction
            if adaptive:
                wanted = noise_wants(ns_new, sch)
                if (wanted and k >= 4 and st[ST_CODE] == CODE_TRACKING
                        and not t_f - fs[F_TRACKING_SINCE] < fs[F_SETTLE]):
                    for p in range(k):
                        b = bi[p]
                        j = mj[p]
                        for c in range(2):
                            for u in range(6):
                                Hf[2 * p + c, u] = Hs[2 * j + c, u]
                            yf[2 * p + c] = y[b, c] - uvh[j, c]
                    if noise_fit(ns_new, q_new, sch, Hf[:2 * k], yf[:2 * k]):
                        s = ns_new[NS_SIGMA]
                        if abs(s - fs[F_SIGMA_FILTER]) > 0.002 * s:  # Tracker._apply_sigma: the filter's R
                            r, ok = square_as_pow(s)
                            if not ok:
                                buf[:] = buf_save
                                return HB_SIGMA, t0, 0, False
                            cfg[C_R] = r  # from this frame's correction on (the gating's was the old)
                            fs[F_SIGMA_FILTER] = s
                            fs[F_R_PX] = r
            # Track.correct: the correction and its post-fit residual
            for p in range(k):
                uvk[p, 0] = y[bi[p], 0]
                uvk[p, 1] = y[bi[p], 1]
            # (on the gating's pixel rows: the state has not moved since gate_blobs; the same numbers)
            n, nis, qa, qb, qn = correct_post_fit_gated(spec, buf, cfg, cams, cam, mB, mj, uvk[:k], Hs, y_ws, uvh,
                                                        depth, fs[F_R_PX], rm, ws_upd, mm_px[cam])
            if n <= 0:
                buf[:] = buf_save
                cfg[C_R], fs[F_SIGMA_FILTER], fs[F_R_PX] = keep_r, keep_sigma, keep_r_px
                return HB_UPDATE, t0, 0, False
            n_rej = k - n + len(rej)
            n_blobs = m
    dof = 2 * n
    # Track.after_correction: the NIS window's divergence test
    W = nisw.shape[0]
    cnt = int(fs[F_NIS_N])
    s_nis, s_dof = fs[F_NIS_SUM], fs[F_NIS_DOF]
    last_used = st[ST_LAST_USED]
    rej_run = fs[F_REJ_RUN]
    if n > 0:
        if cnt == W:
            s_nis -= nisw[0, 0]
            s_dof -= nisw[0, 1]
        s_nis += nis
        s_dof += dof
        if cnt + 1 >= W:
            kd = int(s_dof)
            lim = nis_lim[kd] if kd < nis_lim.shape[0] else np.nan
            if not lim == lim or s_nis > lim:  # (NaN: a limit not tabled)
                buf[:] = buf_save
                cfg[C_R], fs[F_SIGMA_FILTER], fs[F_R_PX] = keep_r, keep_sigma, keep_r_px
                return HB_DIVERGENCE, t0, 0, False
        if t_f > last_used:
            last_used = t_f
        rej_run = 0.0
    elif n_blobs >= 3:
        rej_run += 1.0
    # the status machine at the filter time (Track.update_status), with the limits of a moved interval
    # (TrackTimeouts.from_interval); tracking <-> coasting here, anything else Python's
    keep = st.copy()
    st[ST_LAST_USED] = last_used
    if moved_iv:
        lat = fs[F_LATENCY]
        st[ST_COAST] = max(fs[F_CFG_COAST], fs[F_CFG_COAST_FRAMES] * iv) + lat
        st[ST_LOST] = max(fs[F_CFG_LOST], fs[F_CFG_LOST_FRAMES] * iv) + lat
        st[ST_CONFIRM] = max(fs[F_CFG_CONFIRM], fs[F_CFG_CONFIRM_FRAMES] * iv) + lat
    since = t1 - last_used
    if since > st[ST_CONFIRM]:  # the uncertainty limit applies: the pose covariance is needed
        fill_pose(spec, buf, cfg, row)
        code = status_after(t1, row, st)
    else:  # status_after's other checks (its uncertainty test is false whatever the covariance)
        code = -1.0 if since > st[ST_LOST] else (CODE_COASTING if since > st[ST_COAST] else CODE_TRACKING)
    if code < 0.0 or rej_run >= fs[F_MAX_REJECTED]:
        st[:] = keep
        buf[:] = buf_save
        cfg[C_R], fs[F_SIGMA_FILTER], fs[F_R_PX] = keep_r, keep_sigma, keep_r_px
        return HB_STATUS, t0, 0, False
    # commit: the status, the clock, the estimator, the health
    if code != st[ST_CODE]:
        if code == CODE_TRACKING:
            fs[F_TRACKING_SINCE] = t1
        st[ST_CODE] = code
    if clk_tick:
        nc = int(fs[F_CLK_N])
        if nc == dts.shape[0]:
            for u in range(nc - 1):
                dts[u] = dts[u + 1]
            dts[nc - 1] = t_f - clk_last
        else:
            dts[nc] = t_f - clk_last
            fs[F_CLK_N] = nc + 1
    if clk_tick or clk_last != clk_last:
        fs[F_CLK_LAST] = t_f
    fs[F_INTERVAL] = iv
    ns[:] = ns_new
    q[:] = q_new
    # TrackHealth.set_quality (the sums over the cameras in the dict's order); with nothing used, a
    # camera's last quality is cleared
    ql = int(fs[F_Q_LEN])
    have = False
    for u in range(ql):
        if q_ord[u] == cam:
            have = True
    if n > 0 or (have and cam_st[cam, CS_QN] != 0.0):
        if not have:
            q_ord[ql] = cam
            ql += 1
            fs[F_Q_LEN] = ql
        cam_st[cam, CS_QA] = qa
        cam_st[cam, CS_QB] = qb
        cam_st[cam, CS_QN] = qn
        sa = 0.0
        sb = 0.0
        n_all = 0.0
        for u in range(ql):
            c = q_ord[u]
            sa += cam_st[c, CS_QA]
            sb += cam_st[c, CS_QB]
            n_all += cam_st[c, CS_QN]
        if n_all != 0.0:
            fs[F_RMS_PX] = math.sqrt(sa / n_all)
            fs[F_RMS_MM] = math.sqrt(sb / n_all)
        else:
            fs[F_RMS_PX] = np.nan
            fs[F_RMS_MM] = np.nan
    cam_st[cam, CS_MU] = n
    cam_st[cam, CS_MU_SET] = 1.0
    cam_st[cam, CS_REJ] = n_rej
    cam_st[cam, CS_REJ_SET] = 1.0
    fs[F_REJ_TOTAL] += n_rej
    fs[F_REJ_RUN] = rej_run
    if n > 0:
        fs[F_N_CORR] += 1.0
        fs[F_LAST_NIS] = nis
        fs[F_LAST_DOF] = dof
        if cnt == W:
            for u in range(W - 1):
                nisw[u, 0] = nisw[u + 1, 0]
                nisw[u, 1] = nisw[u + 1, 1]
            cnt -= 1
        nisw[cnt, 0] = nis
        nisw[cnt, 1] = dof
        fs[F_NIS_N] = cnt + 1
        fs[F_NIS_SUM] = s_nis
        fs[F_NIS_DOF] = s_dof
        fs[F_N_CORRECT] += 1.0
    fs[F_N_FRAMES] += 1.0
    span_moved = False
    if moved_iv:  # the initialisation's span (TrackTimeouts.init_span_s) prunes the recent samples by run
        span = max(fs[F_CFG_SPAN], fs[F_CFG_SPAN_FRAMES] * iv)
        span_moved = span != fs[F_INIT_SPAN]
        fs[F_INIT_SPAN] = span
    return HB_DONE, t1, steps, span_moved


@njit(**_JIT)
def frame_run(spec, buf, A, cfg, ws, wm, kind, t, index, W, Acc, frame_cam, blob_start, uv, uvflat, i0, t0, rows,
              rows_t, rows_ctx, ctx, r0, st, snaps, snap_pos, snap_at, n_imu_rb, every, frames, fs, ns, q, sch, cams,
              mB, idx_all, Hs, y_ws, uvh, depth, ws_upd, rm, cam_st, q_ord, nisw, dts, nis_lim, mm_px, ctx_out, hb):
    """:func:`imu_run` that also takes the Sensor Unit's ordinary camera frames (``frames``; input
    ``i`` with ``kind[i] != 0`` is frame ``index[i]``: camera ``frame_cam[j]``, blobs
    ``uv[blob_start[j]:blob_start[j + 1]]``) by :func:`camera_frame`, each frame's row context after
    it in ``ctx_out`` (the rows after it carry context ``ctx + 1``, ...). It stops at the first frame
    :func:`camera_frame` does not take (counted in ``hb`` by reason), or where :func:`imu_run` stops.
    ``snap_at[k]``: the input (from ``i0``) after which snapshot ``k`` was taken. Returns ``(i, r,
    pending, n_steps, k, t, ctx, n_frames, refused)``: ``refused`` when it stopped at a frame it does
    not take (not for want of space)."""
    n = len(kind)
    i = i0
    r = r0
    n_steps = 0
    k = 0
    pending = 0
    n_fr = 0
    tol = cfg[C_TOL]
    gap = cfg[C_GAP]
    active = st[ST_ACTIVE] != 0.0
    code = st[ST_CODE]
    n_free = snaps.shape[0] - snap_pos
    n_mk = mB.shape[0]
    S = np.empty((n_mk, 2, 2))
    buf_save = np.empty_like(buf)
    ns_new = np.empty_like(ns)
    q_new = np.empty_like(q)
    Hf = np.empty((2 * n_mk, 6))
    yf = np.empty(2 * n_mk)
    uvk = np.empty((n_mk, 2))
    row = np.empty(N_POSE_OUT)
    n_cam = cam_st.shape[0]
    refused = False
    while i < n and r < rows.shape[0] and k < n_free:
        if kind[i] != 0:
            if not (frames and active):
                hb[HB_OFF] += 1
                refused = True
                break
            if n_fr >= ctx_out.shape[0]:
                hb[HB_SPACE] += 1
                break
            j = index[i]
            b0, b1 = blob_start[j], blob_start[j + 1]
            c, t1, s_, span_moved = camera_frame(spec, buf, A, cfg, ws, wm, t[i], frame_cam[j], uv[b0:b1], uvflat[2 * b0:2 * b1],
                                     t0, fs, st, ns, q, sch, cams, mB, idx_all, Hs, y_ws, uvh, depth, ws_upd, rm, S,
                                     buf_save, ns_new, q_new, Hf, yf, uvk, row, cam_st, q_ord, nisw, dts, nis_lim,
                                     mm_px)
            hb[c] += 1
            if c != HB_DONE:
                refused = True
                break
            t0 = t1
            n_steps += s_
            if cam_st[frame_cam[j], CS_MU] == 0.0:
                hb[HB_UNUSED] += 1
            code = st[ST_CODE]
            co = ctx_out[n_fr]
            co[CX_STATUS] = code
            co[CX_RMS_PX] = fs[F_RMS_PX]
            co[CX_RMS_MM] = fs[F_RMS_MM]
            co[CX_NIS] = fs[F_LAST_NIS]
            co[CX_DOF] = fs[F_LAST_DOF]
            co[CX_LAST_USED] = st[ST_LAST_USED]
            for u in range(n_cam):
                co[N_CX + u] = cam_st[u, CS_MU]
            n_fr += 1
            ctx += 1
            i += 1
            if span_moved:
                break
            continue
        t1 = t[i]
        j = index[i]
        w = W[j]
        a = Acc[j]
        ok = math.isfinite(t1)
        for qq in range(3):
            ok = ok and math.isfinite(w[qq]) and math.isfinite(a[qq])
        dt = t1 - t0
        if not ok or not dt > tol or dt > gap or buf[B_HELD] == 0.0:
            break  # not one ordinary step: Python's propagate handles it
        n_steps += _fk.propagate(spec, buf, A, cfg, ws, wm, w, a, t0, t1)
        t0 = t1
        rw = rows[r]
        fill_pose(spec, buf, cfg, rw)
        rows_t[r] = t1
        rows_ctx[r] = ctx
        i += 1
        r += 1
        if active and status_after(t1, rw, st) != code:
            pending = 1
            break
        n_imu_rb += 1
        if n_imu_rb % every == 0:
            snaps[snap_pos + k, :] = buf
            snap_at[k] = i - 1 - i0
            k += 1
    return i, r, pending, n_steps, k, t0, ctx, n_fr, refused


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
    warm_frames(spec, buf, cfg, nb)


def warm_frames(spec, buf, cfg, nb) -> None:
    """:func:`frame_run` with the argument types of :meth:`fusion.tracker.Tracker._imu_run`, on one IMU
    sample and one camera frame (what the frame does there does not matter: it is compiled whole)."""
    from fusion._layout import N_ERR, N_MASK, N_WS_PRED, update_ws_size
    from fusion.pixel_noise import N_NS, N_Q, NoiseSchedule

    kind = np.array([0, 1], dtype=np.int8)
    t = np.array([0.004, 0.006])
    index = np.zeros(2, dtype=np.int64)
    W = np.zeros((1, 3))
    Acc = np.zeros((1, 3))
    uv = np.full((2, 2), 250.0)
    cams = np.zeros((1, 21))
    cams[0, 0] = cams[0, 4] = cams[0, 8] = cams[0, 11] = 1.0
    cams[0, 12] = cams[0, 13] = 500.0
    mB = np.array([[0.01, 0.0, 0.0], [0.0, 0.01, 0.0]])
    st = np.zeros(N_ST)
    st[ST_ACTIVE], st[ST_CODE], st[ST_LOST], st[ST_CONFIRM], st[ST_COAST], st[ST_MAX_SIGMA] = (
        1.0, CODE_TRACKING, 1.0, 0.03, 0.1, 0.05)
    fs = np.zeros(N_FS)
    fs[F_CLK_LAST] = np.nan
    fs[F_INTERVAL] = np.nan
    fs[F_GATE2] = 13.8
    fs[F_ADAPTIVE] = 1.0
    ns = np.zeros(N_NS)
    ns[NS_SIGMA] = np.nan
    buf[2] = 1.0
    frame_run(spec, buf, np.zeros((N_ERR, N_ERR)), cfg, np.zeros(N_WS_PRED), np.zeros(N_MASK, dtype=np.bool_), kind,
              t, index, W, Acc, np.zeros(1, dtype=np.int64), np.array([0, 2], dtype=np.int64), uv, uv.reshape(-1), 0,
              0.0, np.empty((2, N_POSE_OUT)), np.empty(2), np.empty(2, dtype=np.int64), 0, 0, st, np.empty((4, nb)),
              0, np.zeros(4, dtype=np.int64), 0, 5, True, fs, ns, np.zeros(N_Q), NoiseSchedule().as_array(), cams, mB,
              np.arange(2, dtype=np.int64), np.zeros((8, 6)), np.zeros(8), np.zeros((8, 2)), np.zeros(8),
              np.zeros(update_ws_size(8)), np.zeros((0, 0)), np.zeros((1, N_CS)), np.zeros(1, dtype=np.int64),
              np.zeros((20, 2)), np.zeros(15), np.full(161, 100.0), np.ones(1), np.zeros((4, N_CX + 1)),
              np.zeros(N_HB, dtype=np.int64))
