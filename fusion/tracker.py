"""The tracker: a filter plus association, initialisation, health and recovery (pure, no I/O).

The thesis assumed labelled blobs and a start within 20 mm of the truth; a
tracker must do without either. Per input, in device-time order:

IMU sample (:meth:`Tracker.on_imu`)
    While tracking, one prediction (:meth:`fusion.filter_base.InertialFilter.propagate`)
    and one :class:`fusion.types.Estimate` at the IMU rate. Before the first
    initialisation nothing is estimated (``None``); the latest samples are
    kept for the static/gravity check of the initialisation.

Camera frame (:meth:`Tracker.on_camera`)
    Direct filters (``riekf``, ``liekf``, ``mekf``): propagate to the frame's
    own time stamp, predict every marker and its innovation covariance,
    associate the unlabelled blobs by Mahalanobis gating and optimal
    assignment (:func:`fusion.association.associate`), correct with the
    associated subset (one marker in one camera is a valid update). Cameras
    are corrected one after the other (sequential update: equal to a joint
    one for independent pixel noise, and available as soon as a frame is).
    Indirect RIEKF: the frames of one exposure are collected, stereo-matched
    and triangulated (:mod:`fusion.stereo`), the 3D points associated with the
    predicted markers by a 3-dof Mahalanobis gate and corrected as points.
    Optical: each exposure gives a pose (:class:`fusion.optical.OpticalTracker`),
    one estimate per exposure.

Out-of-sequence frames
    A camera frame older than the filter time (its bytes arrived after IMU
    samples that were taken later, e.g. camera readout latency) is not thrown
    away: the filter is rolled back to the last snapshot before the frame
    (one every ``snapshot_every`` IMU samples, kept for ``oosm_history_s``)
    and every input applied since, IMU samples and camera frames alike, is
    re-applied in device-time order with the late frame in its place, so no
    correction made in between is lost. Estimates already emitted are not
    revised; the next one carries the correction. The indirect filter rolls
    back the same way for a late exposure (all its frames at once). Re-applied
    frames do not enter the pixel-noise estimate a second time. This is also
    how a camera latency is compensated: :mod:`pipeline.inputs` stamps each
    frame at its exposure, ``t - cameras[i].time_offset_s``, so with a latency
    every frame arrives out of sequence (``oosm_history_s`` bounds the offset).

Status
    ``initialising`` until an exposure yields a pose (:func:`fusion.init.initialise`:
    stereo matching, triangulation, model correspondence, absolute orientation,
    gravity check; monocular PnP fallback); ``tracking`` while corrections
    arrive; ``coasting`` when no marker was used for ``coast_after_s`` (IMU
    only, the covariance grows); ``lost`` when coasting lasts ``lost_after_s``,
    the position uncertainty exceeds ``max_sigma_p_m``, the NIS over the last
    corrections is implausible (divergence), or blobs are seen but none
    associates for ``max_rejected_frames`` frames. A lost tracker tries to
    re-initialise on every exposure with >= 3 blobs in a camera, keeping its
    bias estimates; after ``init_retry_free`` failures in a row the attempts
    back off (doubling up to ``init_retry_max_s``), so that blobs that never fit
    the marker model (a calibration target, reflections) cannot starve the
    IMU path of time.

Pixel noise (better than the thesis's guess)
    The thesis tuned the pixel noise by hand (``xi_y = 1.5 px/sqrt(Hz)``, i.e.
    10.6 px at 50 Hz, 5.1.5.3) because the Wiimote sensor has no datasheet. A
    tuning 25 times too large makes the filter lean on the IMU and costs
    accuracy (2.0 mm instead of 0.4 mm on the shared sample) while its
    covariance is far too pessimistic. With ``adaptive_pixel_noise`` the
    tracker starts from the rig's tuning and estimates the pixel variance, not
    from the innovations (covariance matching, ``E[y y^T] =
    H P H^T + R`` would feed the filter's own, mis-tuned ``P`` back into the
    estimate) but from the redundancy of each frame: the blobs of one camera
    (k >= 4 markers) are fitted by a least-squares pose correction linearised
    at the prediction, and the residual sum of squares over its ``2k - 6``
    degrees of freedom estimates the pixel variance whatever the filter's
    covariance; summed over a running window, from 0.3 s of tracking on
    (the first value after ~40 frames, then one frame in three). It is seeded
    at each initialisation by the initialisation's own pose fits (stereo, 10
    dof per exposure), so the filter runs on the data's noise from its first
    correction, not on the rig's tuning (see :meth:`Tracker._seed_noise`). The filter's
    ``sigma_px`` follows,
    bounded below by the quantisation noise of the blob coordinates (``q^2/12``
    with ``q`` detected from the data: whole pixels or 1/16 px) plus a floor, and
    above by the rig's tuning. Only associated (gated) blobs enter the estimate.
    The optical tracker's covariance uses the same estimate from its own pose
    fits, and the indirect filter's triangulation the filter's.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit
from scipy.stats import chi2

from fusion.association import Association, assign, associate, chi2_gate
from fusion.filter_base import InertialFilter
from fusion.init import initialise
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.optical import OpticalTracker
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.indirect import IndirectRIEKF
from fusion.stereo import match_pair, triangulate
from fusion.types import (
    IDX_BA,
    IDX_BW,
    IDX_P,
    IDX_TH,
    CameraObservation,
    CorrectionReport,
    Estimate,
    ImuSample,
    TrackStatus,
)

FILTER_CLASSES: dict[str, type[InertialFilter]] = {
    "riekf": RIEKF,
    "liekf": LIEKF,
    "mekf": MEKF,
    "riekf-indirect": IndirectRIEKF,
}
FILTERS: tuple[str, ...] = (*FILTER_CLASSES, "optical")
_EMPTY = np.zeros(0, dtype=np.intp)
_EMPTY_F = np.zeros(0)


@dataclass(frozen=True)
class _Exposure:
    """The frames of one exposure as one input of the indirect filter (logged for roll-back)."""

    t_s: float
    frames: tuple


@dataclass(frozen=True)
class TrackerConfig:
    gate_prob: float = 0.999  # association gate (chi-square probability)
    ambiguity_margin_d2: float = 9.21  # refuse ambiguous pairs (see fusion.association)
    coast_after_s: float = 0.1  # no marker used for this long -> coasting
    lost_after_s: float = 1.0  # coasting for this long -> lost
    max_sigma_p_m: float = 0.05  # position 1-sigma (largest axis) above this -> lost
    nis_window: int = 20  # corrections in the divergence test
    nis_alpha: float = 1e-4  # false-alarm probability of the divergence test
    nis_divergence_ratio: float = 5.0  # ... and the NIS must exceed this many times its dof (a
    # mis-tuned noise gives a ratio of 1-3; a diverged filter one of tens to thousands)
    max_rejected_frames: int = 10  # frames with >= 3 blobs but nothing associated -> lost
    oosm_history_s: float = 0.3  # how far back an out-of-sequence frame may reach
    snapshot_every: int = 5  # IMU samples between roll-back snapshots (re-application covers the rest)
    exposure_tol_s: float = 0.002  # frames closer than this belong to one exposure
    init_exposures: int = 3  # exposures handed to the initialisation (velocity by finite difference)
    init_retry_free: int = 5  # failed initialisations tried on every exposure; then back off ...
    init_retry_s: float = 0.04  # ... doubling from this (device time) ...
    init_retry_max_s: float = 0.3  # ... up to this, until one succeeds (a few ms each: never starve the IMU)
    stereo_gate_px: float = 4.0  # epipolar gate of the indirect filter's stereo matching
    # Pixel noise estimated from the redundancy of each frame (see the module docstring)
    adaptive_pixel_noise: bool = True
    noise_settle_s: float = 0.3  # tracking time before frames enter the estimate (the fit is linearised
    # at the prediction: it needs a track within millimetres, not a converged filter)
    noise_min_dof: int = 80  # residual degrees of freedom before the first update (sigma^2 to ~16 %)
    noise_update_every_early: int = 5  # frames between updates until the window is full
    noise_window: int = 2000  # residual degrees of freedom in the running estimate (~5 s at 2 x 4 markers)
    noise_update_every: int = 25  # frames between updates of the filter's sigma_px
    noise_subsample: int = 3  # one frame in this many enters the estimate (it needs no more)
    noise_floor_px: float = 0.05  # sensor noise floor added to the quantisation noise


@dataclass
class _Health:
    n_imu: int = 0
    n_frames: int = 0
    n_corrections: int = 0
    n_inits: int = 0
    n_init_failures: int = 0
    n_lost: int = 0
    n_oosm: int = 0  # out-of-sequence frames applied by roll-back
    n_too_late: int = 0  # out-of-sequence frames older than the history (dropped)
    last_init_reason: str = ""
    lost_reason: str = ""
    last_nis: float = float("nan")
    last_dof: int = 0
    markers_used: dict = field(default_factory=dict)  # camera -> count at its last frame
    rejected: dict = field(default_factory=dict)  # camera -> rejected blobs at its last frame
    rejected_total: int = 0


@njit(cache=True, nogil=True)
def _fit_rss(Hp, y):  # pragma: no cover - compiled
    """Residual sum of squares of the least-squares fit ``y ~ Hp d`` by the normal equations
    (``|y|^2 - b^T (H^T H)^-1 b``; 6 unknowns, well conditioned for k >= 4 markers); nan if singular."""
    b = Hp.T @ y
    N = Hp.T @ Hp
    L = np.linalg.cholesky(N) if np.all(np.isfinite(N)) else np.full((6, 6), np.nan)
    z = np.linalg.solve(L, b)
    r = float(y @ y - z @ z)
    return max(r, 0.0) if np.isfinite(r) else np.nan


def warm_up() -> None:
    """Load (or compile, once per machine) every compiled kernel a tracker uses, so that the first
    frames are not slow and a timed section measures steady state."""
    from fusion.filter_base import warm_up as warm_filters

    warm_filters()
    _fit_rss(np.eye(8, 6), np.ones(8))
    associate(np.zeros((1, 2)), np.zeros((1, 2)), np.eye(2)[None], gate_d2=1.0)


class Tracker:
    """One Sensor Unit: filter ``filter_name`` (one of :data:`FILTERS`) on the rig ``rig``."""

    FILTERS = FILTERS

    def __init__(self, rig, filter_name: str = "riekf", params: FilterParams | None = None,
                 config: TrackerConfig | None = None, unit_index: int = 0):
        if filter_name not in FILTERS:
            raise ValueError(f"unknown filter {filter_name!r}; choose one of {', '.join(FILTERS)}")
        self.rig = rig
        self.filter_name = filter_name
        self.params = params if params is not None else FilterParams.from_rig(rig)
        self.config = config or TrackerConfig()
        self.unit_index = unit_index
        self._gate2 = chi2_gate(self.config.gate_prob, 2)
        self._gate3 = chi2_gate(self.config.gate_prob, 3)
        self._nis_limits: dict[int, float] = {}
        self._n_cam = len(rig.cameras)
        self._leads = any(c.time_offset_s < 0 for c in rig.cameras)  # frames may be exposed after their stamp
        self._optical = OpticalTracker(rig, unit_index, sigma_px=self.params.sigma_px)
        self.filter: InertialFilter | None = None
        if filter_name != "optical":
            self.filter = FILTER_CLASSES[filter_name](rig, self.params,
                                                      markers_B_m=rig.sensor_units[unit_index].markers_B_m)
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget everything: back to ``initialising``."""
        self.status = TrackStatus.INITIALISING
        self.health_ = _Health()
        self._imu_recent: deque[ImuSample] = deque(maxlen=64)
        self._exposures: deque[list[CameraObservation]] = deque(maxlen=self.config.init_exposures)
        self._pending: list[CameraObservation] = []  # frames of the exposure being collected
        self._history: deque = deque()  # (seq, t_s, snapshot) every few IMU steps, for roll-back
        self._log: deque = deque()  # (seq, t_s, input) of every input applied, for re-application
        self._seq = 0  # inputs applied so far (orders the log against the snapshots)
        self._redoing = False  # re-applying the log after a roll-back
        self._ahead: list[CameraObservation] = []  # frames exposed after the latest IMU sample (negative offset)
        self._imu_count = 0
        self._last_used_t = -math.inf  # device time of the last correction that used a marker
        self._rejected_run = 0
        self._nis_window: deque[tuple[float, int]] = deque(maxlen=self.config.nis_window)
        self._diverged = ""  # reason, set by _check_divergence
        self._nis_sums = (0.0, 0)  # running sums over the window
        self._optical_prev = None
        self._optical_new = False
        self._optical.reset()
        self._biases = None  # (a_b, w_b, P_ba, P_bw) kept across a loss of track
        self._init_failures_run = 0
        self._next_init_t = -math.inf
        self._noise_sum = 0.0  # running sum of y_i^2 - (H P H^T)_ii (px^2)
        self._noise_n = 0
        self._noise_frames = 0
        self._noise_calls = 0
        self._coords_seen = 0
        self._coords_integer = 0
        self._tracking_since = math.inf
        self._first_fix_pending = False  # initialised, fewer than two exposures corrected since
        self._first_fix_t = math.nan
        self.last_estimate: Estimate | None = None
        self.initialized = False

    def set_rig(self, rig) -> None:
        """Take a new calibration (e.g. newly activated in storage); the track restarts."""
        self.__init__(rig, self.filter_name, replace(self.params), self.config, self.unit_index)

    def health(self) -> dict:
        h = self.health_
        f = self.filter
        out = {
            "filter": self.filter_name,
            "status": self.status.value,
            "nis": h.last_nis,
            "nis_dof": h.last_dof,
            "nis_mean_window": self._nis_mean(),
            "markers_used": dict(h.markers_used),
            "rejected_blobs": dict(h.rejected),
            "rejected_blobs_total": h.rejected_total,
            "imu_samples": h.n_imu,
            "camera_frames": h.n_frames,
            "corrections": h.n_corrections,
            "initialisations": h.n_inits,
            "init_failures": h.n_init_failures,
            "last_init_failure": h.last_init_reason,
            "losses": h.n_lost,
            "lost_reason": h.lost_reason,
            "out_of_sequence_applied": h.n_oosm,
            "out_of_sequence_dropped": h.n_too_late,
        }
        out["sigma_px"] = f.params.sigma_px if f is not None else self._optical.sigma_px
        if f is not None and self.initialized:
            out.update(filter_gaps=f.n_gaps, filter_out_of_order=f.n_out_of_order, filter_bad_updates=f.n_bad_update)
        return out

    def _nis_mean(self) -> float:
        nis, dof = self._nis_sums
        return nis / dof if dof else float("nan")

    # ------------------------------------------------------------------ inputs

    def step(self, inp) -> Estimate | None:
        """Feed one input; the estimate it produced (per IMU sample for inertial filters, per
        exposure for the optical tracker), or ``None``."""
        if isinstance(inp, ImuSample):
            return self.on_imu(inp)
        if isinstance(inp, CameraObservation):
            self.on_camera(inp)
            if self.filter is None and self._optical_new:
                return self.last_estimate
            return None
        raise TypeError(f"not a tracker input: {type(inp).__name__}")

    def on_imu(self, imu: ImuSample) -> Estimate | None:
        self.health_.n_imu += 1
        self._imu_recent.append(imu)
        f = self.filter
        if f is None or not self.initialized:
            return None
        if not f.propagate(imu):
            if imu.t_s < f.t_s - f.params.time_tol_s:
                return None  # out of order: ignored by the filter
        self._remember(imu)
        while self._ahead and self._ahead[0].t_s <= f.t_s + f.params.time_tol_s:
            self._camera_inertial(self._ahead.pop(0))  # the IMU has caught up with a held frame
        P_pose = f.pose_covariance()
        self._update_status(imu.t_s, P_pose)
        est = self._estimate(P_pose)
        self.last_estimate = est
        return est

    def on_camera(self, obs: CameraObservation) -> CorrectionReport | None:
        """Process one camera frame; the correction it made (direct filters), else ``None``."""
        self.health_.n_frames += 1
        self._optical_new = False
        if self.filter is None:
            return self._on_camera_optical(obs)
        f = self.filter
        if (self._leads and self.initialized and self.status != TrackStatus.LOST
                and f.t_s + f.params.time_tol_s < obs.t_s <= f.t_s + self.config.oosm_history_s):
            # A negative rig offset (a frame stamped before its exposure): the frame is exposed after the
            # latest IMU sample. Correcting now would propagate past the IMU samples still to come, which the
            # filter then ignores as out of order; it waits for them instead and is fitted in late.
            self._ahead.append(obs)
            self._ahead.sort(key=lambda o: o.t_s)
            return None
        return self._camera_inertial(obs)

    def _camera_inertial(self, obs: CameraObservation) -> CorrectionReport | None:
        if not self.initialized or self.status == TrackStatus.LOST:
            self._collect_for_init(obs)
            return None
        if self.filter.measurement == "points":
            return self._on_camera_indirect(obs)
        return self._correct_direct(obs)

    # ------------------------------------------------------------------ direct filters

    def _correct_direct(self, obs: CameraObservation) -> CorrectionReport | None:
        f = self.filter
        if obs.t_s < f.t_s - f.params.time_tol_s:
            rep = self._out_of_sequence(obs)
            self._after_correction(obs, rep)
            return rep
        rep = self._associate_and_correct(obs)
        self._remember(obs)
        self._after_correction(obs, rep)
        return rep

    def _associate_and_correct(self, obs: CameraObservation) -> CorrectionReport:
        f = self.filter
        cam = obs.camera
        uv = np.asarray(obs.uv_px, dtype=float).reshape(-1, 2)
        if not 0 <= cam < len(self.rig.cameras):
            return CorrectionReport(obs.t_s, cam, 0, len(uv), float("nan"), 0)
        f.propagate_to(obs.t_s)
        if len(uv) == 0:
            return CorrectionReport(obs.t_s, cam, 0, 0, float("nan"), 0)
        uv_pred, Hp, depth, S = f.gating(cam)
        a = associate(uv, uv_pred, S, gate_d2=self._gate2, ambiguity_margin_d2=self.config.ambiguity_margin_d2,
                      valid=depth > f.params.min_depth_m)
        if len(a.blob_idx) == 0:
            return CorrectionReport(obs.t_s, cam, 0, len(uv), float("nan"), 0)
        if self.config.adaptive_pixel_noise:
            self._observe_noise(obs.t_s, uv, uv_pred, Hp, a)
        rep = f.correct(obs.t_s, cam, uv[a.blob_idx], a.marker_idx)
        return CorrectionReport(rep.t_s, rep.camera, rep.n_used, rep.n_rejected + len(a.rejected_blob_idx),
                                rep.nis, rep.dof)

    def _observe_noise(self, t_s: float, uv, uv_pred, Hp, a) -> None:
        """Accumulate the redundancy estimate of the pixel variance (see module docstring);
        ``Hp (n, 2, 6)`` are the pose columns ``[dp | dtheta]`` of the measurement Jacobian."""
        cfg = self.config
        if self._redoing:  # a frame re-applied after a roll-back was counted when first applied
            return
        self._count_coords(uv)
        k = len(a.blob_idx)
        self._noise_calls += 1
        steady = self._noise_n >= cfg.noise_window
        # after the first estimate a fraction of the frames suffices (the window then fills in ~30 s)
        thin = self._noise_n >= cfg.noise_min_dof
        if (k < 4 or self.status != TrackStatus.TRACKING or t_s - self._tracking_since < cfg.noise_settle_s
                or (thin and self._noise_calls % cfg.noise_subsample)):
            return
        # least-squares pose fit of this frame alone, linearised at the prediction: the residual
        # has 2k - 6 degrees of freedom whatever the filter's covariance (no feedback of R on R_hat)
        Hk = Hp[a.marker_idx].reshape(2 * k, 6)
        y = (uv[a.blob_idx] - uv_pred[a.marker_idx]).reshape(-1)
        rss = _fit_rss(Hk, y)
        if not rss >= 0.0:
            return
        self._noise_sum += rss
        self._noise_n += 2 * k - 6
        self._noise_frames += 1
        every = max(1, cfg.noise_update_every // cfg.noise_subsample) if steady else cfg.noise_update_every_early
        if thin and not steady:
            every = max(1, every // cfg.noise_subsample)
        if self._noise_frames % every == 0 and self._noise_n >= cfg.noise_min_dof:
            sigma = self._bounded_sigma(self._noise_sum / self._noise_n)
            if abs(sigma - self.filter.params.sigma_px) > 0.002 * sigma:  # replacing params is not free
                self.filter.params = self.filter.params.with_(sigma_px=sigma)
            if self._noise_n > cfg.noise_window:  # forget slowly: a running window
                scale = cfg.noise_window / self._noise_n
                self._noise_sum *= scale
                self._noise_n = int(self._noise_n * scale)

    def _count_coords(self, uv: np.ndarray) -> None:
        """Quantisation of the blob coordinates (whole pixels or finer), from the first 4000."""
        if self._coords_seen < 4000:
            self._coords_seen += uv.size
            self._coords_integer += int(np.count_nonzero(uv == np.round(uv)))

    def _bounded_sigma(self, est_px2: float) -> float:
        """The filter's ``sigma_px`` for an estimated pixel variance: at least the quantisation noise of
        the coordinates (``q^2/12``, ``q`` detected from the data) plus the floor, at most the rig's tuning."""
        q = 1.0 if self._coords_integer >= 0.99 * self._coords_seen else 1.0 / 16.0
        floor2 = q * q / 12.0 + self.config.noise_floor_px ** 2
        return math.sqrt(min(max(est_px2, floor2), self.params.sigma_px ** 2))

    def _seed_noise(self, res, exposures) -> float | None:
        """Seed the pixel-noise estimate with the initialisation's own pose fits and apply it at once;
        the new ``sigma_px``, or ``None`` when there is nothing to seed from.

        The fits are the same redundancy estimate as :meth:`_observe_noise` (the residual sum of
        squares of a least-squares pose fit over its ``2n - 6`` degrees of freedom, independent of
        the filter's covariance), with stereo: one exposure of 4 markers in 2 cameras gives 10 dof, the
        initialisation's 2-3 exposures 20-30 (sigma to ~15 %). Without the seed the filter ran on the
        rig's tuning (10.6 px for the thesis rig, 25 x the data's noise) until the running estimate had
        ``noise_settle_s`` + ``noise_min_dof``, about 0.7 s: the first second leaned on the IMU, and the
        attitude and gyro-bias transient it left still showed 5-10 s later (shared sample, attitude over
        5-10 s: 0.096 deg against 0.091 deg with the noise known; the plain EKF of bench/plain_ekf.py
        with the noise known matches the latter)."""
        if not self.config.adaptive_pixel_noise or self.filter is None:
            return None
        rss, dof = float(res.extra.get("fit_rss_px2", 0.0)), int(res.extra.get("fit_dof", 0))
        if dof <= 0 or not math.isfinite(rss):
            return None
        for e in exposures:
            for o in e:
                self._count_coords(np.asarray(o.uv_px, float))
        self._noise_sum += rss
        self._noise_n += dof
        sigma = self._bounded_sigma(self._noise_sum / self._noise_n)
        self.filter.params = self.filter.params.with_(sigma_px=sigma)
        return sigma

    def _after_correction(self, obs: CameraObservation, rep: CorrectionReport | None) -> None:
        h = self.health_
        if rep is None:
            return
        h.markers_used[obs.camera] = rep.n_used
        h.rejected[obs.camera] = rep.n_rejected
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
            self._check_divergence()
            self._last_used_t = max(self._last_used_t, rep.t_s)
            if self._first_fix_pending:  # the velocity is known once two exposures were corrected
                if not abs(rep.t_s - self._first_fix_t) <= self.config.exposure_tol_s:
                    self._first_fix_pending = math.isnan(self._first_fix_t)
                    self._first_fix_t = rep.t_s
            self._rejected_run = 0
        elif len(obs.uv_px) >= 3:
            self._rejected_run += 1
        self._update_status(self.filter.t_s)

    def _out_of_sequence(self, obs) -> CorrectionReport | None:
        """Roll back to the last snapshot at or before the frame (a ``CameraObservation``, or an
        ``_Exposure`` of the indirect filter), then re-apply, in device-time order, every input
        processed since that snapshot (IMU samples and camera frames) with the late frame in its
        place; the corrections made since are therefore kept, not lost. ``None`` when the frame is
        older than the history (counted); the caller does the status bookkeeping."""
        f = self.filter
        tol = f.params.time_tol_s
        k = len(self._history) - 1
        while k >= 0 and self._history[k][1] > obs.t_s + tol:
            k -= 1
        if k < 0:
            self.health_.n_too_late += 1
            return None
        self.health_.n_oosm += 1
        seq0, t0, snap = self._history[k]
        while len(self._history) > k + 1:  # the later snapshots lack the late frame
            self._history.pop()
        f.restore(snap)
        self._seq += 1
        self._log.append((self._seq, obs.t_s, obs))
        redo = sorted((e for e in self._log if e[0] > seq0), key=lambda e: (e[1], not isinstance(e[2], ImuSample)))
        rep = None
        for _, _, inp in redo:
            if isinstance(inp, ImuSample):
                f.propagate(inp)
                continue
            self._redoing = inp is not obs
            try:
                r = self._points_correction(inp.frames) if isinstance(inp, _Exposure) else self._associate_and_correct(inp)
            finally:
                self._redoing = False
            if inp is obs:
                rep = r
        # the state now holds every input applied so far: keep it as a snapshot. Without it the
        # roll-back points alias with a camera latency: the snapshot every 5th IMU sample falls on
        # the stamp of each 50 Hz frame, whose exposure precedes it, so each late frame removed the
        # only snapshot after the previous one and the re-application grew to the whole history.
        self._history.append((self._seq, f.t_s, f.snapshot()))
        return rep

    def _remember(self, inp) -> None:
        """Log an applied input; every ``snapshot_every`` IMU samples, keep a snapshot."""
        f = self.filter
        self._seq += 1
        self._log.append((self._seq, inp.t_s, inp))
        if isinstance(inp, ImuSample):
            self._imu_count += 1
            if self._imu_count % self.config.snapshot_every == 0 or not self._history:
                self._history.append((self._seq, f.t_s, f.snapshot()))
                horizon = f.t_s - self.config.oosm_history_s
                while len(self._history) > 1 and self._history[1][1] < horizon:
                    self._history.popleft()
                oldest = self._history[0][0]
                while self._log and self._log[0][0] <= oldest:
                    self._log.popleft()

    # ------------------------------------------------------------------ indirect filter

    def _on_camera_indirect(self, obs: CameraObservation) -> CorrectionReport | None:
        exposure = self._gather(obs)
        if exposure is None:
            return None
        return self._correct_indirect(exposure)

    def _gather(self, obs: CameraObservation, tol: float | None = None) -> list[CameraObservation] | None:
        """Collect frames of one exposure; the complete exposure when it is complete (all cameras, or
        a frame of a later exposure arrived), else ``None``."""
        tol = self.config.exposure_tol_s if tol is None else tol
        done = None
        if self._pending and (abs(obs.t_s - self._pending[0].t_s) > tol
                              or any(o.camera == obs.camera for o in self._pending)):
            done, self._pending = self._pending, []
        self._pending.append(obs)
        # one exposure per call: if an older one was just closed, a complete new one waits a call
        if done is None and len(self._pending) >= len(self.rig.cameras):
            done, self._pending = self._pending, []
        return done

    def _correct_indirect(self, exposure: list[CameraObservation]) -> CorrectionReport | None:
        f: IndirectRIEKF = self.filter  # type: ignore[assignment]
        t = exposure[0].t_s
        if t < f.t_s - f.params.time_tol_s:  # late (e.g. a camera latency): roll back like a direct filter
            rep = self._out_of_sequence(_Exposure(t, tuple(exposure)))
            if rep is None:
                return None
        else:
            rep = self._points_correction(exposure)
            self._remember(_Exposure(t, tuple(exposure)))
        for o in exposure:
            self.health_.markers_used[o.camera] = rep.n_used
        self._after_correction(exposure[-1], rep)
        return rep

    def _points_correction(self, exposure) -> CorrectionReport:
        """Stereo-match, triangulate, associate and correct one exposure (no status bookkeeping)."""
        f: IndirectRIEKF = self.filter  # type: ignore[assignment]
        t = exposure[0].t_s
        f.propagate_to(t)
        by_cam = {o.camera: np.asarray(o.uv_px, float).reshape(-1, 2) for o in exposure}
        n_blobs = sum(len(v) for v in by_cam.values())
        cams = self.rig.cameras
        rep = CorrectionReport(t, -1, 0, n_blobs, float("nan"), 0)
        if 0 in by_cam and 1 in by_cam and len(by_cam[0]) and len(by_cam[1]):
            pm = match_pair(cams[0], cams[1], by_cam[0], by_cam[1], gate_px=self.config.stereo_gate_px)
            if len(pm.idx_a):
                uv_views = [by_cam[0][pm.idx_a], by_cam[1][pm.idx_b]]
                tri = triangulate([cams[0], cams[1]], uv_views, sigma_px=f.params.sigma_px)
                X, C = tri.X_C, tri.cov_C
                m_hat, H = f.predict_points()
                P = f.P
                d2 = np.full((len(X), len(m_hat)), np.inf)
                for j in range(len(m_hat)):
                    S = H[j] @ P @ H[j].T
                    for i in range(len(X)):
                        e = X[i] - m_hat[j]
                        d2[i, j] = float(e @ np.linalg.solve(S + C[i], e))
                a = assign(d2, self._gate3, ambiguity_margin_d2=self.config.ambiguity_margin_d2)
                if len(a.blob_idx) and self.config.adaptive_pixel_noise:
                    # the labelled blobs of each camera feed the same pixel-noise estimate as the direct
                    # filters (their redundancy, before this exposure's correction)
                    for c, idx in ((0, pm.idx_a), (1, pm.idx_b)):
                        uv_pred, Hc, _, _ = f.gating(c)
                        lab = Association(idx[a.blob_idx], a.marker_idx, _EMPTY, _EMPTY_F)
                        self._observe_noise(t, by_cam[c], uv_pred, Hc, lab)
                if len(a.blob_idx):
                    r = f.correct_points(t, X[a.blob_idx], C[a.blob_idx], a.marker_idx)
                    rep = replace(r, n_rejected=n_blobs - 2 * r.n_used)
        return rep

    # ------------------------------------------------------------------ optical tracker

    def _on_camera_optical(self, obs: CameraObservation) -> None:
        exposure = self._gather(obs)
        if exposure is None:
            return None
        pose = self._optical.process(exposure)
        if pose.ok and self.config.adaptive_pixel_noise and pose.n_blobs >= 4:
            # the same redundancy estimate as the filters: the pose fit's residual over 2n - 6 dof
            self._noise_sum += pose.residual_px ** 2 * pose.n_blobs
            self._noise_n += 2 * pose.n_blobs - 6
            if self._noise_n >= self.config.noise_min_dof:
                q = 1.0 if all(np.all(o.uv_px == np.round(o.uv_px)) for o in exposure) else 1.0 / 16.0
                floor2 = q * q / 12.0 + self.config.noise_floor_px ** 2
                est = min(max(self._noise_sum / self._noise_n, floor2), self.params.sigma_px ** 2)
                self._optical.sigma_px = math.sqrt(est)
                if self._noise_n > self.config.noise_window:
                    scale = self.config.noise_window / self._noise_n
                    self._noise_sum *= scale
                    self._noise_n = int(self._noise_n * scale)
        est = self._optical.to_estimate(pose, self._optical_prev)
        if pose.ok:
            self._optical_prev = pose
            self.status = TrackStatus.TRACKING
            self.initialized = True
            self.health_.n_corrections += 1
            self._last_used_t = pose.t_s
        else:
            self.status = TrackStatus.LOST if self.initialized else TrackStatus.INITIALISING
            self.health_.lost_reason = pose.reason
        for cam, lab in enumerate(pose.labels):
            self.health_.markers_used[cam] = len(lab[1])
        self.last_estimate = est
        self._optical_new = True
        return None

    # ------------------------------------------------------------------ initialisation and status

    def _collect_for_init(self, obs: CameraObservation) -> None:
        # Cameras with different latencies (rig cameras[i].time_offset_s) are exposed that far apart:
        # the initialisation still pairs the frames of one trigger (a pose off by the motion in that
        # time, which the filter corrects), or there would be no stereo start at all.
        offsets = [c.time_offset_s for c in self.rig.cameras]
        exposure = self._gather(obs, self.config.exposure_tol_s + max(offsets) - min(offsets))
        if exposure is None:
            return
        self._exposures.append(exposure)
        t = exposure[0].t_s
        if max(len(o.uv_px) for o in exposure) < 3:  # nothing to try: not an attempt, no back-off
            self.health_.last_init_reason = "fewer than 3 blobs in every camera"
            return
        if t < self._next_init_t:  # failed attempts cost milliseconds: back off while nothing fits
            return
        res = initialise(self.rig, list(self._exposures), list(self._imu_recent)[-25:], tracker=self._optical,
                         unit_index=self.unit_index)
        if not res.ok:
            self.health_.n_init_failures += 1
            self.health_.last_init_reason = res.reason
            self._init_failures_run += 1
            cfg = self.config
            wait = min(cfg.init_retry_max_s, cfg.init_retry_s * 2 ** max(0, self._init_failures_run - cfg.init_retry_free))
            self._next_init_t = t + wait if self._init_failures_run > cfg.init_retry_free else -math.inf
            return
        self._init_failures_run = 0
        self._next_init_t = -math.inf
        f = self.filter
        state, P0 = res.state, res.P0.copy()
        sigma = self._seed_noise(res, self._exposures)
        if sigma is not None and self._optical.sigma_px > 0:
            # the initial pose covariance is (J^T J)^-1 sigma^2 of the fit at the optical tracker's sigma:
            # rescale it to the estimated one (the velocity block is left as is: larger, i.e. conservative)
            r2 = (sigma / self._optical.sigma_px) ** 2
            P0[IDX_P, IDX_P] *= r2
            P0[IDX_P, IDX_TH] *= r2
            P0[IDX_TH, IDX_P] *= r2
            P0[IDX_TH, IDX_TH] *= r2
        if self._biases is not None:  # a re-initialisation keeps what was learnt of the biases
            ba, bw, Pba, Pbw = self._biases
            state.a_b_B_m_s2, state.w_b_B_rad_s = ba, bw
            P0[IDX_BA, IDX_BA], P0[IDX_BW, IDX_BW] = Pba, Pbw
        f.initialize(res.t_s, state, P0)
        last = [s for s in self._imu_recent if s.t_s <= res.t_s + f.params.time_tol_s]
        if last:  # hold the latest sample (propagating to the filter's own time only holds it)
            f.propagate(last[-1])
        later = [s for s in self._imu_recent if s.t_s > res.t_s + f.params.time_tol_s]
        # the roll-back starts at the exposure the track starts from, and the samples taken since are
        # logged: with a camera latency the next frame is exposed before the latest of them
        self._history.clear()
        self._log.clear()
        self._history.append((self._seq, f.t_s, f.snapshot()))
        for s in later:
            f.propagate(s)
            self._remember(s)
        self._exposures.clear()
        self._nis_window.clear()
        self._nis_sums = (0.0, 0)
        self._diverged = ""
        self._rejected_run = 0
        self._last_used_t = res.t_s
        self.initialized = True
        self.status = TrackStatus.TRACKING
        self._tracking_since = res.t_s
        self._first_fix_pending, self._first_fix_t = True, math.nan
        self.health_.n_inits += 1
        self.health_.last_init_reason = ""

    def _check_divergence(self) -> None:
        """NIS over the last ``nis_window`` corrections against its bound (on each new correction)."""
        w = self._nis_window
        if len(w) == w.maxlen:
            nis, dof = self._nis_sums
            if nis > self._nis_limit(dof):
                self._diverged = f"divergence: NIS {nis:.0f} over {dof} dof"

    def _nis_limit(self, dof: int) -> float:
        lim = self._nis_limits.get(dof)
        if lim is None:
            lim = self._nis_limits[dof] = max(float(chi2.ppf(1.0 - self.config.nis_alpha, dof)),
                                               self.config.nis_divergence_ratio * dof)
        return lim

    def _update_status(self, t_s: float, P_pose: np.ndarray | None = None) -> None:
        if self.filter is None or not self.initialized or self.status == TrackStatus.LOST:
            return
        cfg = self.config
        reason = ""
        since = t_s - self._last_used_t
        if P_pose is None:
            P_pose = self.filter.pose_covariance()
        # sqrt of the trace bounds the largest axis from above and is 20x cheaper than eigvalsh
        sigma_max = math.sqrt(max(float(P_pose[0, 0] + P_pose[1, 1] + P_pose[2, 2]), 0.0))
        if since > cfg.lost_after_s:
            reason = f"no marker used for {since:.2f} s"
        elif sigma_max > cfg.max_sigma_p_m and not self._first_fix_pending:
            # (not before two exposures were corrected after an initialisation: its velocity may be
            # unknown, 0.5 m/s, and with a camera latency of 30 ms or more that alone passes the bound
            # before the next frames, exposed td before their stamps, can correct it: the track was
            # re-started for ever)
            reason = f"position uncertainty {sigma_max * 1e3:.0f} mm"
        elif self._rejected_run >= cfg.max_rejected_frames:
            reason = f"blobs seen but none associated in {self._rejected_run} frames"
        elif self._diverged:
            reason = self._diverged
        if reason:
            self._lose(reason)
        elif since > cfg.coast_after_s:
            self.status = TrackStatus.COASTING
        else:
            if self.status != TrackStatus.TRACKING:
                self._tracking_since = t_s
            self.status = TrackStatus.TRACKING

    def _lose(self, reason: str) -> None:
        f = self.filter
        self.status = TrackStatus.LOST
        self.health_.n_lost += 1
        self.health_.lost_reason = reason
        P = f.covariance_common()
        x = f.state
        if "divergence" not in reason:
            self._biases = (x.a_b_B_m_s2, x.w_b_B_rad_s, P[IDX_BA, IDX_BA], P[IDX_BW, IDX_BW])
        else:
            self._biases = None
        self._exposures.clear()
        self._pending = []

    def _estimate(self, P_pose: np.ndarray) -> Estimate:
        f = self.filter
        x = f.state
        h = self.health_
        mu = h.markers_used
        return Estimate(f.t_s, x.p_C, x.q_BC, x.v_C, x.a_b_B_m_s2, x.w_b_B_rad_s,
                        P_pose, self.status, h.last_nis, tuple(mu.get(c, 0) for c in range(self._n_cam)))
