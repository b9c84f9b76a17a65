"""Pivot calibration wizard: the tip of a tool (``pivot``) or of a Sensor Unit's tool (``pivot_unit``).

One step: the technician puts the tip in a divot and turns the tool about it in a cone. The
poses of the chosen body come from the frames with its marker model through the optical pose
code (:func:`calib_wizard.recording_io.body_poses`; no multi-body tracker: the other bodies'
blobs are spurious to it).

Live feedback (:meth:`PivotWizard.progress`): the optical pose of a frame that shows several
bodies costs tens of milliseconds, so the live analysis takes at most ``live_per_analysis``
new exposures each time it runs (the newest ones; the session calls it a few times a
second and slows down when it gets expensive): the live count of poses, the rotation spread
(``calib_wizard.algorithms.pivot.spread``: RMS rotation about the least-turned axis) and the
largest tilt, and the RMS residual of a trial least-squares pivot on those poses.
:meth:`compute` runs the full calibration on every ``every``-th exposure of the whole step
(:func:`calib_wizard.calibrate.calibrate_pivot`, the CLI's path).

Lazy imports (deliberate, start time): scipy and the optical tracker (numba) are imported by the
step that uses them.
"""
from __future__ import annotations

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms.pivot import pivot_calibration, spread
from calib_wizard.recording_io import body_rig
from calib_wizard.steps._base import Step, Wizard


class PivotWizard(Wizard):
    """``PivotWizard(rig, tool=0)`` (``pivot``) / :class:`PivotUnitWizard` ``(rig, unit=0)``; options
    ``method`` (``ransac`` | ``lsq``), ``min_poses``, ``target_poses``, ``min_spread_deg``,
    ``target_spread_deg``, ``every`` (compute: every n-th exposure), ``live_per_analysis``."""

    kind = "pivot"
    index_option = "tool"
    STEPS = (Step("pivot", "Pivot the tool about its tip",
                  "Put the tool's tip in a divot (a small cone-shaped hole) and keep it there. Turn the tool "
                  "slowly about the tip in a cone, 20-30 deg each way in every direction, for 20-30 s, its "
                  "markers in view of both cameras. Do not twist only about the shaft."),)

    def _reset_extra(self) -> None:
        o = self.options
        idx = o.get(self.index_option, o.get("index", 0))
        self.body = cal.pivot_body(self.rig, o.get("body"), self.kind, idx)
        self.method = str(o.get("method", "ransac"))
        self.min_poses = int(o.get("min_poses", 50))
        self.target_poses = int(o.get("target_poses", 300))
        self.min_spread_deg = float(o.get("min_spread_deg", 5.0))
        self.target_spread_deg = float(o.get("target_spread_deg", 10.0))
        self.every = int(o.get("every", 2))
        self.live_per_analysis = int(o.get("live_per_analysis", 3))
        from fusion.optical import OpticalTracker

        self._tracker = OpticalTracker(body_rig(self.rig, self.body.name), 0, use_prior=False)
        self._seen = 0  # observations looked at by the live analysis
        self._live: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t_s, p, R)
        self._live_tried = 0

    @property
    def index(self) -> int:
        return self.body.index

    def _live_update(self) -> None:
        from fusion.optical import group_exposures

        obs = self.buffer().observations
        new = obs[self._seen:]
        groups = group_exposures(new)
        if len(groups) <= 1:
            return  # the last exposure may still be incomplete
        done = groups[:-1]
        self._seen = len(obs) - len(groups[-1])
        for g in done[-self.live_per_analysis:]:
            self._live_tried += 1
            o = self._tracker.process(g)
            if o.ok:
                self._live.append((o.t_s, o.p_C, o.R_BC))

    def _analyse(self) -> dict:
        self._live_update()
        n = len(self._live)
        fb: dict = {"body": self.body.name, "tip_field": self.body.tip_field, "live_poses": n,
                    "live_tried": self._live_tried, "spread_deg": 0.0, "max_angle_deg": 0.0,
                    "rms_residual_mm": None, "tip_X_m": None}
        warn = []
        if n >= 3:
            R = np.array([x[2] for x in self._live])
            fb["spread_deg"], fb["max_angle_deg"] = spread(R)
        if n >= 10 and fb["spread_deg"] >= 2.0:
            try:
                r = pivot_calibration(np.array([x[1] for x in self._live]), R, method="lsq", min_spread_deg=2.0,
                                      max_rms_mm=np.inf)
                fb["rms_residual_mm"], fb["tip_X_m"] = r.rms_mm, r.tip_X_m.tolist()
                if r.rms_mm > 5.0:
                    warn.append(f"the tip moves ({r.rms_mm:.1f} mm RMS): keep it in the divot")
            except CalibrationError:
                pass
        if self._live_tried >= 10 and n < 0.5 * self._live_tried:
            warn.append(f"only {n} of {self._live_tried} exposures show {self.body.name!r}: keep its markers in "
                        "view of both cameras")
        frac = min(1.0, fb["spread_deg"] / self.target_spread_deg) * min(1.0, n / max(1, self.live_target()))
        hint = (f"turn more in every direction: spread {fb['spread_deg']:.1f} of {self.target_spread_deg:g} deg"
                if fb["spread_deg"] < self.target_spread_deg else
                "keep pivoting" if frac < 1.0 else "enough: compute the calibration")
        return {"fraction": frac, "hint": hint, "warnings": warn, "feedback": fb}

    def live_target(self) -> int:
        """Live poses for a full progress bar (the live analysis samples the exposures)."""
        return max(10, self.target_poses // 10)

    def _check(self) -> None:
        fb = self.analysis()["feedback"]
        n_exp = len(self.data().observations) // max(1, len(self.rig.cameras))
        if fb["live_poses"] < 10 or n_exp // self.every < self.min_poses:
            raise CalibrationError(f"{fb['live_poses']} poses of {self.body.name!r} so far ({n_exp} exposures): "
                                   f"pivot for longer (at least {self.min_poses * self.every} exposures)")
        if fb["spread_deg"] < self.min_spread_deg:
            raise CalibrationError(f"the tool turned too little about its tip: spread {fb['spread_deg']:.1f} deg, "
                                   f"need {self.min_spread_deg:g} deg: pivot it in a cone, about two axes")

    def _compute(self):
        return cal.calibrate_pivot(self.data(), self.rig, body=self.body.name, method=self.method, every=self.every,
                                   min_spread_deg=self.min_spread_deg, min_poses=min(self.min_poses, 10))


class PivotUnitWizard(PivotWizard):
    """The tip of a Sensor Unit's tool (``sensor_units[k].tip_B_m``)."""

    kind = "pivot_unit"
    index_option = "unit"


__all__ = ["PivotWizard", "PivotUnitWizard"]
