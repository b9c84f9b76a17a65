"""Camera intrinsics and stereo extrinsics wizards (thesis 5.4.1; :mod:`calib_wizard.algorithms.camera`).

The technician holds the planar LED target still in many poses. Each still
period (same blob count as the target's LEDs, blobs within 2.5 px of their
running mean for 0.5 s) is averaged into one view
(:func:`camera.average_still_views` on the period's frames), labelled and
either accepted or refused as adding nothing (:class:`camera.ViewSelector`:
nearly the same orientation AND position as a view already taken). Live
feedback: views so far, image coverage grid, tilt histogram, the last
decision and what to do next (uncovered image cells, more tilt).

Lazy imports (deliberate, start time): scipy and the optical tracker (numba) are imported by the
step that uses them.
"""
from __future__ import annotations

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms.camera import ViewSelector, average_still_views
from calib_wizard.steps._base import Step, Wizard
from rig.io import load_target


class StillSegmenter:
    """Incremental still-period detection for one camera; :meth:`add` returns a finished
    :class:`camera.StillView` (or None). Same rule as :func:`camera.average_still_views`."""

    def __init__(self, n_markers: int, still_px: float = 2.5, min_still_s: float = 0.5, max_gap_s: float = 0.1):
        self.n = n_markers
        self.still_px = still_px
        self.min_still_s = min_still_s
        self.max_gap_s = max_gap_s
        self._t: list[float] = []
        self._b: list[np.ndarray] = []

    @property
    def holding_s(self) -> float:
        return self._t[-1] - self._t[0] if len(self._t) > 1 else 0.0

    def _close(self):
        view = None
        if self._t and self._t[-1] - self._t[0] >= self.min_still_s:
            views = average_still_views(self._t, self._b, n_markers=self.n, still_px=self.still_px,
                                        min_still_s=self.min_still_s, max_gap_s=self.max_gap_s)
            view = views[0] if views else None
        self._t, self._b = [], []
        return view

    def add(self, t_s: float, blobs: np.ndarray):
        from scipy.optimize import linear_sum_assignment

        b = np.asarray(blobs, dtype=float).reshape(-1, 2)
        if len(b) != self.n:
            return self._close()
        done = None
        if self._t:
            mean = np.mean(self._b, axis=0)
            D = np.linalg.norm(mean[:, None, :] - b[None, :, :], axis=2)
            r, c = linear_sum_assignment(D)
            if t_s - self._t[-1] > self.max_gap_s or D[r, c].max() > self.still_px:
                done = self._close()
            else:
                b = b[c]  # the segment's blob order (the sensor does not label blobs)
        self._t.append(float(t_s))
        self._b.append(b)
        return done

    def flush(self):
        return self._close()


def _coverage_hint(cov: dict, n_tilted: int, n_views: int, target_views: int) -> str:
    g = np.asarray(cov["grid_counts"])
    empty = np.argwhere(g == 0)
    if n_views and len(empty):
        rows, cols = g.shape
        names = []
        for r, c in empty[:3]:
            v = "top" if r == 0 else ("bottom" if r == rows - 1 else "middle")
            h = "left" if c == 0 else ("right" if c == cols - 1 else "centre")
            names.append(f"{v}-{h}")
        return "bring the target into the empty image regions: " + ", ".join(names)
    if n_views and n_tilted < max(3, n_views // 3):
        return "tilt the target more (30-50 deg towards or away from the camera)"
    if n_views < target_views:
        return f"keep going: {n_views} of about {target_views} views; vary position, distance, tilt and turn"
    return "enough views: compute the calibration"


class CameraWizard(Wizard):
    """Intrinsics of one camera: ``CameraWizard(rig, target=None, camera=0, target_views=100,
    distortion="radial", min_views=15)``."""

    kind = "camera"
    STEPS = (Step("views", "Target views",
                  "Hold the 4-LED target still (about 1 s) in many poses all over the image: near and far, "
                  "in the corners, tilted 20-50 deg in every direction and turned in plane. Each still pose is "
                  "one view; a pose too close to one already taken is refused. About 100 views."),)

    def _reset_extra(self) -> None:
        if self.target is None:
            self.target = load_target(None)
        self.camera = int(self.options.get("camera", 0))
        if not 0 <= self.camera < len(self.rig.cameras):
            raise CalibrationError(f"camera {self.camera} out of range: the rig has {len(self.rig.cameras)} cameras")
        cam = self.rig.cameras[self.camera]
        self.target_views = int(self.options.get("target_views", 100))
        self.min_views = int(self.options.get("min_views", 15))
        self.distortion = self.options.get("distortion", "radial")
        self.selector = ViewSelector(self.target, (cam.width, cam.height), cam.K, cam.dist)
        self.segmenter = StillSegmenter(len(self.target.markers_T_m))
        self.views: list = []  # accepted StillViews
        self.last_decision = {"accepted": None, "reason": "no view yet: hold the target still"}
        self.n_refused = 0

    @property
    def index(self) -> int:
        return self.camera

    def _on_camera(self, obs) -> None:
        if obs.camera == self.camera:
            self._take(self.segmenter.add(obs.t_s, obs.uv_px))

    def _take(self, view) -> None:
        if view is None:
            return
        d = self.selector.consider(view.points_px)
        self.last_decision = {"accepted": d.accepted, "reason": d.reason, "t_s": view.t_start_s}
        if d.accepted:
            self.views.append(view)
        else:
            self.n_refused += 1

    def _n_tilted(self, deg: float = 15.0) -> int:
        return sum(1 for v in self.selector.views if v.tilt_deg >= deg)

    def _analyse(self) -> dict:
        cov = self.selector.coverage().to_dict()
        n = len(self.views)
        nt = self._n_tilted()
        frac = np.mean([min(1.0, n / self.target_views), cov["fraction_cells_covered"],
                        min(1.0, nt / max(1.0, self.target_views / 3))])
        warnings = []
        seen = self._blobs_seen.get(self.camera)
        n_mk = len(self.target.markers_T_m)
        if seen is not None and seen not in (0, n_mk):
            warnings.append(f"camera {self.camera} sees {seen} blobs, the target has {n_mk} LEDs (reflection, "
                            "another light, or an LED out of view)")
        return {"fraction": float(frac), "hint": _coverage_hint(cov, nt, n, self.target_views),
                "warnings": warnings,
                "feedback": {"n_views": n, "target_views": self.target_views, "n_refused": self.n_refused,
                             "n_tilted": nt, "coverage": cov, "last_decision": self.last_decision,
                             "holding_s": self.segmenter.holding_s}}

    def _check(self) -> None:
        n = len(self.views)
        if n < self.min_views:
            raise CalibrationError(f"too few views: {n}, need at least {self.min_views} (about "
                                   f"{self.target_views} for a good calibration)")
        if self._n_tilted() < 3:
            raise CalibrationError(f"views too similar: only {self._n_tilted()} tilted by 15 deg or more (need 3); "
                                   "frontal views cannot separate the focal length from the distance")

    def _compute(self):
        return cal.calibrate_camera(None, self.rig, self.target, index=self.camera, distortion=self.distortion,
                                    min_views=self.min_views, views=list(self.views))


class StereoWizard(Wizard):
    """Extrinsics of camera ``camera`` (>= 1) w.r.t. camera 0: ``StereoWizard(rig, target=None, camera=1,
    target_pairs=40, min_views=10)``. The rig's intrinsics are used (calibrate them first)."""

    kind = "stereo"
    STEPS = (Step("pairs", "Target seen by both cameras",
                  "Hold the 4-LED target still (about 1 s) where BOTH cameras see all its LEDs, in many poses: "
                  "near and far, left and right, tilted 20-50 deg. About 40 poses."),)

    def _reset_extra(self) -> None:
        if self.target is None:
            self.target = load_target(None)
        self.camera = int(self.options.get("camera", 1))
        if not 1 <= self.camera < len(self.rig.cameras):
            raise CalibrationError(f"stereo needs a camera index 1..{len(self.rig.cameras) - 1}, got {self.camera}")
        self.target_pairs = int(self.options.get("target_pairs", 40))
        self.min_views = int(self.options.get("min_views", 10))
        n = len(self.target.markers_T_m)
        c0 = self.rig.cameras[0]
        self.selector = ViewSelector(self.target, (c0.width, c0.height), c0.K, c0.dist)
        self.seg = {0: StillSegmenter(n), self.camera: StillSegmenter(n)}
        self.pending: dict[int, list] = {0: [], self.camera: []}
        self.pairs: list[tuple] = []
        self.last_decision = {"accepted": None, "reason": "no view yet: hold the target still in view of both cameras"}
        self.n_refused = 0

    @property
    def index(self) -> int:
        return self.camera

    def _on_camera(self, obs) -> None:
        c = int(obs.camera)
        if c not in self.seg:
            return
        v = self.seg[c].add(obs.t_s, obs.uv_px)
        if v is not None:
            self.pending[c].append(v)
            self._match()

    def _match(self) -> None:
        """Pair the pending still views of the two cameras that overlap in time (the same pose)."""
        c1 = self.camera
        left0, used1 = [], set()
        for v0 in self.pending[0]:
            j = next((j for j, v1 in enumerate(self.pending[c1]) if j not in used1 and
                      min(v0.t_end_s, v1.t_end_s) - max(v0.t_start_s, v1.t_start_s) > 0.3), None)
            if j is None:
                left0.append(v0)
                continue
            used1.add(j)
            d = self.selector.consider(v0.points_px)
            self.last_decision = {"accepted": d.accepted, "reason": d.reason, "t_s": v0.t_start_s}
            if d.accepted:
                self.pairs.append((v0, self.pending[c1][j]))
            else:
                self.n_refused += 1
        left1 = [v for j, v in enumerate(self.pending[c1]) if j not in used1]
        # a view whose partner would have ended by now is never paired: keep the recent few only
        self.pending = {0: left0[-3:], c1: left1[-3:]}

    def _analyse(self) -> dict:
        cov = self.selector.coverage().to_dict()
        n = len(self.pairs)
        frac = np.mean([min(1.0, n / self.target_pairs), cov["fraction_cells_covered"]])
        warnings = []
        n_mk = len(self.target.markers_T_m)
        for c in (0, self.camera):
            seen = self._blobs_seen.get(c)
            if seen is not None and seen != n_mk:
                warnings.append(f"camera {c} sees {seen} blobs, the target has {n_mk} LEDs")
        hint = (f"keep going: {n} of about {self.target_pairs} poses seen by both cameras" if n < self.target_pairs
                else "enough poses: compute the calibration")
        return {"fraction": float(frac), "hint": hint, "warnings": warnings,
                "feedback": {"n_pairs": n, "target_pairs": self.target_pairs, "n_refused": self.n_refused,
                             "coverage": cov, "last_decision": self.last_decision,
                             "holding_s": {str(c): s.holding_s for c, s in self.seg.items()}}}

    def _check(self) -> None:
        if len(self.pairs) < self.min_views:
            raise CalibrationError(f"too few poses seen by both cameras: {len(self.pairs)}, need at least "
                                   f"{self.min_views}")

    def _compute(self):
        return cal.calibrate_stereo(None, self.rig, self.target, index=self.camera, min_views=self.min_views,
                                    pairs=list(self.pairs))


__all__ = ["CameraWizard", "StereoWizard", "StillSegmenter"]
