"""The track of an optical-only body (a tool of the rig: a patient reference, a stylus) (pure).

Same status machine as the Sensor Unit's track (:class:`fusion.track.Track`: tracking, coasting,
lost by timeout / uncertainty / unassociated blobs / divergence, timeouts from the measured camera
interval), with an optical-only filter instead of an inertial one:

- the filter is :class:`fusion.body_filter.BodyFilter` on the raw blobs (``"cv"`` constant
  velocity for hand-held tools, a slow ``"cv"`` for a breathing patient reference: the motion
  models of :class:`fusion.body_filter.MotionModel`), corrected by the blobs the tracker's one
  association per camera frame gives it;
- it starts (and restarts) from the per-exposure optical pose of its marker model
  (:class:`fusion.optical.OpticalTracker` on :meth:`rig.model.Rig.single_body`), on the blobs no
  active body explains: the costly search (stereo hypotheses, labelling, about 20 ms with 12
  blobs) runs only while the body is not tracked, with the back-off of the Sensor Unit's track;
- its pose at any later instant is a prediction (:meth:`ToolTrack.state_at`): at the IMU samples,
  so that relative poses come at the IMU rate. The status machine runs there too, so a tool that
  stops being seen coasts and is lost by device time, whatever the frames do.

Its initial covariance is the optical pose's ``(J^T J)^-1 sigma^2`` with ``sigma`` the tracker's
pixel-noise estimate (``sigma_for_fit``), not the rig's tuning (25 times larger on the thesis rig);
velocities start at zero with ``TrackerConfig.tool_sigma_v_m_s`` / ``tool_sigma_w_rad_s``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from fusion.body_filter import BodyFilter, MotionModel
from fusion.optical import OpticalPose, OpticalTracker
from fusion.track import Track
from fusion.types import NAN3, NAN4, NAN66, BodyState, CameraObservation, CorrectionReport, LossReason, Tip


class ToolTrack(Track):
    """Track of the optical-only body ``body`` (a :class:`rig.model.Body` of kind ``"tool"``)."""

    kind = "tool"

    def __init__(self, body, rig, config, model: MotionModel, *, sigma_px: float, tuning_sigma_px: float,
                 min_depth_m: float, time_tol_s: float = 1e-4):
        self.body = body
        self._tip = None if body.tip_X_m is None else np.ascontiguousarray(body.tip_X_m, dtype=float)
        self._min_depth = float(min_depth_m)
        self._tol = float(time_tol_s)
        filt = BodyFilter(rig.cameras, body.markers_X_m, model, sigma_px=sigma_px)
        optical = OpticalTracker(rig.single_body(body.name), 0, sigma_px=tuning_sigma_px)
        super().__init__(body.name, rig, 0, filt, config, optical)

    def reset(self) -> None:
        super().reset()
        self.filter.reset()

    @property
    def n_markers(self) -> int:
        return self.body.n_markers

    @property
    def model(self) -> MotionModel:
        return self.filter.model

    # ------------------------------------------------------------------ initialisation

    def try_initialise(self, exposure: list[CameraObservation], sigma_for_fit: Callable[[float, int], float]
                       ) -> OpticalPose | None:
        """Offer an exposure (the blobs no active body explains) to the optical pose, with the
        back-off of :meth:`fusion.track.Track.try_initialise`; the pose (its ``labels`` say which
        blobs it took) when the track started, else ``None``. ``sigma_for_fit(rss_px2, dof)``: the
        pixel noise to use, given the fit's residuals."""
        h = self.health
        cfg = self.config
        t = exposure[0].t_s
        if max(len(o.uv_px) for o in exposure) < 3:
            h.last_init_failure = "fewer than 3 free blobs in every camera"
            return None
        if t < self._next_init_t:
            return None
        pose = self.optical.process(exposure)
        if not pose.ok:
            self._init_failed(t, pose.reason)
            return None
        self._init_succeeded()
        sigma = float(sigma_for_fit(pose.residual_px ** 2 * pose.n_blobs, 2 * pose.n_blobs - 6))
        f = self.filter
        f.sigma_px = sigma
        scale = (sigma / self.optical.sigma_px) ** 2
        f.init(pose.t_s, pose.p_C, pose.q_BC, pose.P_pose * scale, sigma_v=cfg.tool_sigma_v_m_s,
               sigma_w=cfg.tool_sigma_w_rad_s)
        self._started(pose.t_s)
        return pose

    # ------------------------------------------------------------------ the camera path

    def prepare(self, t_s: float, next_imu=None) -> bool:
        """Move the body filter to a frame at ``t_s`` (``next_imu`` unused: an optical body has no IMU)."""
        f = self.filter
        dt = t_s - f.t_s
        if dt < -self._tol:  # a frame older than the filter (frames out of order): not for this body
            return False
        if dt > self.timeouts.lost_after_s:
            self.lose(LossReason.NO_MARKERS, f"no frame for {dt:.2f} s")
            return False
        if dt > 0.0:
            f.predict(t_s)
        return True

    def gating(self, camera: int):
        uv, S, depth = self.filter.predict_blobs(camera)
        return uv, None, depth, S

    @property
    def min_depth_m(self) -> float:
        return self._min_depth

    def correct(self, t_s: float, camera: int, uv_px: np.ndarray, marker_idx: np.ndarray) -> CorrectionReport:
        f = self.filter
        c = f.correct(max(t_s, f.t_s), [(camera, uv_px, marker_idx)])
        if c.n_used:
            _, _, depth = f.predict_blobs(camera)
            z = float(np.mean(depth[np.asarray(marker_idx, dtype=np.intp)]))
            ss = c.rms_after_px ** 2 * c.n_used
            self.health.set_quality(camera, ss, ss * (1e3 * z / self.rig.cameras[camera].fx) ** 2, c.n_used)
        return CorrectionReport(t_s, camera, c.n_used, 0, c.nis, c.dof)

    def redo_imu(self, imu) -> None:
        """Nothing: the body moves by its motion model, not the IMU."""

    def snapshot(self):
        return self.filter.snapshot()

    def restore(self, snap) -> None:
        self.filter.restore(snap)

    def _on_lost(self, reason: LossReason) -> None:
        """Nothing to keep: a body filter has no biases."""

    # ------------------------------------------------------------------ output

    def state_at(self, t_s: float, n_cameras: int) -> BodyState:
        """The body predicted to ``t_s`` (an IMU instant; a frame's instant is the filter's own), after
        the status machine at that instant; a NaN pose when it is not tracked."""
        h = self.health
        if self.active:
            f = self.filter
            dt = t_s - f.t_s
            if dt > self.timeouts.lost_after_s:
                self.lose(LossReason.NO_MARKERS, f"no marker used for {t_s - self._last_used_t:.2f} s")
            else:
                p, q, P, tp, tP, r95 = f.pose_at(max(t_s, f.t_s), self._tip)
                self.update_status(t_s, P)
        mu = tuple(h.markers_used.get(c, 0) for c in range(n_cameras))
        if not self.active:
            return BodyState(self.name, self.kind, t_s, NAN3, NAN4, NAN66, self.status, self.n_markers, mu,
                             h.rms_px, h.rms_mm, h.last_nis, h.last_dof, t_s - self._last_used_t, h.loss_reason)
        return BodyState(self.name, self.kind, t_s, p, q, P, self.status, self.n_markers, mu, h.rms_px, h.rms_mm,
                         h.last_nis, h.last_dof, t_s - self._last_used_t, h.loss_reason,
                         None if self._tip is None else Tip(tp, tP, r95))

    def health_dict(self) -> dict:
        h = self.health
        return {"kind": self.kind, "status": self.status.value, "model": self.model.kind,
                "sigma_px": self.filter.sigma_px, "markers_used": dict(h.markers_used), "rms_px": h.rms_px,
                "rms_mm": h.rms_mm, "nis": h.last_nis, "nis_dof": h.last_dof, "nis_mean_window": self.nis_mean(),
                "corrections": h.n_corrections, "initialisations": h.n_inits, "init_failures": h.n_init_failures,
                "last_init_failure": h.last_init_failure, "losses": h.n_lost, "lost_reason": h.loss_detail,
                "loss_reason": h.loss_reason.name.lower() if h.n_lost else ""}
