"""Wizards that need optical poses: marker-body transform (thesis 4.4.2, 5.4.4) and gravity (5.4.1.1).

- :class:`MarkerBodyWizard`, two steps. ``static``: hold still in 6+
  orientations with the markers in view (static intervals found
  automatically); the marker-body rotation and gravity come out of the static
  optical poses (:func:`marker_body.rotation_from_static_poses`) and start the
  batch fit. ``motion``: 30-60 s of brisk rotation about all three axes
  (3-4 rad/s, +-35 deg, like the simulator's ``calibration_motion``); the batch
  least squares (:func:`marker_body.marker_body_batch`) gives rotation and
  translation. Live feedback in the motion step is cheap (gyro only): the RMS
  rate about each body axis and the share of exposures that show every marker
  in every camera; the optical poses are computed by :meth:`compute` (about
  4 ms per exposure: ~10 s for a minute of motion).
- :class:`GravityWizard`: hold still in 2+ (better 4+) orientations with the
  markers in view; the body orientation from optics through the rig's
  marker-body transform, or from tracker :class:`Estimate`s if they are fed.
"""
from __future__ import annotations

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms._common import count_distinct_directions
from calib_wizard.steps._base import Step, Wizard, sphere_coverage, thin_directions


def _visible_fraction(obs, n_cameras: int, n_markers: int) -> float:
    """Share of camera frames (of the cameras present) that show at least ``n_markers`` blobs."""
    if not obs:
        return 0.0
    return float(np.mean([len(o.uv_px) >= n_markers for o in obs if o.camera < n_cameras]))


def _static_feedback(wiz: Wizard, data: rio.SensorData) -> tuple[list, dict]:
    imu = wiz.rig.imu
    iv = rio.static_intervals(wiz.rig, data) if data.n_imu else []
    U = np.array([imu.accel_A @ s.accel_mean_m_s2 + imu.accel_bias_m_s2 for s in iv]).reshape(-1, 3)
    U = U / np.linalg.norm(U, axis=1, keepdims=True) if len(U) else U
    n_mk = wiz.rig.sensor_units[wiz.unit].n_markers
    obs = [o for o in data.observations if o.camera < len(wiz.rig.cameras)]
    t_o = np.array([o.t_s for o in obs])
    full = np.array([len(o.uv_px) >= n_mk for o in obs], dtype=float)
    seen = []
    for s in iv:  # markers in view while still: (nearly) every camera frame of the interval shows all markers
        a, b = np.searchsorted(t_o, [s.t_start_s, s.t_end_s])
        seen.append(bool(b > a and full[a:b].mean() > 0.8))
    good = [s for s, ok in zip(iv, seen) if ok]
    n_or = count_distinct_directions(U[np.array(seen, dtype=bool)], 20.0) if good else 0
    fb = {"n_intervals": len(iv), "n_intervals_with_markers": len(good), "n_orientations": int(n_or),
          "directions_B": thin_directions(U), "sphere_coverage": sphere_coverage(U, 35.0),
          "intervals": [{"t_start_s": s.t_start_s, "t_end_s": s.t_end_s, "markers_in_view": ok}
                        for s, ok in zip(iv, seen)]}
    return good, fb


class MarkerBodyWizard(Wizard):
    """``MarkerBodyWizard(rig, unit=0, min_orientations=6, target_motion_s=45, min_rate_rad_s=0.6)``
    (``min_rate_rad_s``: the RMS rate about each body axis that counts as brisk; ``calibration_motion``
    has about 0.8)."""

    kind = "marker_body"
    STEPS = (
        Step("static", "Hold still in several orientations",
             "Hold the Sensor Unit perfectly still (braced, 3-5 s) in at least 6 orientations, turned about "
             "different axes, ALL markers in view of both cameras. Then go on to the motion step."),
        Step("motion", "Brisk free-hand rotation",
             "Rotate the Sensor Unit briskly back and forth about all three of its axes (about +-35 deg, "
             "1-2 times a second) for 45-60 s, keeping every marker in view of both cameras."),
    )

    def _reset_extra(self) -> None:
        self.unit = int(self.options.get("unit", 0))
        if not 0 <= self.unit < len(self.rig.sensor_units):
            raise CalibrationError(f"sensor unit {self.unit} out of range")
        self.min_orientations = int(self.options.get("min_orientations", 6))
        self.target_motion_s = float(self.options.get("target_motion_s", 45.0))
        self.min_rate = float(self.options.get("min_rate_rad_s", 0.6))
        self._static_result = None

    @property
    def index(self) -> int:
        return self.unit

    def _static_fb(self):
        n = self.buffer(0).n_imu + len(self.buffer(0).observations)
        if getattr(self, "_static_cache", (None,))[0] != n:
            self._static_cache = (n, _static_feedback(self, self.data(0)))
        return self._static_cache[1]

    def _analyse(self) -> dict:
        good, fb = self._static_fb()
        if self._step == 0:
            n_or = fb["n_orientations"]
            frac = min(1.0, n_or / self.min_orientations)
            hint = (f"{n_or} of {self.min_orientations} orientations: turn to another one and hold still"
                    if n_or < self.min_orientations else "enough orientations: go on to the motion step")
            warn = [] if fb["n_intervals"] == fb["n_intervals_with_markers"] else \
                ["some rest periods did not show every marker in every camera: they are not used"]
            return {"fraction": frac, "hint": hint, "warnings": warn, "static": good, "feedback": {"static": fb}}
        d = self.data(1)
        w, _ = rio.calibrated_imu(self.rig.imu, d.gyro_raw_rad_s, d.accel_raw_m_s2)
        rms = np.sqrt(np.mean(w ** 2, axis=0)) if len(w) else np.zeros(3)
        T = d.n_imu / self.rig.imu.rate_hz
        vis = _visible_fraction(d.observations, len(self.rig.cameras), self.rig.sensor_units[self.unit].n_markers)
        exc = float(min(1.0, rms.min() / self.min_rate))
        frac = min(1.0, T / self.target_motion_s) * exc
        weak = [ax for ax, r in zip("xyz", rms) if r < self.min_rate]
        hint = (f"rotate more about the body {', '.join(weak)} axis" if weak and T > 3 else
                f"keep going: {T:.0f} of {self.target_motion_s:.0f} s" if T < self.target_motion_s else
                "enough motion: compute the calibration")
        warn = [] if vis > 0.9 or not d.observations else \
            [f"only {100 * vis:.0f} % of the camera frames show every marker: stay in view of both cameras"]
        return {"fraction": frac, "hint": hint, "warnings": warn, "static": good,
                "feedback": {"static": fb, "motion_s": T, "rms_rate_B_rad_s": rms.tolist(),
                             "peak_rate_rad_s": float(np.linalg.norm(w, axis=1).max()) if len(w) else 0.0,
                             "markers_visible_fraction": vis}}

    def _check_static(self) -> None:
        fb = self.analysis()["feedback"]["static"]
        if fb["n_orientations"] < 3:
            raise CalibrationError(f"{fb['n_orientations']} static orientations with every marker in view, need at "
                                   "least 3 (better 6+) turned about different axes")

    def _step_done(self) -> tuple[bool, str]:
        try:
            self._check_static()
        except CalibrationError as e:
            return False, e.reason
        return True, "ok"

    def _check(self) -> None:
        if self._step == 0:
            raise CalibrationError("finish the static step, then record the motion step")
        a = self.analysis()
        T, rms = a["feedback"]["motion_s"], np.asarray(a["feedback"]["rms_rate_B_rad_s"])
        if T < 10.0:
            raise CalibrationError(f"motion step too short: {T:.0f} s, need at least 10 s (better 45-60 s)")
        if rms.min() < 0.3 * self.min_rate:
            ax = "xyz"[int(np.argmin(rms))]
            raise CalibrationError(f"the motion hardly turns the unit about its {ax} axis (RMS {rms.min():.2f} rad/s): "
                                   "rotate briskly about all three axes")

    def static_rotation(self):
        """The rotation (and gravity) from the static step (:class:`marker_body.MarkerBodyRotation`)."""
        if self._static_result is None:
            d = self.data(0)
            good = self.analysis()["static"]
            poses = rio.marker_poses(self.rig, d.observations, windows=[(s.t_start_s, s.t_end_s) for s in good],
                                     every=5, unit_index=self.unit)
            self._static_result = cal.static_rotation(self.rig, good, poses[0], poses[2], self.unit)
        return self._static_result

    def _compute(self):
        try:
            q0 = self.static_rotation().q_MB_wxyz
        except CalibrationError:
            q0 = None  # the batch starts from the hand-eye rotation of the motion itself
        return cal.calibrate_marker_body(self.data(1), self.rig, unit_index=self.unit, q_MB0_wxyz=q0)

    def feed(self, items) -> int:
        n = super().feed(items)
        if n and self._step == 0:
            self._static_result = None
        return n

    def review(self, active_rig_doc: dict) -> dict:
        out = super().review(active_rig_doc)
        try:
            r = self.static_rotation()
            out["static_rotation"] = {"q_MB_wxyz": r.q_MB_wxyz.tolist(), "quality": r.quality(),
                                      "g_C_m_s2": None if r.g_C_m_s2 is None else r.g_C_m_s2.tolist()}
        except CalibrationError as e:
            out["static_rotation"] = {"refused": e.reason}
        return out


class GravityWizard(Wizard):
    """``GravityWizard(rig, unit=0, min_orientations=4)``."""

    kind = "gravity"
    STEPS = (Step("hold", "Hold still in several orientations",
                  "Hold the Sensor Unit perfectly still (braced, 3-5 s) in 4 or more orientations, ALL markers "
                  "in view of both cameras."),)

    def _reset_extra(self) -> None:
        self.unit = int(self.options.get("unit", 0))
        self.min_orientations = int(self.options.get("min_orientations", 4))

    def _analyse(self) -> dict:
        good, fb = _static_feedback(self, self.data())
        n_or = fb["n_orientations"]
        hint = (f"{n_or} of {self.min_orientations} orientations: turn to another one and hold still"
                if n_or < self.min_orientations else "enough orientations: compute")
        return {"fraction": min(1.0, n_or / self.min_orientations), "hint": hint, "warnings": [], "static": good,
                "feedback": fb}

    def _check(self) -> None:
        if len(self.analysis()["static"]) < 2:
            raise CalibrationError(f"{len(self.analysis()['static'])} static interval(s) with every marker in view, "
                                   "need at least 2")

    def _compute(self):
        d = self.data()
        good = self.analysis()["static"]
        poses = None
        est = [e for e in d.estimates if any(s.t_start_s <= e.t_s <= s.t_end_s for s in good)]
        if len(est) >= 3 * len(good):  # tracker estimates: body poses with the rig's marker-body transform
            r, q = rio.body_to_marker(self.rig, np.array([e.p_C for e in est]), np.array([e.q_BC for e in est]),
                                      self.unit)
            poses = (np.array([e.t_s for e in est]), r, q)
        return cal.calibrate_gravity(d, self.rig, unit_index=self.unit, intervals=good, poses=poses)


__all__ = ["MarkerBodyWizard", "GravityWizard"]
