"""The camera time-offset wizard: wave the tool, watch the estimate settle, compute, accept.

One step (``wave``): the Sensor Unit waved briskly in view of both cameras. Feeding
only groups the frames into exposures (cheap: the console's session feeds under its lock);
each live analysis then computes the optical marker poses of up to ``LIVE_POSES`` queued
exposures, every ``DECIMATE``-th one (:class:`calib_wizard.recording_io.MarkerPoseTracker`,
a few ms each: the live view keeps to its share of a core and catches up when the stream is
faster than real time), and shows the rate match of those poses with the gyro (the coarse
estimate of :mod:`calib_wizard.algorithms.time_offset`, pairs 2, 6 and 10 frames apart: the
offset and its standard error, the angular acceleration the motion gives). :meth:`compute` adds the filter-likelihood
refinement (``oitrack calibrate time-offset``'s code path, several replays of the
most excited ``1.5 x target_motion_s`` seconds of the data: seconds) and refuses a result less precise than ``max_sigma_ms``,
saying what motion is missing.

The data come at the exposure times of the rig the wizard was started on (its
current offsets); the result is those offsets plus the residual, for every camera
(one offset for all by default: the cameras are triggered together).
"""
from __future__ import annotations

import math

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms import time_offset as tof
from calib_wizard.recording_io import MarkerPoseTracker
from calib_wizard.steps._base import Step, Wizard
from fusion import so3

LIVE_WINDOW_S = 60.0  # the live rate match uses the last minute of optical poses
LIVE_POSES = 120  # optical poses computed per live analysis at most
DECIMATE = 2  # every second exposure gets a pose (pairs 2, 6, 10 frames apart; one pair per frame is mostly
# noise for hand motion, see time_offset.match_rates_poses)


class TimeOffsetWizard(Wizard):
    """``TimeOffsetWizard(rig, mode="common"|"per_camera", target_motion_s=20, min_motion_s=6,
    max_sigma_ms=0.5, max_lag_ms=100)``."""

    kind = "time_offset"
    STEPS = (
        Step("wave", "Wave the tool",
             "Hold the Sensor Unit in view of both cameras and wave it: turn it briskly back and forth "
             "(about +-20 deg, 1-3 times a second) about different axes, irregularly, for 15-30 s. "
             "Keep every marker visible. The estimate and its uncertainty settle as you go."),
    )

    def _reset_extra(self) -> None:
        self.mode = str(self.options.get("mode", "common"))
        if self.mode not in ("common", "per_camera"):
            raise CalibrationError(f"mode must be 'common' or 'per_camera', got {self.mode!r}")
        self.target_motion_s = float(self.options.get("target_motion_s", 20.0))
        self.min_motion_s = float(self.options.get("min_motion_s", 6.0))
        self.max_sigma_s = float(self.options.get("max_sigma_ms", 0.5)) / 1e3
        self.max_lag_s = float(self.options.get("max_lag_ms", 100.0)) / 1e3
        offsets = [c.time_offset_s for c in self.rig.cameras]
        self._tol_s = 0.002 + max(offsets) - min(offsets)  # frames of one trigger
        self._poser = MarkerPoseTracker(self.rig, max_age_s=(DECIMATE + 1.5) / self.rig.camera_rate_hz)
        self._pending: list = []
        self._queue: list = []  # complete exposures waiting for their pose
        self._n_exposures = 0
        self._t: list[float] = []
        self._q: list[np.ndarray] = []
        self._coarse: tof.RateMatch | None = None
        self._coarse_error = "no optical poses yet"
        self._coarse_n = -1

    # -- data: one optical pose per exposure as it arrives -----------------------------------------
    def _on_camera(self, obs) -> None:
        p = self._pending
        if p and (abs(obs.t_s - p[0].t_s) > self._tol_s or any(o.camera == obs.camera for o in p)):
            self._exposure(p)
            p = self._pending = []
        p.append(obs)
        if len(p) >= len(self.rig.cameras):
            self._exposure(p)
            self._pending = []

    def _exposure(self, exposure) -> None:
        if self._n_exposures % DECIMATE == 0:
            self._queue.append(list(exposure))
        self._n_exposures += 1

    def drain(self, limit: int | None = None) -> int:
        """Compute the optical poses of up to ``limit`` queued exposures (all: ``None``); how many."""
        n = len(self._queue) if limit is None else min(limit, len(self._queue))
        todo, self._queue = self._queue[:n], self._queue[n:]
        for exposure in todo:
            res = self._poser.process(exposure)
            if res is not None:
                self._t.append(res[0])
                self._q.append(so3.rot_to_quat(res[2]))
        return n

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self._t)
        return np.array(self._t, float).reshape(n), np.array(self._q, float).reshape(n, 4)

    def motion_s(self) -> float:
        """Seconds of consecutive optical poses (the part of the data the estimate can use)."""
        t = np.array(self._t)
        if len(t) < 2:
            return 0.0
        dt = np.diff(t)
        return float(np.sum(dt[dt <= (DECIMATE + 0.5) / self.rig.camera_rate_hz]))

    def coarse(self) -> tof.RateMatch | None:
        """The rate match on everything so far (cached until new poses arrive); ``None`` with the reason in
        ``coarse_error``."""
        if self._coarse_n == len(self._t):
            return self._coarse
        self._coarse_n = len(self._t)
        self._coarse, self._coarse_error = None, ""
        d = self.data()
        if self.motion_s() < 2.0 or d.n_imu < 2:
            self._coarse_error = "collecting: too little motion in view yet"
            return None

        w, _ = rio.calibrated_imu(self.rig.imu, d.gyro_raw_rad_s, d.accel_raw_m_s2)
        t_p, q_p = self.poses()
        recent = t_p >= t_p[-1] - LIVE_WINDOW_S  # the live analysis stays cheap however long one waves
        try:
            self._coarse = tof.match_rates_poses(t_p[recent], q_p[recent], d.t_imu_s, w,
                                                 camera_period_s=DECIMATE / self.rig.camera_rate_hz,
                                                 baselines=(1, 3, 5), max_lag_s=self.max_lag_s)
        except CalibrationError as e:
            self._coarse_error = e.reason
        return self._coarse

    # -- live feedback ----------------------------------------------------------------------------
    def _analyse(self) -> dict:
        self.drain(LIVE_POSES)
        c = self.coarse()
        motion = self.motion_s()
        prev = float(np.mean([cam.time_offset_s for cam in self.rig.cameras]))
        fb = {"motion_s": motion, "optical_poses": len(self._t), "current_offset_ms": 1e3 * prev,
              "estimate_ms": None, "sigma_ms": None, "angular_accel_rms_rad_s2": None,
              "method": "rate match (coarse; compute refines it with the filter's likelihood)",
              "exposures_waiting": len(self._queue)}
        warnings = []
        if c is not None:
            fb.update(estimate_ms=1e3 * (prev + c.delta_s), sigma_ms=1e3 * c.sigma_s,
                      angular_accel_rms_rad_s2=c.angular_accel_rms_rad_s2, rate_residual_rad_s=c.residual_rad_s,
                      baseline_frames=c.baseline)
            if c.angular_accel_rms_rad_s2 < 2.0:
                warnings.append(f"slow motion (angular acceleration RMS {c.angular_accel_rms_rad_s2:.1f} rad/s^2): "
                                "turn the tool faster back and forth")
        elif self._coarse_error:
            fb["reason"] = self._coarse_error
        n_exp = self._n_exposures // DECIMATE - len(self._queue)
        if n_exp > 25 and len(self._t) < 0.5 * n_exp:
            warnings.append("the markers are often not seen by both cameras: keep them in view")
        hint = ("" if c is None else
                f"offset {fb['estimate_ms']:.2f} +- {fb['sigma_ms']:.2f} ms (rate match) after {motion:.0f} s of motion")
        return {"fraction": min(1.0, motion / max(self.target_motion_s, 1e-9)), "feedback": fb,
                "warnings": warnings, "hint": hint}

    # -- result -----------------------------------------------------------------------------------
    def _check(self) -> None:
        m = self.motion_s()
        if m < self.min_motion_s:
            raise CalibrationError(f"{m:.1f} s of motion with the markers in view of both cameras, need "
                                   f"{self.min_motion_s:.0f} s: wave the tool briskly in view")
        c = self.coarse()
        if c is None:
            raise CalibrationError(self._coarse_error or "no rate match yet")
        if not c.sigma_s <= 5e-3:  # the likelihood needs a bracket of a few ms (calibrate_time_offset)
            tof.check_precision(c.sigma_s, 5e-3, c, DECIMATE / self.rig.camera_rate_hz)

    def _compute(self):
        # The most excited 1.5 x target_motion_s of the data (at least 10 s): the likelihood replays cost
        # a tenth of their data's duration each, and the rate match is redone on exactly that window from
        # all its exposures (the live one saw every DECIMATE-th, and may lag behind a fast stream).
        window = max(1.5 * self.target_motion_s, 10.0)
        res = cal.calibrate_time_offset(self.data(), self.rig, per_camera=self.mode == "per_camera",
                                        max_lag_s=self.max_lag_s, max_sigma_s=self.max_sigma_s, window_s=window)
        if not all(math.isfinite(v) for v in res.offsets_s):
            raise CalibrationError("the time offset came out non-finite")
        return res


__all__ = ["TimeOffsetWizard"]
