"""One body's track: its filter, the status machine, initialisation with back-off (pure).

Status
    ``initialising`` until an exposure yields a pose (:func:`fusion.init.initialise`: stereo
    matching, triangulation, model correspondence, absolute orientation, gravity check;
    monocular PnP fallback); ``tracking`` while corrections arrive; ``coasting`` when no marker
    was used for the coast timeout (IMU only, the covariance grows); ``lost`` (with a
    :class:`fusion.types.LossReason`) when coasting lasts the lost timeout, the position
    uncertainty exceeds ``max_sigma_p_m``, the NIS over the last corrections is implausible
    (divergence), or blobs are seen but none associates for ``max_rejected_frames`` frames.
    The timeouts come from :class:`TrackTimeouts`, derived from the camera frame interval the
    tracker measures (:meth:`Track.set_frame_interval`): a track lives until the data that
    could confirm it can arrive. In particular the uncertainty limit applies only once a frame
    was due (``confirm_s``) and none confirmed the track: right after an initialisation the
    position uncertainty grows fast, and with 12.5 Hz cameras it would pass any fixed limit
    before the second frame (the thesis rig at 50 Hz hid that).

Initialisation and back-off
    A lost (or new) track tries to initialise on every exposure with >= 3 blobs in a camera,
    keeping its bias estimates when its loss reason allows (:attr:`LossReason.keeps_biases`).
    After ``init_retry_free`` failures in a row the attempts back off (doubling from
    ``init_retry_s`` up to ``init_retry_max_s``, device time), so that blobs that never fit
    the marker model (a calibration target, reflections) cannot starve the IMU path of time.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fusion import _nav_kernels as _k
from fusion.chi2 import chi2_isf  # the chi-square quantile without importing scipy (~0.5 s)
from fusion.filter_base import InertialFilter
from fusion.init import initialise
from fusion.optical import OpticalTracker
from fusion.types import (
    IDX_BA,
    IDX_BW,
    BodyState,
    CameraObservation,
    CorrectionReport,
    Estimate,
    ImuSample,
    LossReason,
    Tip,
    TrackStatus,
    make_estimate,
)


@dataclass(frozen=True)
class TrackTimeouts:
    """Device-time limits of the status machine (s)."""

    coast_after_s: float = 0.1  # no marker used for this long -> coasting
    lost_after_s: float = 1.0  # no marker used for this long -> lost
    confirm_s: float = 0.03  # the uncertainty limit applies after this long without a marker used
    init_span_s: float = 0.2  # exposures this far back enter an initialisation (velocity)

    @classmethod
    def from_interval(cls, config, interval_s: float | None, latency_s: float = 0.0) -> "TrackTimeouts":
        """The limits for a camera frame interval (``None``: unknown yet; the configured floors). With a
        camera latency ``latency_s`` (the rig's largest ``time_offset_s``) the newest usable marker is
        always that much older than the IMU sample: the limits on "no marker used for" grow by it."""
        dt = interval_s or 0.0
        lat = max(0.0, float(latency_s))
        return cls(max(config.coast_after_s, config.coast_after_frames * dt) + lat,
                   max(config.lost_after_s, config.lost_after_frames * dt) + lat,
                   max(config.confirm_s, config.confirm_frames * dt) + lat,
                   max(config.init_span_s, config.init_span_frames * dt))


@dataclass
class TrackHealth:
    n_corrections: int = 0
    n_inits: int = 0
    n_init_failures: int = 0
    n_lost: int = 0
    last_init_failure: str = ""
    loss_reason: LossReason = LossReason.NONE
    loss_detail: str = ""  # the loss reason with its numbers, for people
    last_nis: float = float("nan")
    last_dof: int = 0
    markers_used: dict = field(default_factory=dict)  # camera -> count at its last frame
    rejected: dict = field(default_factory=dict)  # camera -> rejected blobs at its last frame
    rejected_total: int = 0
    # quality of the last correction of each camera: camera -> (sum of squared post-fit pixel residuals,
    # the same in mm at the markers' depths, blobs); its RMS over the cameras
    quality: dict = field(default_factory=dict)
    rms_px: float = float("nan")
    rms_mm: float = float("nan")

    def set_quality(self, camera: int, ss_px2: float, ss_mm2: float, n: int) -> None:
        q = self.quality
        q[camera] = (ss_px2, ss_mm2, n)
        a = b = 0.0
        n_all = 0
        for v in q.values():  # (one loop: the sums are those of sum() over the values, in the same order)
            a += v[0]
            b += v[1]
            n_all += v[2]
        if n_all:
            self.rms_px = math.sqrt(a / n_all)
            self.rms_mm = math.sqrt(b / n_all)
        else:
            self.rms_px = self.rms_mm = float("nan")


class Track:
    """The track of body ``name`` (sensor unit ``unit_index`` of ``rig``) with ``filter`` (``None``:
    the optical tracker gives the poses). ``config`` is a :class:`fusion.tracker.TrackerConfig`.

    What the tracker's camera path asks of every track (:class:`fusion.tool_track.ToolTrack` has the
    same): :meth:`prepare` (move to a frame's time), :meth:`gating` (predicted markers and ``S``),
    :meth:`correct` (one camera's labelled blobs), :meth:`redo_imu` (a roll-back's re-application),
    :meth:`snapshot` / :meth:`restore`, then :meth:`after_correction` (status)."""

    kind = "sensor_unit"

    def __init__(self, name: str, rig, unit_index: int, filter: InertialFilter | None, config,
                 optical: OpticalTracker):
        self.name = name
        self.rig = rig
        self.unit_index = unit_index
        self.filter = filter
        self.config = config
        self.optical = optical  # pose from one exposure (initialisation, the optical path)
        self._n_markers = optical.unit.n_markers
        self.report_sink = None  # callable receiving every correction's report (Tracker(report_sink=))
        self.latency_s = max([0.0] + [getattr(c, "time_offset_s", 0.0) for c in rig.cameras])
        self.timeouts = TrackTimeouts.from_interval(config, None, self.latency_s)
        self._nis_limits: dict[int, float] = {}
        self.reset()

    def reset(self) -> None:
        """Back to ``initialising``; forget the biases too."""
        self.status = TrackStatus.INITIALISING
        self.initialized = False
        self.health = TrackHealth()
        self._exposures: deque[list[CameraObservation]] = deque(maxlen=self.config.init_exposures)
        self._biases = None  # (a_b, w_b, P_ba, P_bw) kept across a loss of track
        self._init_failures_run = 0
        self._next_init_t = -math.inf
        self.later_imu: list[ImuSample] = []
        self._restart_status()
        self.optical.reset()

    def _restart_status(self) -> None:
        self._last_used_t = -math.inf  # device time of the last correction that used a marker
        self._rejected_run = 0
        self._nis_window: deque[tuple[float, int]] = deque(maxlen=self.config.nis_window)
        self._nis_sums = (0.0, 0)
        self._diverged = ""
        self.tracking_since = math.inf

    def set_frame_interval(self, interval_s: float | None) -> None:
        """The camera frame interval measured from the device time stamps (see :class:`TrackTimeouts`)."""
        self.timeouts = TrackTimeouts.from_interval(self.config, interval_s, self.latency_s)

    @property
    def active(self) -> bool:
        """Whether the filter runs (initialised and not lost)."""
        return self.initialized and self.status != TrackStatus.LOST

    @property
    def n_markers(self) -> int:
        return self._n_markers

    # ------------------------------------------------------------------ the camera path

    def prepare(self, t_s: float, next_imu: ImuSample | None = None) -> bool:
        """Move the filter to a frame at ``t_s`` (the input interpolated towards ``next_imu`` when known,
        else held past the last sample: :meth:`fusion.filter_base.InertialFilter.propagate_to`); whether
        it can take it."""
        self.filter.propagate_to(t_s, next_imu)
        return True

    def gating(self, camera: int):
        """``(uv (n, 2), Hp (n, 2, 6), depth (n,), S (n, 2, 2))`` of every marker (the filter's)."""
        return self.filter.gating(camera)

    @property
    def min_depth_m(self) -> float:
        return self.filter.params.min_depth_m

    def correct(self, t_s: float, camera: int, uv_px: np.ndarray, marker_idx: np.ndarray) -> CorrectionReport:
        """Correct with one camera's labelled blobs and keep the post-fit residual (quality)."""
        f = self.filter
        # the correction and the post-fit pixels of the markers used only (not predict_markers: every
        # marker and its 2 x 15 Jacobian) in one compiled call; the same kernels, the same sums
        rep, quality = f.correct_post_fit(t_s, camera, np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 2),
                                          np.ascontiguousarray(marker_idx, dtype=np.int64).reshape(-1))
        if quality is not None:
            self.health.set_quality(camera, *quality)
        return rep

    def redo_imu(self, imu: ImuSample) -> None:
        """An IMU sample re-applied after a roll-back."""
        self.filter.propagate(imu)

    def snapshot(self):
        return self.filter.snapshot()

    def restore(self, snap) -> None:
        self.filter.restore(snap)

    # ------------------------------------------------------------------ initialisation

    def _init_failed(self, t: float, reason: str) -> None:
        """An initialisation attempt at ``t`` failed: counted, and the next one backs off
        exponentially after ``init_retry_free`` free retries (failed attempts cost milliseconds)."""
        cfg = self.config
        h = self.health
        h.n_init_failures += 1
        h.last_init_failure = reason
        self._init_failures_run += 1
        n = self._init_failures_run
        wait = min(cfg.init_retry_max_s, cfg.init_retry_s * 2 ** max(0, n - cfg.init_retry_free))
        self._next_init_t = t + wait if n > cfg.init_retry_free else -math.inf

    def _init_succeeded(self) -> None:
        self._init_failures_run = 0
        self._next_init_t = -math.inf

    def try_initialise(self, exposure: list[CameraObservation], imu_recent: Sequence[ImuSample],
                       sigma_for_fits=None, defer_later: bool = False):
        """Offer an exposure to the initialisation (with the back-off); the
        :class:`fusion.init.InitResult` when the track started, else ``None``. ``imu_recent`` the
        samples since at least the oldest exposure of the span; ``sigma_for_fits`` see
        :func:`fusion.init.initialise`. ``defer_later``: leave the filter at the exposure and put the
        samples taken after it in :attr:`later_imu` for the caller to apply (and log for roll-back:
        with a camera latency the next frame is exposed before the latest of them)."""
        h = self.health
        self._exposures.append(exposure)
        t = exposure[0].t_s
        if max(len(o.uv_px) for o in exposure) < 3:  # nothing to try: not an attempt, no back-off
            h.last_init_failure = "fewer than 3 blobs in every camera"
            return None
        if t < self._next_init_t:  # failed attempts cost milliseconds: back off while nothing fits
            return None
        imu = list(imu_recent)
        biases = None if self._biases is None else self._biases[:2]
        res = initialise(self.rig, list(self._exposures), imu[-25:], tracker=self.optical, unit_index=self.unit_index,
                         imu_span=imu, require_velocity=True, sigma_for_fits=sigma_for_fits, biases=biases,
                         max_span_s=self.timeouts.init_span_s)
        if not res.ok and res.extra.get("waiting"):  # moving, one pose: the next exposure gives the velocity
            h.last_init_failure = res.reason
            return None
        if not res.ok:
            self._init_failed(t, res.reason)
            return None
        self._init_succeeded()
        f = self.filter
        state, P0 = res.state, res.P0.copy()
        if self._biases is not None:  # a re-initialisation keeps what was learnt of the biases
            ba, bw, Pba, Pbw = self._biases
            state.a_b_B_m_s2, state.w_b_B_rad_s = ba, bw
            P0[IDX_BA, IDX_BA], P0[IDX_BW, IDX_BW] = Pba, Pbw
        f.initialize(res.t_s, state, P0)
        tol = f.params.time_tol_s
        last = [s for s in imu_recent if s.t_s <= res.t_s + tol]
        if last:  # hold the latest sample (propagating to the filter's own time only holds it)
            f.propagate(last[-1])
        self.later_imu = [s for s in imu_recent if s.t_s > res.t_s + tol]
        if not defer_later:
            for s in self.later_imu:
                f.propagate(s)
            self.later_imu = []
        self._exposures.clear()
        self._started(res.t_s)
        return res

    def _started(self, t_s: float) -> None:
        """The bookkeeping of a start at ``t_s`` (both kinds of track): tracking from there, the
        status machine afresh."""
        self._restart_status()
        self._last_used_t = t_s
        self.tracking_since = t_s
        self.initialized = True
        self.status = TrackStatus.TRACKING
        h = self.health
        h.n_inits += 1
        h.last_init_failure = ""

    # ------------------------------------------------------------------ corrections and status

    def after_correction(self, camera: int, rep: CorrectionReport, n_blobs: int) -> None:
        """Book one camera's correction (``n_used = 0``: nothing associated) and update the status."""
        if self.report_sink is not None:
            self.report_sink(rep)
        h = self.health
        h.markers_used[camera] = rep.n_used
        if rep.n_used == 0 and h.quality.get(camera, (0, 0, 0))[2]:
            h.set_quality(camera, 0.0, 0.0, 0)
        h.rejected[camera] = rep.n_rejected
        h.rejected_total += rep.n_rejected
        if rep.n_used > 0:
            h.n_corrections += 1
            h.last_nis, h.last_dof = rep.nis, rep.dof
            w = self._nis_window
            nis, dof = self._nis_sums
            if len(w) == w.maxlen:
                n0, d0 = w[0]
                nis, dof = nis - n0, dof - d0
            w.append((rep.nis, rep.dof))
            self._nis_sums = (nis + rep.nis, dof + rep.dof)
            if len(w) == w.maxlen and self._nis_sums[0] > self._nis_limit(self._nis_sums[1]):
                self._diverged = f"divergence: NIS {self._nis_sums[0]:.0f} over {self._nis_sums[1]} dof"
            self._last_used_t = max(self._last_used_t, rep.t_s)
            self._rejected_run = 0
        elif n_blobs >= 3:
            self._rejected_run += 1
        self.update_status(self.filter.t_s)

    def nis_mean(self) -> float:
        nis, dof = self._nis_sums
        return nis / dof if dof else float("nan")

    def _nis_limit(self, dof: int) -> float:
        lim = self._nis_limits.get(dof)
        if lim is None:
            cfg = self.config
            lim = self._nis_limits[dof] = max(chi2_isf(cfg.nis_alpha, dof), cfg.nis_divergence_ratio * dof)
        return lim

    def update_status(self, t_s: float, P_pose: np.ndarray | None = None) -> None:
        """The status machine at device time ``t_s`` (``P_pose`` if already at hand)."""
        if not self.active:
            return
        cfg = self.config
        since = t_s - self._last_used_t
        if P_pose is None:
            P_pose = self.filter.pose_covariance()
        # sqrt of the trace bounds the largest axis from above and is 20x cheaper than eigvalsh
        sigma_max = math.sqrt(max(float(P_pose[0, 0] + P_pose[1, 1] + P_pose[2, 2]), 0.0))
        if since > self.timeouts.lost_after_s:
            self.lose(LossReason.NO_MARKERS, f"no marker used for {since:.2f} s")
        elif sigma_max > cfg.max_sigma_p_m and since > self.timeouts.confirm_s:
            self.lose(LossReason.UNCERTAINTY, f"position uncertainty {sigma_max * 1e3:.0f} mm")
        elif self._rejected_run >= cfg.max_rejected_frames:
            self.lose(LossReason.UNASSOCIATED, f"blobs seen but none associated in {self._rejected_run} frames")
        elif self._diverged:
            self.lose(LossReason.DIVERGENCE, self._diverged)
        elif since > self.timeouts.coast_after_s:
            self.status = TrackStatus.COASTING
        else:
            if self.status != TrackStatus.TRACKING:
                self.tracking_since = t_s
            self.status = TrackStatus.TRACKING

    def lose(self, reason: LossReason, detail: str = "") -> None:
        """Declare the track lost (both kinds of track); see :meth:`_on_lost`."""
        self.status = TrackStatus.LOST
        h = self.health
        h.n_lost += 1
        h.loss_reason = reason
        h.loss_detail = detail or reason.value
        self._exposures.clear()
        self._on_lost(reason)

    def _on_lost(self, reason: LossReason) -> None:
        """The inertial filter's biases are kept across the loss when ``reason`` allows."""
        f = self.filter
        if reason.keeps_biases and f is not None:
            P = f.covariance_common()
            x = f.state
            self._biases = (x.a_b_B_m_s2, x.w_b_B_rad_s, P[IDX_BA, IDX_BA], P[IDX_BW, IDX_BW])
        else:
            self._biases = None

    # ------------------------------------------------------------------ output

    def body_state(self, out: np.ndarray, n_cameras: int, tip_X_m: np.ndarray | None = None) -> BodyState:
        """This body at the filter's time from ``out`` (:meth:`InertialFilter.propagate_pose`: the
        state, then the pose covariance)."""
        return self.body_state_of(out, self.filter.t_s, self.row_context(n_cameras), tip_X_m)

    def row_context(self, n_cameras: int) -> tuple:
        """What an estimate takes from the track beside the filter's row (constant between two
        camera frames): ``(status, markers used per camera, rms_px, rms_mm, nis, nis_dof, time of
        the last marker used, loss reason)``."""
        h = self.health
        mu = h.markers_used
        return (self.status, tuple([mu.get(c, 0) for c in range(n_cameras)]), h.rms_px, h.rms_mm, h.last_nis,
                h.last_dof, self._last_used_t, h.loss_reason)

    def body_state_of(self, out: np.ndarray, t: float, ctx: tuple, tip_X_m: np.ndarray | None = None) -> BodyState:
        """:meth:`body_state` from a row ``out`` at filter time ``t`` and a :meth:`row_context`
        (the replay's estimates built on demand, :class:`fusion.estimate_rows.EstimateRows`)."""
        status, mu, rms_px, rms_mm, nis, dof, last_used_t, loss_reason = ctx
        p, q, P_pose = out[0:3], out[6:10], out[16:52].reshape(6, 6)
        tip = None
        if tip_X_m is not None:
            tip = Tip(*_k.tip_q(p, q, P_pose, tip_X_m))
        return BodyState(self.name, self.kind, t, p, q, P_pose, status, self._n_markers, mu, rms_px, rms_mm, nis,
                         dof, t - last_used_t, loss_reason, tip)

    def estimate(self, out: np.ndarray, filter_name: str, bodies: tuple, relative: tuple = (),
                 reference: str | None = None) -> Estimate:
        """The filter's current estimate from ``out`` (see :meth:`body_state`) with everything a caller
        publishes (``bodies``, this body first / ``relative`` / ``reference``: see
        :class:`fusion.types.Estimate`)."""
        h = self.health
        b = bodies[0]
        f = self.filter
        if f.n_time_offsets:  # the online camera time offset (FilterParams.estimate_time_offset)
            td, td_sd = f.time_offsets()
            return make_estimate(f.t_s, b.p_C, b.q_XC, out[3:6], out[10:13], out[13:16], b.P_pose, self.status,
                                 h.last_nis, b.markers_used, h.last_dof, h.loss_reason, filter_name, self.name, bodies,
                                 relative, reference, td, td_sd)
        return make_estimate(f.t_s, b.p_C, b.q_XC, out[3:6], out[10:13], out[13:16], b.P_pose, self.status,
                             h.last_nis, b.markers_used, h.last_dof, h.loss_reason, filter_name, self.name, bodies,
                             relative, reference)

    def estimate_of(self, out: np.ndarray, t: float, ctx: tuple, filter_name: str,
                    tip_X_m: np.ndarray | None = None) -> Estimate:
        """:meth:`estimate` of the body alone (no tools, no time offsets) from a row and a
        :meth:`row_context`: the same object as the per-sample path's."""
        b = self.body_state_of(out, t, ctx, tip_X_m)
        status, _, _, _, nis, dof, _, loss_reason = ctx
        return make_estimate(t, b.p_C, b.q_XC, out[3:6], out[10:13], out[13:16], b.P_pose, status, nis,
                             b.markers_used, dof, loss_reason, filter_name, self.name, (b,), (), None)
