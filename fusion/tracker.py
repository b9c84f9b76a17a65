"""The tracker: filters plus association, initialisation, health and recovery (pure, no I/O).

The thesis assumed labelled blobs and a start within 20 mm of the truth; a tracker must do
without either. It is one :meth:`Tracker.step` per input, in device-time order, and each job
lives in its own module:

- :mod:`fusion.track` -- one body's track (filter, status machine, initialisation with back-off,
  loss reasons);
- :mod:`fusion.association` -- blobs to predicted markers (several bodies per frame possible);
- :mod:`fusion.rollback` -- late camera frames applied in their place;
- :mod:`fusion.pixel_noise` -- the pixel noise estimated from the data (one estimator for the
  direct, indirect and optical paths);
- :mod:`fusion.exposure` -- the frames of one instant gathered for the paths that need them.

IMU sample
    Every active track predicts (:meth:`fusion.filter_base.InertialFilter.propagate`) and yields
    one :class:`fusion.types.Estimate` at the IMU rate (the first body's; ``None`` before the
    first initialisation). The latest samples are kept for the initialisation. The Sensor Unit's
    propagation, state and pose covariance are one compiled call
    (:meth:`~fusion.filter_base.InertialFilter.propagate_pose`, :mod:`fusion._track_kernels`) and
    the estimate is built without the frozen dataclass's ``__init__``
    (:func:`fusion.types.make_estimate`): a per-sample cost of small Python calls, not arithmetic.

Camera frame
    Direct filters (``riekf``, ``liekf``, ``mekf``): propagate to the frame's own time stamp,
    predict every marker of every active body and its innovation covariance, associate the
    unlabelled blobs by Mahalanobis gating and optimal assignment across the bodies
    (:func:`fusion.association.associate_bodies`), correct each body with its associated subset
    (one marker in one camera is a valid update). With the Sensor Unit alone (no tools) the
    gating and the association's matching are one compiled call and the several bodies'
    bookkeeping is skipped (:meth:`Tracker._correct_unit`: the same numbers). Cameras are corrected one after the other
    (sequential update: equal to a joint one for independent pixel noise, and available as soon
    as a frame is). Indirect RIEKF: the frames of one exposure are gathered, stereo-matched and
    triangulated (:mod:`fusion.stereo`), the 3D points associated with the predicted markers by
    a 3-dof Mahalanobis gate and corrected as points. Optical: each exposure gives a pose
    (:class:`fusion.optical.OpticalTracker`), one estimate per exposure. A frame older than the
    filter time is applied by roll-back (:mod:`fusion.rollback`; the indirect filter rolls back a
    late exposure, all its frames at once). Re-applied frames do not enter the pixel-noise
    estimate a second time.

Camera latency
    :mod:`pipeline.inputs` moves each frame to its exposure, ``t - cameras[i].time_offset_s``, so
    with a latency every frame arrives out of sequence and is fitted in by the roll-back
    (``oosm_history_s`` bounds the offset); the initialisation leaves the filter at its exposure and
    the samples taken since are logged. A negative offset (a frame stamped before its exposure):
    a frame exposed after the latest IMU sample waits for the IMU. Cameras with different offsets:
    the frames of one trigger are still gathered as one exposure (``exposure_tol_s`` widened by
    the offsets' spread) for the stereo initialisation, the optical tracker and the indirect filter
    (an approximation off by the motion over the spread; the direct filters use each frame at
    its own exposure). The status limits on the age of the last marker grow by the latency
    (:class:`fusion.track.TrackTimeouts`).

Pixel noise (``adaptive_pixel_noise``)
    Starts from the rig's tuning (a prior, not a bound: the estimate may exceed it, up to the
    sanity bound ``noise_ceiling_px``) and follows :class:`fusion.pixel_noise.PixelNoiseEstimator`,
    seeded at each initialisation by the initialisation's own pose fits (stereo: 10 dof per
    exposure; the initial pose covariance uses the same value), then from 0.3 s of tracking on
    the running estimate (only associated blobs enter it). The filter's ``sigma_px`` is
    replaced when the estimate moves; the optical tracker's covariance uses the estimate from its
    own pose fits, and the indirect filter's triangulation the filter's.

Bodies (navigation)
    Tracks are keyed by body name (:attr:`Tracker.tracks`): the rig's Sensor Unit ``unit_index``
    (the inertial filter above) and every optical-only tool of the rig
    (:class:`fusion.tool_track.ToolTrack`: a body filter on the raw blobs, constant velocity;
    ``TrackerConfig.reference_motion`` for the rig's reference, ``tool_motion`` for the others).
    All from the same unlabelled blobs:

    - one association per camera frame across every active body (each blob to at most one marker
      of one body, or to nothing; an ambiguity between two bodies is refused like one within a
      body), gated by each body's own prediction (the inertial filter's, the body filter's);
    - the blobs no active body explains (neither assigned nor inside an active body's gate) are
      gathered into exposures, and only they are offered to the initialisation of the bodies that
      are not tracked (the Sensor Unit first, then the tools in rig order, each one's labelled
      blobs removed before the next tries): a body may enter, leave and return, and its start never
      steals blobs another body explains. The per-exposure optical pose (~20 ms with 12 blobs)
      runs only for bodies that are not tracked, on those blobs;
    - "blobs seen but none associated" (a loss reason) counts only blobs no body took, so a hidden
      Sensor Unit coasts while the tools' blobs are in view;
    - at every IMU sample each tool is predicted to that instant (its status machine runs there),
      and the estimate carries every body (:class:`fusion.types.BodyState`) and, with a rig
      ``reference``, every other body in its frame with tips (:class:`fusion.types.RelativeState`);
      once a tool was tracked the estimates flow even while the Sensor Unit is not (its pose NaN).
    - Optical filter: per exposure, the tools are associated and corrected first, the Sensor Unit's
      optical pose is computed on the blobs left. Indirect filter: the tools take their blobs by
      the same joint pixel association (with the Sensor Unit's predicted markers in it), the
      Sensor Unit's triangulation gets the rest.

    A rig's further Sensor Units (``sensor_units[1:]``) are not tracked: the wire carries one IMU.
    With no tools the tracker does exactly what it did with one body (same estimates).
"""
from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from collections.abc import Callable
from itertools import repeat
from dataclasses import dataclass, replace

import numpy as np

from fusion.assignment import linear_sum_assignment
from fusion.association import Association, assign, associate, associate_bodies, chi2_gate, explained_blobs
from fusion.body_filter import MotionModel
from fusion.estimate_rows import EstimateRows
from fusion.exposure import ExposureGatherer
from fusion.filter_base import InertialFilter
from fusion.filters import FILTERS
from fusion._layout import N_POSE_OUT as N_OUT
from fusion.frame_clock import FrameClock
from fusion.indirect import IndirectRIEKF
from fusion.liekf import LIEKF
from fusion.mekf import MEKF
from fusion.optical import OpticalTracker
from fusion.params import FilterParams
from fusion.pixel_noise import NoiseSchedule, PixelNoiseEstimator, fit_rss
from fusion.riekf import RIEKF
from fusion.relative import body_tip, relative_state
from fusion.rollback import Rollback
from fusion.stereo import match_pair, triangulate
from fusion.tool_track import ToolTrack
from fusion.track import Track
from fusion.types import (
    NAN3,
    NAN4,
    NAN66,
    BodyState,
    CameraObservation,
    CorrectionReport,
    Estimate,
    ImuSample,
    TrackStatus,
)
from fusion import _jit

FILTER_CLASSES: dict[str, type[InertialFilter]] = {
    "riekf": RIEKF,
    "liekf": LIEKF,
    "mekf": MEKF,
    "riekf-indirect": IndirectRIEKF,
}
assert (*FILTER_CLASSES, "optical") == FILTERS, "fusion.filters.FILTERS and the classes disagree"
_EMPTY = np.zeros(0, dtype=np.intp)
_EMPTY_F = np.zeros(0)
_EMPTY_I64 = np.zeros(0, dtype=np.int64)
_EMPTY_UV = np.zeros((0, 2))
_EMPTY_CS = np.zeros((0, 7))
_EMPTY_RM = np.zeros((0, 0))
#: fusion._batch_kernels' status codes (pipeline.arrays.STATUS_CODE) of the statuses its runs keep
_STATUS_OF = {1.0: TrackStatus.TRACKING, 2.0: TrackStatus.COASTING}


@dataclass(frozen=True)
class _Exposure:
    """The frames of one exposure as one input of the indirect filter (logged for roll-back)."""

    t_s: float
    frames: tuple


@dataclass(frozen=True)
class TrackerConfig:
    gate_prob: float = 0.999  # association gate (chi-square probability)
    ambiguity_margin_d2: float = 9.21  # refuse ambiguous pairs (see fusion.association)
    # Limits of the status machine: the larger of a floor (s) and a number of camera frame intervals
    # measured from the device time stamps (fusion.track.TrackTimeouts)
    coast_after_s: float = 0.1  # no marker used for this long -> coasting
    coast_after_frames: float = 2.5
    lost_after_s: float = 1.0  # no marker used for this long -> lost
    lost_after_frames: float = 10.0
    max_sigma_p_m: float = 0.05  # position uncertainty (root of the trace) above this -> lost ...
    confirm_s: float = 0.03  # ... once no marker was used for this long ...
    confirm_frames: float = 1.5  # ... or this many frame intervals (a frame was due and did not confirm)
    init_span_s: float = 0.2  # exposures this far back enter an initialisation (velocity) ...
    init_span_frames: float = 2.5  # ... or this many frame intervals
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
    # Pixel noise estimated from the redundancy of each frame (fusion.pixel_noise)
    adaptive_pixel_noise: bool = True
    noise_settle_s: float = 0.3  # tracking time before frames enter the estimate (the fit is linearised
    # at the prediction: it needs a track within millimetres, not a converged filter)
    noise_min_dof: int = 80  # residual degrees of freedom before the first update (sigma^2 to ~16 %)
    noise_update_every_early: int = 5  # frames between updates until the window is full
    noise_window: int = 2000  # residual degrees of freedom in the running estimate (~5 s at 2 x 4 markers)
    noise_update_every: int = 25  # frames between updates of the filter's sigma_px
    noise_subsample: int = 3  # one frame in this many enters the estimate (it needs no more)
    noise_floor_px: float = 0.05  # sensor noise floor added to the quantisation noise
    # Optical-only tools (fusion.tool_track): motion models (fusion.body_filter.MotionModel.named)
    reference_motion: str = "reference"  # the rig's reference body (a breathing patient)
    tool_motion: str = "hand"  # every other tool
    tool_sigma_v_m_s: float = 0.2  # velocity uncertainty at a tool's start (per axis)
    tool_sigma_w_rad_s: float = 1.0  # angular rate uncertainty at a tool's start (per axis)
    noise_ceiling_px: float = 5.0  # sanity bound of the estimate (not the rig's tuning: NoiseSchedule)

    def noise_schedule(self) -> NoiseSchedule:
        return NoiseSchedule(self.noise_min_dof, self.noise_window, self.noise_update_every_early,
                             self.noise_update_every, self.noise_subsample, self.noise_floor_px,
                             self.noise_ceiling_px)


def warm_up(filter_name: str | None = None, rig=None) -> None:
    """Load (or compile, once per machine) the compiled kernels a tracker uses, so that the first
    frames are not slow and a timed section measures steady state: those of ``filter_name`` on
    ``rig`` (:func:`fusion._jit.groups_for`), or every kernel without a filter name (the console,
    which may switch filter or rig while running)."""
    if filter_name is None:
        _jit.load_all()
    else:
        _jit.load(*_jit.groups_for(filter_name, len(rig.bodies) if rig is not None else 1))


def warm_track() -> None:
    """The tracker's own kernels (group ``track`` of :mod:`fusion._jit`): association, assignment,
    pixel-noise fits."""
    fit_rss(np.eye(8, 6), np.ones(8))
    est = PixelNoiseEstimator(1.0)  # the estimator's njit functions on its arrays (fusion.pixel_noise)
    est.quantisation.observe(np.ones(4))
    est.wants_frame()
    est.fit(np.ones((4, 2)), np.zeros((4, 2)), np.tile(np.eye(2, 6), (4, 1, 1)) + np.arange(24.0).reshape(4, 2, 3)
            .repeat(2, axis=2) * 0.01, np.arange(4), np.arange(4))
    est.add(1.0, 2)
    est.bounded(1.0)
    associate(np.zeros((1, 2)), np.zeros((1, 2)), np.eye(2)[None], gate_d2=1.0)
    linear_sum_assignment(np.eye(2))


class Tracker:
    """Filter ``filter_name`` (one of :data:`FILTERS`) on the rig ``rig``, fed by :meth:`step`."""

    FILTERS = FILTERS

    def __init__(self, rig, filter_name: str = "riekf", params: FilterParams | None = None,
                 config: TrackerConfig | None = None, unit_index: int = 0,
                 report_sink: Callable[[CorrectionReport], None] | None = None):
        """``report_sink``, when given, receives every camera correction's report (NIS and its dof,
        blobs used and rejected), e.g. for NIS statistics over a replay; it must not raise."""
        if filter_name not in FILTERS:
            raise ValueError(f"unknown filter {filter_name!r}; choose one of {', '.join(FILTERS)}")
        self.rig = rig
        self.filter_name = filter_name
        self.params = params if params is not None else FilterParams.from_rig(rig)
        self.config = cfg = config or TrackerConfig()
        self.unit_index = unit_index
        self._gate2 = chi2_gate(cfg.gate_prob, 2)
        self._gate3 = chi2_gate(cfg.gate_prob, 3)
        self._n_cam = len(rig.cameras)
        unit = rig.sensor_units[unit_index]
        filt = None
        if filter_name == "optical" and self.params.estimate_time_offset:
            raise ValueError("estimate_time_offset needs an inertial filter (riekf, liekf or mekf), not optical")
        if filter_name != "optical":
            filt = FILTER_CLASSES[filter_name](rig, self.params, markers_B_m=unit.markers_B_m)
        self._ntd = 0 if filt is None else filt.n_time_offsets
        optical = OpticalTracker(rig, unit_index, sigma_px=self.params.sigma_px)
        self.tracks: dict[str, Track] = {unit.name: Track(unit.name, rig, unit_index, filt, cfg, optical)}
        self._primary = self.tracks[unit.name]
        self.reference: str | None = rig.reference
        self._unit_tip = None if unit.tip_B_m is None else np.ascontiguousarray(unit.tip_B_m, dtype=float)
        self._tools: list[ToolTrack] = []
        for b in rig.bodies:
            if b.inertial:
                continue
            model = MotionModel.named(cfg.reference_motion if b.name == rig.reference else cfg.tool_motion)
            t = ToolTrack(b, rig, cfg, model, sigma_px=self.params.sigma_px, tuning_sigma_px=self.params.sigma_px,
                          min_depth_m=self.params.min_depth_m, time_tol_s=self.params.time_tol_s)
            self.tracks[b.name] = t
            self._tools.append(t)
        self._tips = {b.name: (None if b.tip_X_m is None else np.ascontiguousarray(b.tip_X_m, dtype=float))
                      for b in rig.bodies}
        #: optional hook for benchmarks: ``(obs, {body: Association})`` after each camera frame's association
        self.on_association = None
        # the Sensor Unit's corrections only: the batch's NIS statistics are the inertial filter's
        # (the tools' body filters have their own NIS in BodyState / health()["bodies"])
        self._report_sink = report_sink
        self._primary.report_sink = report_sink
        self.noise = PixelNoiseEstimator(self.params.sigma_px, cfg.noise_schedule())
        offsets = [getattr(c, "time_offset_s", 0.0) for c in rig.cameras]
        # frames may be exposed after their stamp (a negative offset, or an estimated one: it may be)
        self._leads = min(offsets) < 0.0 or self._ntd > 0
        # frames of one trigger are one exposure even when the cameras' latencies differ
        tol = cfg.exposure_tol_s + max(offsets) - min(offsets)
        self._exposures = ExposureGatherer(self._n_cam, tol)
        self._free = ExposureGatherer(self._n_cam, tol)  # free blobs while the unit tracks
        # (and one tick of the camera clock: moved to their exposures they arrive that far apart, the later
        # camera's first, which the clock took for time going backwards and restarted on every frame)
        self.camera_clock = FrameClock(rig.camera_rate_hz, tol_s=tol)
        self.imu_clock = FrameClock(rig.imu.rate_hz, tol_s=self.params.time_tol_s)
        self._rollback = Rollback(cfg.oosm_history_s, cfg.snapshot_every)
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget everything: every track back to ``initialising``."""
        for tr in self.tracks.values():
            tr.reset()
        self.noise.reset()
        self._exposures.reset()
        self._free.reset()
        self._rollback.clear()
        self._recent: deque[ImuSample] = deque(maxlen=4096)  # pruned by device time (_on_imu)
        self._recent_pending: list[tuple[int, int, float]] = []  # run_arrays' samples not in it yet
        self._clock_pending: list[tuple[int, int]] = []  # run_arrays' samples not ticked yet
        self.camera_clock.reset()
        self.imu_clock.reset()
        self._optical_prev = None
        self._last: Estimate | None = None
        self.n_imu = 0
        self.n_frames = 0
        self.n_oosm = 0  # out-of-sequence frames applied by roll-back
        self.n_too_late = 0  # out-of-sequence frames older than the history (dropped)
        self.n_tool_late = 0  # frames older than a tool's filter (not applied to it)
        self._tools_seen = False  # a tool was tracked since the reset (estimates flow without the unit)
        self._redoing = False  # re-applying inputs after a roll-back
        self._next_imu: ImuSample | None = None  # while re-applying a frame: the IMU sample after it
        self._ahead: list[CameraObservation] = []  # frames exposed after the latest IMU sample (negative offset)
        self._td_shift: tuple = (None, ())  # the estimated time offsets the current trigger's frames move by

    def set_rig(self, rig) -> None:
        """Take a new calibration (e.g. newly activated in storage); the track restarts."""
        self.__init__(rig, self.filter_name, replace(self.params), self.config, self.unit_index, self._report_sink)

    @property
    def status(self) -> TrackStatus:
        """The status of the first body."""
        return self._primary.status

    @property
    def initialized(self) -> bool:
        return self._primary.initialized

    @property
    def filter(self) -> InertialFilter | None:
        """The first body's filter (``None`` for the optical tracker); for tests and benchmarks."""
        return self._primary.filter

    def health(self) -> dict:
        if self._clock_pending:
            self._flush_clock()
        tr = self._primary
        h = tr.health
        f = tr.filter
        out = {
            "filter": self.filter_name,
            "status": tr.status.value,
            "nis": h.last_nis,
            "nis_dof": h.last_dof,
            "nis_mean_window": tr.nis_mean(),
            "markers_used": dict(h.markers_used),
            "rejected_blobs": dict(h.rejected),
            "rejected_blobs_total": h.rejected_total,
            "imu_samples": self.n_imu,
            "camera_frames": self.n_frames,
            "corrections": h.n_corrections,
            "initialisations": h.n_inits,
            "init_failures": h.n_init_failures,
            "last_init_failure": h.last_init_failure,
            "losses": h.n_lost,
            "lost_reason": h.loss_detail,
            "loss_reason": h.loss_reason.name.lower() if h.n_lost else "",
            "out_of_sequence_applied": self.n_oosm,
            "out_of_sequence_dropped": self.n_too_late,
            # measured from the device time stamps; "mismatch": the rig's nominal rate differs by > 10 %
            "rates": {"camera": self.camera_clock.report(), "imu": self.imu_clock.report()},
            "timeouts_s": {"coast": tr.timeouts.coast_after_s, "lost": tr.timeouts.lost_after_s,
                           "confirm": tr.timeouts.confirm_s},
        }
        out["sigma_px"] = f.params.sigma_px if f is not None else tr.optical.sigma_px
        if f is not None and tr.initialized:
            out.update(filter_gaps=f.n_gaps, filter_out_of_order=f.n_out_of_order, filter_bad_updates=f.n_bad_update)
        out["rms_px"], out["rms_mm"] = h.rms_px, h.rms_mm
        if self._ntd:  # the online camera time offset (FilterParams.estimate_time_offset)
            out["time_offset"] = self._time_offset_health(f, tr.initialized)
        if self._tools:  # the optical-only bodies (fusion.tool_track), by name
            out["bodies"] = {t.name: t.health_dict() for t in self._tools}
            out["reference"] = self.reference
            out["tool_frames_skipped"] = self.n_tool_late
        return out

    def _time_offset_health(self, f, initialized: bool) -> dict:
        """The estimated camera time offsets for ``health()``: per camera (shared: the same value for
        each), the rig's offset, the residual, its bound (the measured frame interval) and how often
        it was clipped there (a diverging estimate is held at the bound and said so, never silent)."""
        n_cam = self._n_cam
        rig_off = [float(getattr(c, "time_offset_s", 0.0)) for c in self.rig.cameras]
        if initialized:
            tot, sd = f.time_offsets()
        else:
            tot, sd = (math.nan,) * self._ntd, (math.nan,) * self._ntd
        per = (lambda v: [v[0]] * n_cam) if self._ntd == 1 else list
        tot, sd = per(tot), per(sd)
        res = [t - r for t, r in zip(tot, rig_off)]
        bound = f.max_time_offset_s
        return {"estimated": True, "shared": self._ntd == 1, "offset_s": tot, "std_s": sd, "rig_offset_s": rig_off,
                "residual_s": res, "bound_s": bound, "clipped": f.n_time_offset_clipped,
                "observable": f.time_offset_observable,
                "at_bound": bool(initialized and any(abs(r) >= bound * (1 - 1e-12) for r in res))}

    # ------------------------------------------------------------------ the one entry point

    def step(self, inp) -> Estimate | None:
        """Feed one input; the estimate it produced (per IMU sample for inertial filters, per
        exposure for the optical tracker), or ``None``."""
        if isinstance(inp, ImuSample):
            return self._on_imu(inp)
        if isinstance(inp, CameraObservation):
            return self._on_camera(inp)
        raise TypeError(f"not a tracker input: {type(inp).__name__}")

    # ------------------------------------------------------------------ a replay's arrays

    def run_arrays(self, arrays, progress: Callable[[int], None] | None = None) -> EstimateRows:
        """Feed every input of ``arrays`` (a :class:`pipeline.arrays.InputArrays`) in order: what one
        :meth:`step` per input gives, as rows (:class:`fusion.estimate_rows.EstimateRows`: the
        columns, and every estimate equal to :meth:`step`'s, built on demand). ``progress(i)`` now and
        then with the inputs done.

        The Sensor Unit alone (no tools, no estimated time offset; tracking, coasting or lost) runs in
        compiled calls (:func:`fusion._batch_kernels.frame_run`): its IMU samples (the same propagation
        and pose kernels, the status machine's checks, the roll-back's snapshots) and, with a direct
        filter while it tracks or coasts (no frame held for the IMU, no ``on_association`` /
        ``report_sink`` hook: :meth:`_frames_allowed`), its ordinary camera frames too
        (:func:`fusion._batch_kernels.camera_frame`: the camera clock, the propagation to the frame, the
        gating and matching, the pixel-noise estimate, the correction, the health and the status between
        tracking and coasting, on the arrays of :meth:`_load_frame_state`). A run returns at the first
        input where anything else would happen -- a late frame, an ambiguity, a refused update, a loss,
        a pixel noise whose square the kernel cannot give bit for bit, ... -- which :meth:`step` takes
        as it always did (nothing of that frame was done). The samples' clock tick and the recent samples
        kept for an initialisation follow when something reads them (:meth:`_flush_clock`,
        :attr:`_imu_recent`), the roll-back logs a run's inputs by row (:meth:`fusion.rollback.Rollback
        .record_run`), the rows after each compiled frame carry its row context. Everything else --
        initialisation, several bodies, the time offset -- is :meth:`step`'s, on objects built from the
        arrays (the values of :meth:`pipeline.arrays.InputArrays.to_inputs`); ``rows.frame_paths`` says
        which path the frames took."""
        tr = self._primary
        if tr.filter is None:  # the optical tracker: nothing compiled here, one step() per input
            _bk = None
        else:  # (the filter's construction loaded the "filter" group, this module's kernels among them)
            from fusion import _batch_kernels as _bk  # lazy: numba (start time)
        kind = np.ascontiguousarray(arrays.kind, dtype=np.int8)
        t = np.ascontiguousarray(arrays.t_s, dtype=np.float64)
        index = np.ascontiguousarray(arrays.index, dtype=np.int64)
        W = np.ascontiguousarray(arrays.omega_B_rad_s, dtype=np.float64).reshape(-1, 3)
        Acc = np.ascontiguousarray(arrays.a_B_m_s2, dtype=np.float64).reshape(-1, 3)
        uv = np.ascontiguousarray(arrays.uv_px, dtype=np.float64).reshape(-1, 2)
        cams = [int(c) for c in np.asarray(arrays.camera).tolist()]
        starts = np.asarray(arrays.blob_start).tolist()
        kinds, ts, idx = kind.tolist(), t.tolist(), index.tolist()
        is_imu = kind == 0
        imu_rows = np.flatnonzero(is_imu)
        # the IMU samples by their ordinal (the clock and the recent samples count IMU samples only)
        self._imu_rows = imu_rows.tolist()
        self._imu_ts = t[imu_rows].tolist()
        self._imu_ord = np.cumsum(is_imu) - is_imu
        self._batch = (ts, idx, W, Acc, cams, starts, uv)
        self._rollback.source = self._batch_input
        rows = EstimateRows(len(W) + 1, self._row_builder())
        frames = False
        if tr.filter is not None:
            self._st = np.zeros(_bk.N_ST)
            self._ring = np.empty((self._RING, len(tr.filter._buf)))
            self._ring_pos = 0
            self._snap_at = np.zeros(self._RING, dtype=np.int64)
            self._fs = np.zeros(_bk.N_FS)
            frames = self._frames_allowed()
            if frames:
                self._frame_setup(_bk, arrays, uv)
        self.frame_stats = np.zeros(_bk.N_HB if _bk is not None else 1, dtype=np.int64)
        self._frames = frames
        args = (kind, t, index, W, Acc)
        n = len(kinds)
        step = self.step
        next_progress = 0
        i = 0
        refused = -1  # the frame the last compiled run stopped at (step() takes it; no second try)
        while i < n:
            if progress is not None and i >= next_progress:
                progress(i)
                next_progress = i + 1024
            if ((kinds[i] == 0 or frames and tr.active and i != refused) and tr.filter is not None
                    and tr.initialized and self._batch_ok()):
                i1 = self._imu_run(_bk, args, i, rows)
                if i1 > i:
                    refused = i1 if self._refused else -1
                    i = i1
                    continue
            if kinds[i] == 0:
                est = step(self._batch_imu(i))
            else:
                j = idx[i]
                est = step(CameraObservation(ts[i], cams[j], uv[starts[j]:starts[j + 1]].copy()))
            if est is not None:
                rows.add_object(est)
            i += 1
        if _bk is not None:
            rows.frame_paths = {_bk.HB_NAMES[k]: v for k, v in enumerate(self.frame_stats.tolist()) if v}
        return rows

    def _batch_imu(self, i: int) -> ImuSample:
        """Input ``i`` of the arrays :meth:`run_arrays` runs, an IMU sample, as an object."""
        ts, idx, W, Acc = self._batch[:4]
        j = idx[i]
        return ImuSample(ts[i], W[j].copy(), Acc[j].copy())

    def _batch_input(self, i: int):
        """Input ``i`` of the arrays :meth:`run_arrays` runs as an object (the roll-back's source)."""
        ts, idx, W, Acc, cams, starts, uv = self._batch
        j = idx[i]
        if self._imu_ord[i] < len(self._imu_rows) and self._imu_rows[self._imu_ord[i]] == i:
            return ImuSample(ts[i], W[j].copy(), Acc[j].copy())
        return CameraObservation(ts[i], cams[j], uv[starts[j]:starts[j + 1]].copy())

    def _row_builder(self):
        tr = self._primary
        name, tip = self.filter_name, self._unit_tip
        estimate_of = tr.estimate_of
        return lambda out, t, ctx: estimate_of(out, t, ctx, name, tip)

    def _batch_ok(self) -> bool:
        """Whether the next IMU samples may run compiled (:meth:`run_arrays`)."""
        tr = self._primary
        if self._tools or self._ahead or self._ntd or not self._rollback.n_snapshots:
            return False
        if tr.active:
            if tr.status not in (TrackStatus.TRACKING, TrackStatus.COASTING):
                return False
            # the status machine would lose the track at the next sample whatever its pose
            if tr._rejected_run >= self.config.max_rejected_frames or tr._diverged:
                return False
        return True

    def _frames_allowed(self) -> bool:
        """Whether the compiled runs may take the Sensor Unit's camera frames (:func:`fusion._batch_kernels
        .camera_frame`): the unit alone with a direct filter, no time offset estimated or negative, no
        hook that wants each frame's association or report (the console's)."""
        tr = self._primary
        f = tr.filter
        return (f is not None and f.measurement == "pixels" and not self._tools and not self._ntd and not self._leads
                and self.on_association is None and self._report_sink is None and tr.report_sink is None
                and self.config.max_rejected_frames > 0)

    _CTX_CAP = 1024  # row contexts of one compiled run (the run stops when they are used up)

    def _frame_setup(self, _bk, arrays, uv) -> None:
        """The arrays of the compiled frames (:meth:`run_arrays`)."""
        tr = self._primary
        f = tr.filter
        n_cam = self._n_cam
        window = self.config.nis_window
        self._fr_cam = np.ascontiguousarray(arrays.camera, dtype=np.int64)
        self._fr_start = np.ascontiguousarray(arrays.blob_start, dtype=np.int64)
        self._fr_uv = uv
        self._fr_uvflat = uv.reshape(-1)
        self._cam_st = np.zeros((n_cam, _bk.N_CS))
        self._q_ord = np.zeros(n_cam, dtype=np.int64)
        self._nisw = np.zeros((max(1, window), 2))
        self._dts = np.zeros(self.camera_clock.window)
        # the divergence test's limits by dof (Track._nis_limit's, the same numbers: those it computed so
        # far, :meth:`_load_frame_state`); NaN elsewhere: the kernel hands such a frame back, step() then
        # computes that limit (a chi-square quantile costs ~1 ms: only the few a run meets)
        max_dof = max(1, window) * 2 * len(f.markers_B_m)
        self._nis_lim = np.full(max_dof + 1, math.nan)
        self._nis_lim_n = -1
        self._mm_px = np.array([1e3 / c.fx for c in f.cameras])
        self._ctx_out = np.zeros((self._CTX_CAP, _bk.N_CX + n_cam))

    def _load_frame_state(self, _bk) -> None:
        """The Python objects' state into the arrays of :func:`fusion._batch_kernels.camera_frame`."""
        tr = self._primary
        f = tr.filter
        h = tr.health
        fs = self._fs
        cfg = self.config
        clock = self.camera_clock
        fs[_bk.F_TRACKING_SINCE] = tr.tracking_since
        fs[_bk.F_SETTLE] = cfg.noise_settle_s
        fs[_bk.F_ADAPTIVE] = 1.0 if cfg.adaptive_pixel_noise else 0.0
        fs[_bk.F_REJ_TOTAL] = h.rejected_total
        fs[_bk.F_N_CORR] = h.n_corrections
        fs[_bk.F_LAST_NIS] = h.last_nis
        fs[_bk.F_LAST_DOF] = h.last_dof
        fs[_bk.F_NIS_SUM], fs[_bk.F_NIS_DOF] = tr._nis_sums
        w = tr._nis_window
        fs[_bk.F_NIS_N] = len(w)
        if w:
            self._nisw[:len(w)] = list(w)
        fs[_bk.F_RMS_PX], fs[_bk.F_RMS_MM] = h.rms_px, h.rms_mm
        cs = self._cam_st
        cs[:] = 0.0
        for c, v in h.markers_used.items():
            if 0 <= c < self._n_cam:
                cs[c, _bk.CS_MU], cs[c, _bk.CS_MU_SET] = v, 1.0
        for c, v in h.rejected.items():
            if 0 <= c < self._n_cam:
                cs[c, _bk.CS_REJ], cs[c, _bk.CS_REJ_SET] = v, 1.0
        q = list(h.quality.items())
        fs[_bk.F_Q_LEN] = len(q)
        for u, (c, (a, b, m)) in enumerate(q):
            self._q_ord[u] = c
            cs[c, _bk.CS_QA], cs[c, _bk.CS_QB], cs[c, _bk.CS_QN] = a, b, m
        lims = tr._nis_limits
        if len(lims) != self._nis_lim_n:
            tab = self._nis_lim
            for d, v in lims.items():
                if 0 <= d < len(tab):
                    tab[d] = v
            self._nis_lim_n = len(lims)
        fs[_bk.F_SIGMA_FILTER] = f.params.sigma_px
        fs[_bk.F_MIN_DEPTH] = f.params.min_depth_m
        fs[_bk.F_GATE2] = self._gate2
        fs[_bk.F_R_PX] = f._r_px
        fs[_bk.F_CLK_LAST] = math.nan if clock._last_t is None else clock._last_t
        dts = clock._dts
        fs[_bk.F_CLK_N] = len(dts)
        if dts:
            self._dts[:len(dts)] = list(dts)
        fs[_bk.F_CLK_TOL] = clock.tol_s
        fs[_bk.F_INTERVAL] = math.nan if clock.interval_s is None else clock.interval_s
        fs[_bk.F_N_FRAMES] = 0.0
        fs[_bk.F_N_CORRECT] = 0.0
        fs[_bk.F_REJ_RUN] = tr._rejected_run
        fs[_bk.F_MAX_REJECTED] = cfg.max_rejected_frames
        # TrackTimeouts.from_interval's operands (a moved frame interval moves the status limits)
        fs[_bk.F_LATENCY] = max(0.0, float(tr.latency_s))
        fs[_bk.F_CFG_COAST], fs[_bk.F_CFG_COAST_FRAMES] = cfg.coast_after_s, cfg.coast_after_frames
        fs[_bk.F_CFG_LOST], fs[_bk.F_CFG_LOST_FRAMES] = cfg.lost_after_s, cfg.lost_after_frames
        fs[_bk.F_CFG_CONFIRM], fs[_bk.F_CFG_CONFIRM_FRAMES] = cfg.confirm_s, cfg.confirm_frames

    def _store_frame_state(self, _bk, n_frames: int) -> None:
        """The arrays back into the Python objects after ``n_frames`` compiled frames (the inverse of
        :meth:`_load_frame_state`; the filter's state, the estimator's and the roll-back's are the
        caller's)."""
        tr = self._primary
        f = tr.filter
        h = tr.health
        fs = self._fs.tolist()
        cs = self._cam_st.tolist()
        for c in range(self._n_cam):
            row = cs[c]
            if row[_bk.CS_MU_SET]:
                h.markers_used[c] = int(row[_bk.CS_MU])
            if row[_bk.CS_REJ_SET]:
                h.rejected[c] = int(row[_bk.CS_REJ])
        h.quality = {c: (cs[c][_bk.CS_QA], cs[c][_bk.CS_QB], int(cs[c][_bk.CS_QN]))
                     for c in self._q_ord[:int(fs[_bk.F_Q_LEN])].tolist()}
        h.rms_px, h.rms_mm = fs[_bk.F_RMS_PX], fs[_bk.F_RMS_MM]
        h.rejected_total = int(fs[_bk.F_REJ_TOTAL])
        h.n_corrections = int(fs[_bk.F_N_CORR])
        h.last_nis, h.last_dof = fs[_bk.F_LAST_NIS], int(fs[_bk.F_LAST_DOF])
        w = tr._nis_window
        w.clear()
        w.extend((a, int(b)) for a, b in self._nisw[:int(fs[_bk.F_NIS_N])].tolist())
        tr._nis_sums = (fs[_bk.F_NIS_SUM], int(fs[_bk.F_NIS_DOF]))
        tr._last_used_t = float(self._st[_bk.ST_LAST_USED])
        tr._rejected_run = int(fs[_bk.F_REJ_RUN])
        tr.status = _STATUS_OF[float(self._st[_bk.ST_CODE])]
        tr.tracking_since = fs[_bk.F_TRACKING_SINCE]
        clock = self.camera_clock
        n = int(fs[_bk.F_CLK_N])
        dts = self._dts[:n].tolist()
        clock._dts.clear()
        clock._dts.extend(dts)
        clock._sorted[:] = sorted(dts)
        last = fs[_bk.F_CLK_LAST]
        clock._last_t = None if last != last else last
        if fs[_bk.F_INTERVAL] != clock.interval_s:  # (the run ended at the frame that moved it)
            clock.interval_s = fs[_bk.F_INTERVAL]
            tr.set_frame_interval(clock.interval_s)
        self.n_frames += n_frames
        f.n_correct += int(fs[_bk.F_N_CORRECT])
        sigma = fs[_bk.F_SIGMA_FILTER]
        if sigma != f.params.sigma_px:  # the run ended at the frame whose pixel-noise estimate moved it
            self._apply_sigma(sigma)
            if not f._r_px == fs[_bk.F_R_PX]:  # (fusion._batch_kernels.square_as_pow: cannot happen)
                raise RuntimeError(f"compiled frame path: sigma_px^2 {fs[_bk.F_R_PX]!r} is not {f._r_px!r}")

    _RING = 256  # the snapshots of the compiled runs are rows of blocks of this many

    def _imu_run(self, _bk, args, i: int, rows: EstimateRows) -> int:
        """The compiled run from input ``i`` (:func:`fusion._batch_kernels.frame_run`: IMU samples, and
        the Sensor Unit's ordinary camera frames when :meth:`_frames_allowed`) and its bookkeeping; the
        next input."""
        tr = self._primary
        f = tr.filter
        st = self._st
        active = tr.active
        if active:
            to = tr.timeouts
            st[:] = (1.0, _bk.CODE_TRACKING if tr.status == TrackStatus.TRACKING else _bk.CODE_COASTING,
                     tr._last_used_t, to.lost_after_s, to.confirm_s, to.coast_after_s, self.config.max_sigma_p_m)
        else:
            st[_bk.ST_ACTIVE] = 0.0
        frames = self._frames and active
        if frames:
            self._load_frame_state(_bk)
        r0 = rows.n
        every = self.config.snapshot_every
        if r0 >= len(rows.t_s):  # (the rows hold every IMU sample: full only after objects of other inputs)
            rows.grow(r0 + self._RING * every)
        ring = self._ring
        pos = self._ring_pos
        rb = self._rollback
        n0 = rb.n_imu
        c = len(rows.contexts)
        ctx0 = tr.row_context(self._n_cam)
        noise = self.noise
        i1, r1, pending, n_steps, n_snaps, t_f, _, n_fr, self._refused = _bk.frame_run(
            f._spec, f._buf, f._A, f._cfg, f._ws_pred, f._wm_pred, *args, self._fr_cam if frames else _EMPTY_I64,
            self._fr_start if frames else _EMPTY_I64, self._fr_uv if frames else _EMPTY_UV,
            self._fr_uvflat if frames else _EMPTY_F, i, f._t, rows.out, rows.t_s, rows.ctx, c, r0, st, ring, pos,
            self._snap_at, n0, every, frames, self._fs, noise.ns, noise.quantisation.q,
            noise.sch, f._cams, f.markers_B_m, f._idx_all, f._Hs_ws, f._y_ws, f._uvh_ws, f._depth_ws, f._ws_upd,
            _EMPTY_RM, self._cam_st if frames else _EMPTY_CS, self._q_ord if frames else _EMPTY_I64,
            self._nisw if frames else _EMPTY_CS, self._dts if frames else _EMPTY_F,
            self._nis_lim if frames else _EMPTY_F, self._mm_px if frames else _EMPTY_F,
            self._ctx_out if frames else _EMPTY_CS, self.frame_stats)
        if i1 == i:
            return i
        f._t = t_f
        f.n_predict += n_steps
        n_imu = r1 - r0  # IMU samples done (the pending one among them)
        self.n_imu += n_imu
        o0 = int(self._imu_ord[i])
        self._clock_pending.append((o0, o0 + n_imu))
        self._recent_pending.append((o0, o0 + n_imu, tr.timeouts.init_span_s + 0.1))
        k1 = i1 - pending  # the inputs done here (the pending one is Python's below)
        rows.contexts.append(ctx0)
        if n_fr:
            self._store_frame_state(_bk, n_fr)
            co = self._ctx_out[:n_fr]
            cx = co[:, :_bk.N_CX].T.tolist()
            mu = map(tuple, co[:, _bk.N_CX:].astype(np.int64).tolist())
            rows.contexts.extend(zip(map(_STATUS_OF.__getitem__, cx[_bk.CX_STATUS]), mu, cx[_bk.CX_RMS_PX],
                                     cx[_bk.CX_RMS_MM], cx[_bk.CX_NIS], map(int, cx[_bk.CX_DOF]), cx[_bk.CX_LAST_USED],
                                     repeat(ctx0[7])))
        if k1 > i:
            t_run = self._batch[0][i:k1]
            snap_list = []
            if n_snaps:
                # the block's rows are the snapshots' states (never written again: a full block is
                # replaced by a new one, the old one lives while a snapshot refers to it)
                name = tr.name
                at = self._snap_at[:n_snaps].tolist()
                for k in range(n_snaps):
                    kk = at[k]
                    snap_list.append((kk, ((name, (t_run[kk], ring[pos + k])),) if active else ()))
                pos += n_snaps
                if pos == len(ring):
                    self._ring = np.empty_like(ring)
                    pos = 0
                self._ring_pos = pos
            rb.record_run(t_run, i, snap_list, n_imu - pending)
        rows.n = r1
        if pending:
            r = r1 - 1
            rows.ctx[r] = -1
            rows.objects[r] = self._after_propagate(self._batch_imu(i1 - 1), rows.out[r])
        return i1

    def _flush_clock(self) -> None:
        """Tick the IMU clock with the samples :meth:`run_arrays` ran compiled (the last
        ``window + 2`` are enough: :meth:`fusion.frame_clock.FrameClock.tick_increasing`)."""
        ts = self._imu_ts  # (the pending runs are IMU ordinals)
        need = self.imu_clock.window + 2
        times: list[float] = []
        for i0, i1 in reversed(self._clock_pending):
            times[:0] = ts[max(i0, i1 - (need - len(times))):i1]
            if len(times) >= need:
                break
        self._clock_pending = []
        self.imu_clock.tick_increasing(times)

    @property
    def _imu_recent(self) -> deque[ImuSample]:
        """The latest IMU samples (an initialisation integrates over them), pruned by device time as
        :meth:`_on_imu` prunes them; the samples :meth:`run_arrays` ran compiled are added when read.

        Each run's samples are increasing and later than everything kept (they moved the filter), and
        the pruning removes from the front: the kept samples are always a suffix of those appended, and
        a run's pruning by its last sample is the pruning at each of its samples. So only the suffix
        that survives is built as objects. (Exact while fewer than the deque's 4096 samples fall in the
        kept span, ~0.3 s.)"""
        if self._recent_pending:
            ts = self._imu_ts  # (the pending runs are IMU ordinals)
            rows = self._imu_rows
            dq = self._recent
            runs = self._recent_pending
            self._recent_pending = []
            pr, pp = 0, -1  # the first pending sample that survives: run pr, input pp
            for r, (i0, i1, keep) in enumerate(runs):
                theta = ts[i1 - 1] - keep
                while dq and dq[0].t_s < theta:
                    dq.popleft()
                if dq:
                    continue
                while pr <= r:
                    a0, a1, _ = runs[pr]
                    k = bisect_left(ts, theta, max(pp, a0), a1)
                    if k < a1:
                        pp = k
                        break
                    pr += 1
            for a0, a1, _ in runs[pr:]:
                for i in range(max(pp, a0), a1):
                    dq.append(self._batch_imu(rows[i]))
        return self._recent

    def _on_imu(self, imu: ImuSample) -> Estimate | None:
        self.n_imu += 1
        if self._clock_pending:
            self._flush_clock()
        self.imu_clock.tick(imu.t_s)
        recent = self._imu_recent
        recent.append(imu)
        keep = self._primary.timeouts.init_span_s + 0.1  # what an initialisation may integrate over
        while recent[0].t_s < imu.t_s - keep:
            recent.popleft()
        tr = self._primary
        f = tr.filter
        if f is None:
            return None
        if not tr.initialized:  # no unit yet: estimates only once a tool is tracked (the tools at the IMU rate)
            return self._estimate_without_unit(imu.t_s) if self._tools_seen else None
        out = np.empty(N_OUT)  # the state and the pose covariance (one array per sample: the estimate's)
        if not f.propagate_pose(imu, out):
            if imu.t_s < f.t_s - f.params.time_tol_s:
                return None  # out of order: ignored by the filter
        return self._after_propagate(imu, out)

    def _after_propagate(self, imu: ImuSample, out: np.ndarray) -> Estimate:
        """An IMU sample after the unit's propagation (``out``: the state and pose covariance): the
        roll-back's record, held frames, the status machine and the estimate."""
        tr = self._primary
        f = tr.filter
        self._rollback.record(imu, f.t_s, self._snapshot)
        if self._ahead:
            while self._ahead and self._ahead[0].t_s <= f.t_s + f.params.time_tol_s:
                self._camera_frame(self._ahead.pop(0))  # the IMU has caught up with a held frame
                if not tr.active:
                    self._ahead.clear()
            f.fill_pose(out)  # the frames corrected the state
        tr.update_status(imu.t_s, out[16:52].reshape(6, 6))
        unit = tr.body_state(out, self._n_cam, self._unit_tip)
        if not self._tools:
            return tr.estimate(out, self.filter_name, (unit,))
        bodies = (unit, *[t.state_at(f.t_s, self._n_cam) for t in self._tools])
        return tr.estimate(out, self.filter_name, bodies, self._relative(bodies), self.reference)

    def _relative(self, bodies: tuple) -> tuple:
        """Every body but the reference in the reference's frame, with its tip (``()`` without one)."""
        if self.reference is None:
            return ()
        ref = next((b for b in bodies if b.name == self.reference), None)
        if ref is None:
            return ()
        return tuple(relative_state(b, ref, self._tips[b.name]) for b in bodies if b is not ref)

    def _estimate_without_unit(self, t_s: float) -> Estimate:
        """The tools at ``t_s`` while the Sensor Unit was never initialised (its pose NaN)."""
        tr = self._primary
        h = tr.health
        mu = tuple(h.markers_used.get(c, 0) for c in range(self._n_cam))
        unit = BodyState(tr.name, tr.kind, t_s, NAN3, NAN4, NAN66, tr.status, tr.n_markers, mu,
                         loss_reason=h.loss_reason)
        bodies = (unit, *[t.state_at(t_s, self._n_cam) for t in self._tools])
        nan_td = (math.nan,) * self._ntd
        return Estimate(t_s, NAN3, NAN4, NAN3, NAN3, NAN3, NAN66, tr.status, markers_used=mu,
                        loss_reason=h.loss_reason, filter=self.filter_name, body=tr.name, bodies=bodies,
                        relative=self._relative(bodies), reference=self.reference, time_offset_s=nan_td,
                        time_offset_std_s=nan_td)

    def _on_camera(self, obs: CameraObservation) -> Estimate | None:
        self.n_frames += 1
        clock = self.camera_clock
        before = clock.interval_s
        clock.tick(obs.t_s)
        if clock.interval_s != before:
            for t in self.tracks.values():
                t.set_frame_interval(clock.interval_s)
            if self._ntd:  # the estimated time offset is bounded by the measured frame interval
                self._primary.filter.max_time_offset_s = clock.interval_s
        tr = self._primary
        if tr.filter is None:
            return self._on_camera_optical(obs)
        if self._ntd and tr.initialized:  # the estimated time offset: corrected at its estimated exposure
            obs = self._at_estimated_exposure(obs, tr.filter)
        if tr.active and self._leads:
            f = tr.filter
            if f.t_s + f.params.time_tol_s < obs.t_s <= f.t_s + self.config.oosm_history_s:
                # A negative rig offset (a frame stamped before its exposure): this frame is exposed
                # after the latest IMU sample. Correcting now would propagate past the samples still
                # to come, which the filter then ignores as out of order; it waits for them and is
                # fitted in late (_on_imu).
                self._ahead.append(obs)
                self._ahead.sort(key=lambda o: o.t_s)
                return None
        self._camera_frame(obs)
        return None

    def _at_estimated_exposure(self, obs: CameraObservation, f) -> CameraObservation:
        """``obs`` moved to :meth:`InertialFilter.exposure_time` (its stamp minus the estimated
        offset). The frames of one trigger (stamps within the exposure tolerance) move by the
        estimate as it was at the trigger's first frame: the first frame's correction moves the
        estimate, and the next frame moved by the new one would fall just before the filter's time
        (a roll-back for nothing)."""
        t0, shifts = self._td_shift
        if t0 is None or abs(obs.t_s - t0) > self._exposures.tol_s:
            shifts = tuple(obs.t_s - f.exposure_time(obs.t_s, c) for c in range(self._n_cam))
            self._td_shift = (obs.t_s, shifts)
            # motion to see the offset by, from the last 0.2 s of IMU samples (fusion.time_offset)
            recent = self._imu_recent
            if self._clock_pending:
                self._flush_clock()
            n = min(len(recent), max(3, int(round(0.2 * (self.imu_clock.rate_hz or self.rig.imu.rate_hz)))))
            last = [recent[-1 - i] for i in range(n)]
            f.time_offset_gate(np.array([s.omega_B_rad_s for s in last]), np.array([s.a_B_m_s2 for s in last]))
        return replace(obs, t_s=obs.t_s - shifts[obs.camera])

    def _camera_frame(self, obs: CameraObservation) -> None:
        """One camera frame for the inertial filter and the tools (association, corrections, starts)."""
        tr = self._primary
        if not self._tools and tr.active and tr.filter.measurement == "pixels":  # the Sensor Unit alone
            self._correct_direct(obs)
            return
        tools_active = any(t.active for t in self._tools)
        if not tr.active and not tools_active:  # nothing tracked: every blob goes to the initialisations
            self._initialise_from(obs, self._exposures, observe=True)
            return
        if tr.filter.measurement == "points":
            free = self._camera_points(tr, obs)
        elif tr.active:
            free = self._correct_direct(obs)
        else:  # tools only
            reps, free, _ = self._associate_and_correct(obs, want_free=True)
            self._book(obs, reps)
        if free is not None and self._any_inactive():
            self._initialise_from(free, self._free if tr.active else self._exposures, observe=False)

    def _any_inactive(self) -> bool:
        return not self._primary.active or any(not t.active for t in self._tools)

    # ------------------------------------------------------------------ initialisation

    def _initialise_from(self, obs: CameraObservation, gatherer: ExposureGatherer, *, observe: bool) -> None:
        """Gather ``obs`` (a frame, or the blobs of a frame no active body explains) into an exposure and
        offer a complete one to every body that is not tracked: the Sensor Unit first, then each tool,
        each successful start's labelled blobs taken out before the next body tries."""
        exposure = gatherer.add(obs)
        if exposure is None:
            return
        adaptive = self.config.adaptive_pixel_noise
        if observe and adaptive:
            self.noise.quantisation.observe(np.concatenate([np.asarray(o.uv_px, float).reshape(-1) for o in exposure]))
        tr = self._primary
        if not tr.active:
            res = tr.try_initialise(exposure, self._imu_recent, self.noise.preview if adaptive else None,
                                    defer_later=True)
            if res is not None:
                if adaptive:  # the initialisation's own pose fits seed the pixel-noise estimate
                    sigma = self.noise.seed(res.extra["fit_rss_px2"], res.extra["fit_dof"])
                    if sigma is not None:
                        self._apply_sigma(sigma)
                # the roll-back starts at the exposure the track starts from; the samples taken since
                # are applied and logged (with a camera latency the next frame precedes the latest)
                f = tr.filter
                self._rollback.start(f.t_s, self._snapshot())
                for smp in tr.later_imu:
                    f.propagate(smp)
                    self._rollback.record(smp, f.t_s, self._snapshot)
                tr.later_imu = []
                if self._tools and res.pose is not None:
                    exposure = _without(exposure, res.pose.labels)
        for t in self._tools:
            if t.active:
                continue
            pose = t.try_initialise(exposure, self._tool_sigma)
            if pose is not None:
                self._tools_seen = True
                exposure = _without(exposure, pose.labels)

    def _tool_sigma(self, rss_px2: float, dof: int) -> float:
        """The pixel noise for a tool's start: the running estimate, else what its fit would seed."""
        if not self.config.adaptive_pixel_noise:
            return self.params.sigma_px
        return self.noise.sigma_px if self.noise.sigma_px is not None else self.noise.preview(rss_px2, dof)

    # ------------------------------------------------------------------ direct filters

    def _active(self) -> list[Track]:
        """The tracks whose filters take camera frames (the optical tracker's unit has none)."""
        return [t for t in self.tracks.values() if t.active and t.filter is not None]

    def _snapshot(self):
        return tuple((t.name, t.snapshot()) for t in self.tracks.values() if t.active and t.filter is not None)

    def _correct_direct(self, obs: CameraObservation) -> CameraObservation | None:
        """One frame while the unit tracks; the frame of the blobs no body explains when a body is
        not tracked (``None`` otherwise, and for a late frame)."""
        f = self._primary.filter
        if obs.t_s < f.t_s - f.params.time_tol_s:
            self._out_of_sequence(obs)
            return None
        reps, free, _ = self._associate_and_correct(obs, want_free=self._any_inactive())
        self._rollback.record(obs, f.t_s, self._snapshot)
        self._book(obs, reps)
        return free

    def _book(self, obs: CameraObservation, reps: dict[str, CorrectionReport]) -> None:
        # a body that took nothing counts only the blobs no body took (n_rejected) towards "blobs seen
        # but none associated": the other bodies' blobs are explained (with one body: every blob)
        n_blobs = len(obs.uv_px)
        for name, rep in reps.items():
            self.tracks[name].after_correction(obs.camera, rep, rep.n_rejected if rep.n_used == 0 else n_blobs)

    def _associate_and_correct(self, obs: CameraObservation, *, want_free: bool = False, skip_unit: bool = False):
        """Associate one camera frame's blobs with every active body's markers and correct each (the
        unit not, with ``skip_unit``: the indirect filter corrects by points). Returns the reports,
        with ``want_free`` the frame of the blobs no active body explains (neither assigned nor in a
        gate; else ``None``), and the associations by body."""
        if not self._tools and not want_free and not skip_unit and self._primary.active:
            return self._correct_unit(obs), None, {}
        cam = obs.camera
        uv = np.asarray(obs.uv_px, dtype=float).reshape(-1, 2)
        tracks = self._active()
        none = {t.name: CorrectionReport(obs.t_s, cam, 0, len(uv), float("nan"), 0) for t in tracks}
        if not 0 <= cam < self._n_cam or not tracks:
            return none, (obs if want_free else None), {}
        ready = []
        for t in tracks:
            if t.prepare(obs.t_s, self._next_imu):
                ready.append(t)
            else:  # a tool whose filter is past this frame (or timed out): not this frame's
                del none[t.name]
                self.n_tool_late += 1
        tracks = ready
        if len(uv) == 0 or not tracks:
            return none, (obs if want_free else None), {}
        gating = [t.gating(cam) for t in tracks]
        preds = [(uv_pred, S, depth > t.min_depth_m) for t, (uv_pred, _, depth, S) in zip(tracks, gating)]
        assocs = associate_bodies(uv, preds, gate_d2=self._gate2, ambiguity_margin_d2=self.config.ambiguity_margin_d2)
        by_name = {t.name: a for t, a in zip(tracks, assocs)}
        if self.on_association is not None:
            self.on_association(obs, by_name)
        out = {}
        if self.config.adaptive_pixel_noise:
            self.noise.quantisation.observe(uv)
        n_free = len(uv) - sum(len(a.blob_idx) for a in assocs)
        for t, (uv_pred, Hp, _, _), a in zip(tracks, gating, assocs):
            if len(a.blob_idx) == 0:
                r = none[t.name]
                out[t.name] = r if n_free == r.n_rejected else CorrectionReport(r.t_s, r.camera, 0, n_free, r.nis, 0)
                continue
            if skip_unit and t is self._primary:
                continue
            if self.config.adaptive_pixel_noise and Hp is not None:
                self._observe_noise(t, obs.t_s, uv, uv_pred, Hp, a.blob_idx, a.marker_idx)
            rep = t.correct(obs.t_s, cam, uv[a.blob_idx], a.marker_idx)
            out[t.name] = CorrectionReport(rep.t_s, rep.camera, rep.n_used, rep.n_rejected + len(a.rejected_blob_idx),
                                           rep.nis, rep.dof)  # (dataclasses.replace costs 5x more)
        free = None
        if want_free:
            free = CameraObservation(obs.t_s, cam, uv[~explained_blobs(uv, preds, assocs, self._gate2)])
        return out, free, by_name

    def _correct_unit(self, obs: CameraObservation) -> dict[str, CorrectionReport]:
        """:meth:`_associate_and_correct` of the Sensor Unit alone (a rig without tools, the unit
        tracking, a direct filter): the same steps and numbers, the gating and the association's
        matching in one compiled call (:meth:`fusion.filter_base.InertialFilter.gate_blobs`) and the
        correction's post-fit residual in another, without the several bodies' bookkeeping."""
        tr = self._primary
        f = tr.filter
        cam = obs.camera
        t_s = obs.t_s
        uv = np.ascontiguousarray(obs.uv_px, dtype=float).reshape(-1, 2)
        m = len(uv)
        if not 0 <= cam < self._n_cam:
            return {tr.name: CorrectionReport(t_s, cam, 0, m, float("nan"), 0)}
        f.propagate_to(t_s, self._next_imu)  # (Track.prepare)
        if m == 0:
            return {tr.name: CorrectionReport(t_s, cam, 0, 0, float("nan"), 0)}
        cfg = self.config
        d2, matching, spd, bi, mj, rej, dv = f.gate_blobs(cam, uv, self._gate2)
        if not spd:
            raise ValueError("innovation covariances must be symmetric positive definite")
        a = Association(bi, mj, rej, dv) if matching else assign(d2, self._gate2,
                                                                 ambiguity_margin_d2=cfg.ambiguity_margin_d2)
        if self.on_association is not None:
            self.on_association(obs, {tr.name: a})
        if cfg.adaptive_pixel_noise:
            self.noise.quantisation.observe(uv)
        if len(bi := a.blob_idx) == 0:
            return {tr.name: CorrectionReport(t_s, cam, 0, m, float("nan"), 0)}
        if cfg.adaptive_pixel_noise:  # before the correction: the predictions are the workspace's
            uv_pred, Hp = f.gating_rows()
            self._observe_noise(tr, t_s, uv, uv_pred, Hp, bi, a.marker_idx)
        rep = tr.correct(t_s, cam, uv[bi], a.marker_idx)
        return {tr.name: CorrectionReport(rep.t_s, rep.camera, rep.n_used, rep.n_rejected + len(a.rejected_blob_idx),
                                          rep.nis, rep.dof)}

    def _observe_noise(self, track: Track, t_s: float, uv, uv_pred, Hp, blob_idx, marker_idx) -> None:
        """Offer one camera's labelled blobs to the pixel-noise estimate (a settled track only) and
        hand a moved estimate to the filters."""
        if self._redoing:  # a frame re-applied after a roll-back was offered when first applied
            return
        wanted = self.noise.wants_frame()  # counts every labelled frame (the thinning is by frame count)
        if (not wanted or len(blob_idx) < 4 or track.status != TrackStatus.TRACKING
                or t_s - track.tracking_since < self.config.noise_settle_s):
            return
        if self.noise.fit(uv, uv_pred, Hp, blob_idx, marker_idx):
            self._apply_sigma(self.noise.sigma_px)

    def _apply_sigma(self, sigma: float) -> None:
        for t in self.tracks.values():
            f = t.filter
            if t.kind == "tool":
                f.sigma_px = sigma
            elif f is not None and abs(sigma - f.params.sigma_px) > 0.002 * sigma:  # replacing params is not free
                f.params = f.params.with_(sigma_px=sigma)

    def _out_of_sequence(self, obs) -> dict | CorrectionReport | None:
        """Roll back to the last snapshot at or before the frame (a camera observation, or an
        ``_Exposure`` of the indirect filter), then re-apply every input since (IMU samples and camera
        frames) with the late frame in its place (:mod:`fusion.rollback`), each logged again as it is
        re-applied (snapshots along the way). Every body tracked then and now goes back (a tool started
        since keeps its state and skips the older frames); for an exposure only the Sensor Unit (the
        tools' frames are not re-applied by the indirect filter's roll-back). A camera observation is
        booked here; an exposure's report is returned (``None``: too late, counted)."""
        tr = self._primary
        back = self._rollback.rewind(obs, tr.filter.params.time_tol_s)
        if back is None:
            self.n_too_late += 1
            return None
        self.n_oosm += 1
        snap, redo = back
        only_unit = isinstance(obs, _Exposure)
        for name, s in snap:
            t = self.tracks[name]
            if t.active and (t is tr or not only_unit):
                t.restore(s)
        reps = None
        for i, inp in enumerate(redo):
            if isinstance(inp, ImuSample):
                for t in self._active():
                    t.redo_imu(inp)
                self._rollback.record(inp, tr.filter.t_s, self._snapshot)
                continue
            self._redoing = inp is not obs
            # the IMU sample after the frame is known here: the filters interpolate up to the exposure
            self._next_imu = next((x for x in redo[i + 1:] if isinstance(x, ImuSample)), None)
            try:
                r = self._points_correction(tr, inp.frames) if isinstance(inp, _Exposure) else \
                    self._associate_and_correct(inp)[0]
            finally:
                self._redoing = False
                self._next_imu = None
            self._rollback.record(inp, tr.filter.t_s, self._snapshot)
            if inp is obs:
                reps = r
        if reps is not None and not isinstance(obs, _Exposure):
            self._book(obs, reps)
        return reps

    # ------------------------------------------------------------------ indirect filter

    def _camera_points(self, tr: Track, obs: CameraObservation) -> CameraObservation | None:
        """One frame for the indirect filter: with tools, one pixel association of every active body
        (the unit's predicted markers in it) gives the tools their blobs and corrects them; the unit
        triangulates the others (its own and the unexplained ones). The free blobs, or ``None``."""
        free = None
        unit_obs = obs
        if self._tools:
            reps, free, assocs = self._associate_and_correct(obs, want_free=self._any_inactive(), skip_unit=True)
            self._book(obs, {k: v for k, v in reps.items() if k != tr.name})
            taken = [a.blob_idx for k, a in assocs.items() if k != tr.name]
            if taken:
                keep = np.ones(len(obs.uv_px), dtype=bool)
                keep[np.concatenate(taken)] = False
                unit_obs = CameraObservation(obs.t_s, obs.camera, np.asarray(obs.uv_px, float).reshape(-1, 2)[keep])
        if tr.active:
            exposure = self._exposures.add(unit_obs)
            if exposure is not None:
                self._correct_indirect(tr, exposure)
        return free

    def _correct_indirect(self, tr: Track, exposure: list[CameraObservation]) -> None:
        f: IndirectRIEKF = tr.filter  # type: ignore[assignment]
        t = exposure[0].t_s
        if t < f.t_s - f.params.time_tol_s:  # late (e.g. a camera latency): roll back like a direct filter
            rep = self._out_of_sequence(_Exposure(t, tuple(exposure)))
            if rep is None:
                return
        else:
            rep = self._points_correction(tr, exposure)
            self._rollback.record(_Exposure(t, tuple(exposure)), f.t_s, self._snapshot)
        for o in exposure:
            tr.health.markers_used[o.camera] = rep.n_used
        tr.after_correction(exposure[-1].camera, rep, len(exposure[-1].uv_px))

    def _points_correction(self, tr: Track, exposure) -> CorrectionReport:
        """Stereo-match, triangulate, associate and correct one exposure (no status bookkeeping)."""
        f: IndirectRIEKF = tr.filter  # type: ignore[assignment]
        t = exposure[0].t_s
        f.propagate_to(t, self._next_imu)
        by_cam = {o.camera: np.asarray(o.uv_px, float).reshape(-1, 2) for o in exposure}
        n_blobs = sum(len(v) for v in by_cam.values())
        cams = self.rig.cameras
        rep = CorrectionReport(t, -1, 0, n_blobs, float("nan"), 0)
        # stereo on cameras 0 and 1 (the indirect filter of the thesis is a stereo-pair method)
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
                        self.noise.quantisation.observe(by_cam[c])
                        uv_pred, Hc, _, _ = f.gating(c)
                        self._observe_noise(tr, t, by_cam[c], uv_pred, Hc, idx[a.blob_idx], a.marker_idx)
                if len(a.blob_idx):
                    r = f.correct_points(t, X[a.blob_idx], C[a.blob_idx], a.marker_idx)
                    rep = replace(r, n_rejected=n_blobs - 2 * r.n_used)
        return rep

    # ------------------------------------------------------------------ optical tracker

    def _on_camera_optical(self, obs: CameraObservation) -> Estimate | None:
        exposure = self._exposures.add(obs)
        if exposure is None:
            return None
        tr = self._primary
        if self._tools:  # the tools take their blobs first (joint association, corrected), the unit the rest
            free = []
            for o in exposure:
                reps, fr, _ = self._associate_and_correct(o, want_free=True)
                self._book(o, reps)
                free.append(fr)
            exposure = free
        optical = tr.optical
        pose = optical.process(exposure)
        if pose.ok and self.config.adaptive_pixel_noise:
            for o in exposure:
                self.noise.quantisation.observe(o.uv_px)
            # the same redundancy estimate as the filters: the pose fit's residual over 2n - 6 dof
            if pose.n_blobs >= 4 and self.noise.add(pose.residual_px ** 2 * pose.n_blobs, 2 * pose.n_blobs - 6):
                optical.sigma_px = self.noise.sigma_px
                if self._tools:
                    self._apply_sigma(self.noise.sigma_px)
        est = optical.to_estimate(pose, self._optical_prev)
        h = tr.health
        if pose.ok:
            self._optical_prev = pose
            tr.status = TrackStatus.TRACKING
            tr.initialized = True
            h.n_corrections += 1
        else:
            tr.status = TrackStatus.LOST if tr.initialized else TrackStatus.INITIALISING
            h.loss_detail = pose.reason
        for cam, lab in enumerate(pose.labels):
            h.markers_used[cam] = len(lab[1])
        mu = tuple(h.markers_used.get(c, 0) for c in range(self._n_cam))
        unit = self._optical_state(pose, est, mu)
        if not self._tools:
            return replace(est, status=tr.status, markers_used=mu, nis_dof=0, filter=self.filter_name, body=tr.name,
                           bodies=(unit,))
        rest = _without(exposure, pose.labels) if pose.ok else exposure
        for t in self._tools:
            if not t.active:
                p = t.try_initialise(rest, self._tool_sigma)
                if p is not None:
                    self._tools_seen = True
                    rest = _without(rest, p.labels)
        bodies = (unit, *[t.state_at(est.t_s, self._n_cam) for t in self._tools])
        return replace(est, status=tr.status, markers_used=mu, nis_dof=0, filter=self.filter_name, body=tr.name,
                       bodies=bodies, relative=self._relative(bodies), reference=self.reference)

    def _optical_state(self, pose, est: Estimate, mu: tuple) -> BodyState:
        """The unit's :class:`BodyState` from its per-exposure optical pose."""
        tr = self._primary
        tip = rms_mm = None
        if pose.ok:
            rms_mm = pose.residual_px * 1e3 * float(pose.p_C[2]) / self.rig.cameras[0].fx
            if self._unit_tip is not None:
                tip = body_tip(pose.p_C, pose.R_BC, np.ascontiguousarray(est.P_pose), self._unit_tip)
        return BodyState(tr.name, tr.kind, est.t_s, est.p_C, est.q_BC, est.P_pose, tr.status, tr.n_markers, mu,
                         pose.residual_px, float("nan") if rms_mm is None else rms_mm, age_s=0.0 if pose.ok else
                         float("nan"), tip_C=tip)


def _without(exposure: list[CameraObservation], labels) -> list[CameraObservation]:
    """The exposure without the blobs an optical pose labelled (``labels[camera] = (blob_idx, marker_idx)``)."""
    out = []
    for o in exposure:
        if o.camera < len(labels) and len(labels[o.camera][0]):
            keep = np.ones(len(o.uv_px), dtype=bool)
            keep[np.asarray(labels[o.camera][0], dtype=np.intp)] = False
            o = CameraObservation(o.t_s, o.camera, np.asarray(o.uv_px, float).reshape(-1, 2)[keep])
        out.append(o)
    return out
