"""IMU wizards: accelerometer (thesis 3.3.2 / Dorveaux), gyroscope (5.4.3), noise (Allan, 2.1.2.1).

- :class:`AccelWizard`: slow turning through many orientations; quasi-static
  samples (Lötters' norm test, :func:`static_detect.quasi_static_mask`) averaged
  in 0.1 s blocks; feedback: gravity directions held in body axes, sphere
  coverage, the spread of the directions, the quasi-static fraction.
- :class:`GyroWizard`: hold still in several orientations; static intervals
  found automatically (:func:`static_detect.detect_static_intervals`);
  feedback: intervals, static time, orientations (for the g-sensitivity ``G``).
- :class:`NoiseWizard`: one long static recording; motion restarts it (the
  data before the motion is dropped, with a warning); feedback: the time at
  rest against what the white noise (1 min) and the bias walk (20 crossover
  times, from the rig's prior densities: about 45 min for the thesis IMU) need.
"""
from __future__ import annotations

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms._common import count_distinct_directions, direction_spread
from calib_wizard.algorithms.accel import fit_condition
from calib_wizard.algorithms.static_detect import moving_variance, sample_sigmas

# the accelerometer fit refuses above 1e12 at its solution; demand a margin before saying "ready"
FIT_COND_READY = 1e10
from calib_wizard.steps._base import Step, Wizard, sphere_coverage, thin_directions


def _unit(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float).reshape(-1, 3)
    n = np.linalg.norm(x, axis=1, keepdims=True)
    return x[n[:, 0] > 1e-9] / n[n[:, 0] > 1e-9]


class AccelWizard(Wizard):
    """``AccelWizard(rig, target_coverage=0.7, min_orientations=9)``."""

    kind = "accel"
    STEPS = (Step("turn", "Turn slowly through all orientations",
                  "Turn the Sensor Unit SLOWLY (no jerks, about a quarter turn in 3 s) so that every side points "
                  "up in turn: roll, pitch, and everything in between, for 2-5 minutes. Pauses are fine."),)

    def _reset_extra(self) -> None:
        self.target_coverage = float(self.options.get("target_coverage", 0.7))
        self.min_orientations = int(self.options.get("min_orientations", 9))
        self.fit_every_s = float(self.options.get("fit_every_s", 1.0))
        self._fit_state = None  # (n_imu at the last trial fit, accepted)
        self._fit_reason = ""

    def _blocks(self) -> np.ndarray:
        d = self.data()
        if d.n_imu < 0.5 * self.rig.imu.rate_hz:
            return np.zeros((0, 3))
        try:
            return cal.accel_blocks(d, self.rig)
        except CalibrationError:
            return np.zeros((0, 3))

    def _analyse(self) -> dict:
        d = self.data()
        y = self._blocks()
        U = _unit(y)
        cov = sphere_coverage(U)
        eig = direction_spread(U)[0] if len(U) > 2 else 0.0
        n_dist = count_distinct_directions(U, 10.0) if len(U) else 0
        cond = fit_condition(y) if len(y) >= 9 else float("inf")
        determined = cond < FIT_COND_READY and self._fit_determines(d, cov, eig, n_dist)
        n_block = max(2, int(round(0.1 * self.rig.imu.rate_hz)))
        qs = float(len(y) * n_block / d.n_imu) if d.n_imu else 0.0
        warnings = []
        if d.n_imu > 5 * self.rig.imu.rate_hz and qs < 0.3:
            warnings.append(f"only {100 * qs:.0f} % of the samples are quasi-static: turn more slowly and smoothly")
        ready = cov >= self.target_coverage and determined
        hint = ("enough orientations: compute the calibration" if ready else
                "keep turning: point the sides that have not been up yet upwards" if cov < self.target_coverage
                else "keep turning, also about another axis: these orientations do not yet fix all nine parameters")
        fraction = min(1.0, cov / self.target_coverage)
        if not determined:
            fraction = min(fraction, 0.95)  # the bar is full only when the fit is determined
        return {"fraction": fraction, "hint": hint, "warnings": warnings,
                "feedback": {"directions_B": thin_directions(U), "sphere_coverage": cov,
                             "direction_min_eig": float(eig), "n_distinct_orientations": int(n_dist),
                             "fit_condition": cond if np.isfinite(cond) else None,
                             "fit_determined": bool(determined),
                             "n_blocks": int(len(y)), "quasi_static_fraction": qs}}

    def _fit_determines(self, d, cov: float, eig: float, n_dist: int) -> bool:
        """Whether the fit itself accepts the data (its uncertainty test is the real criterion; the
        coverage numbers only approximate it). The fit takes ~60 ms per minute of data, so it is
        re-run at most once per ``fit_every_s`` of new IMU data, and only once the cheap checks pass."""
        if cov < self.target_coverage or eig < 0.04 or n_dist < self.min_orientations:
            return False
        if self._fit_state is not None and d.n_imu < self._fit_state[0] + self.fit_every_s * self.rig.imu.rate_hz:
            return self._fit_state[1]
        try:
            cal.calibrate_accel(d, self.rig)
            ok, self._fit_reason = True, ""
        except CalibrationError as e:
            ok, self._fit_reason = False, e.reason
        self._fit_state = (d.n_imu, ok)
        return ok

    def _check(self) -> None:
        a = self.analysis()["feedback"]
        if a["n_distinct_orientations"] < self.min_orientations:
            raise CalibrationError(f"too few orientations: {a['n_distinct_orientations']} distinct, need at least "
                                   f"{self.min_orientations}; turn the unit through more orientations")
        if a["direction_min_eig"] < 0.04:
            raise CalibrationError(f"orientations too similar: the gravity directions lie in a plane or a cone "
                                   f"(spread {a['direction_min_eig']:.3f} < 0.04); turn about another axis too")
        if a["fit_condition"] is None or a["fit_condition"] >= FIT_COND_READY:
            raise CalibrationError("these orientations do not yet determine all nine parameters of the fit "
                                   f"(condition {a['fit_condition'] or float('inf'):.2g} >= {FIT_COND_READY:.0e}); "
                                   "keep turning through more orientations")
        if not a["fit_determined"]:
            if a["sphere_coverage"] < self.target_coverage:
                raise CalibrationError(f"orientations cover {100 * a['sphere_coverage']:.0f} % of the sphere, need "
                                       f"{100 * self.target_coverage:.0f} %: keep turning")
            raise CalibrationError(f"{self._fit_reason or 'the fit is not determined yet'} "
                                   "(keep turning; the fit is retried as data arrives)")

    def _compute(self):
        return cal.calibrate_accel(self.data(), self.rig)


class GyroWizard(Wizard):
    """``GyroWizard(rig, min_orientations=6, target_static_s=120)``."""

    kind = "gyro"
    STEPS = (Step("hold", "Hold still in several orientations",
                  "Put the Sensor Unit down (or hold it braced) perfectly still for 5-10 s, then turn it to another "
                  "orientation and hold it still again; at least 6 orientations with different sides up. Rest "
                  "periods are found automatically."),)

    def _reset_extra(self) -> None:
        self.min_orientations = int(self.options.get("min_orientations", 6))
        self.target_static_s = float(self.options.get("target_static_s", 120.0))

    def intervals(self) -> list:
        return self.analysis()["intervals"]

    def _moving_now(self, window_s: float = 0.5) -> bool | None:
        d = self.data()
        imu = self.rig.imu
        n = int(window_s * imu.rate_hz)
        if d.n_imu < n:
            return None
        sg, sa = sample_sigmas(imu.rate_hz, imu.noise, imu.gyro_lsb_rad_s, imu.accel_lsb_m_s2)
        g, a = d.gyro_raw_rad_s[-n:], d.accel_raw_m_s2[-n:]
        return bool(g.var(axis=0).max() > 1.8 * sg * sg or a.var(axis=0).max() > 1.8 * sa * sa)

    def _analyse(self) -> dict:
        d = self.data()
        iv = rio.static_intervals(self.rig, d) if d.n_imu else []
        imu = self.rig.imu
        U = _unit([imu.accel_A @ s.accel_mean_m_s2 + imu.accel_bias_m_s2 for s in iv]) if iv else np.zeros((0, 3))
        n_or = count_distinct_directions(U, 20.0) if len(U) else 0
        static_s = float(sum(s.n for s in iv) / imu.rate_hz)
        frac = 0.5 * min(1.0, static_s / self.target_static_s) + 0.5 * min(1.0, n_or / self.min_orientations)
        moving = self._moving_now()
        hint = ("hold still" if moving else "still: keep holding") if static_s < self.target_static_s or \
            n_or < self.min_orientations else "enough rest: compute the calibration"
        if n_or < self.min_orientations and not moving and iv and d.t_imu_s[-1] - (iv[-1].t_end_s or 0) < 0.5 and \
                (iv[-1].n / imu.rate_hz) > 8:
            hint = "this orientation is done: turn the unit to another side up and hold still"
        return {"fraction": frac, "hint": hint, "warnings": [], "intervals": iv,
                "feedback": {"n_intervals": len(iv), "static_s": static_s, "target_static_s": self.target_static_s,
                             "n_orientations": int(n_or), "min_orientations": self.min_orientations,
                             "directions_B": thin_directions(U), "moving": moving,
                             "intervals": [{"t_start_s": s.t_start_s, "t_end_s": s.t_end_s} for s in iv]}}

    def _check(self) -> None:
        if not self.analysis()["intervals"]:
            raise CalibrationError("no static interval yet: hold the unit perfectly still for 5 s or more")

    def _compute(self):
        return cal.calibrate_gyro(self.data(), self.rig, intervals=self.analysis()["intervals"])


class NoiseWizard(Wizard):
    """``NoiseWizard(rig, min_duration_s=60)``: one static recording, as long as possible."""

    kind = "noise"
    STEPS = (Step("rest", "Leave the unit at rest",
                  "Put the Sensor Unit on a steady table and do not touch it (nor the table). One minute gives the "
                  "white-noise densities; the bias random walk needs tens of minutes (the progress bar shows how "
                  "long). Any motion restarts the recording."),)

    def _reset_extra(self) -> None:
        self.min_duration_s = float(self.options.get("min_duration_s", 60.0))
        self._checked = 0  # samples of the buffer already checked for motion
        self._dropped_s = 0.0

    def _required_s(self) -> float:
        n = self.rig.imu.noise
        return float(max(20 * np.sqrt(3) * n.gyro_white_rad_s_rtHz / n.gyro_bias_walk_rad_s2_rtHz,
                         20 * np.sqrt(3) * n.accel_white_m_s2_rtHz / n.accel_bias_walk_m_s3_rtHz))

    def _scan_motion(self) -> None:
        """Drop everything up to the last motion in the new data (moving variance over 0.5 s)."""
        buf = self.buffer()
        d = buf.data()
        imu = self.rig.imu
        n_win = int(0.5 * imu.rate_hz)
        if d.n_imu < n_win or d.n_imu - self._checked < n_win // 2:
            return
        s0 = max(0, self._checked - n_win)
        sg, sa = sample_sigmas(imu.rate_hz, imu.noise, imu.gyro_lsb_rad_s, imu.accel_lsb_m_s2)
        vg = moving_variance(d.gyro_raw_rad_s[s0:], n_win).max(axis=1)
        va = moving_variance(d.accel_raw_m_s2[s0:], n_win).max(axis=1)
        moving = np.flatnonzero((vg > 2.5 * sg * sg) | (va > 2.5 * sa * sa))
        self._checked = d.n_imu
        if len(moving):
            cut = s0 + int(moving[-1]) + n_win  # restart after the motion (half a window of margin each side)
            t_cut = float(d.t_imu_s[min(cut, d.n_imu - 1)])
            self._dropped_s += float(d.t_imu_s[min(cut, d.n_imu - 1)] - d.t_imu_s[0])
            self._warnings.append(f"motion at t = {t_cut:.1f} s: the static recording restarted")
            self._warnings = self._warnings[-5:]
            buf.keep_from(cut)
            self._checked = buf.n_imu

    def _analyse(self) -> dict:
        self._scan_motion()
        d = self.data()
        T = d.n_imu / self.rig.imu.rate_hz
        req = self._required_s()
        hint = (f"at rest for {T:.0f} s: {max(0.0, self.min_duration_s - T):.0f} s more for the white noise"
                if T < self.min_duration_s else
                f"white noise ready; the bias walk needs {req / 60:.0f} min at rest ({T / 60:.1f} min so far)"
                if T < req else "long enough for the bias random walk: compute")
        return {"fraction": min(1.0, T / req), "hint": hint, "warnings": [],
                "feedback": {"rest_s": T, "white_noise_s": self.min_duration_s, "bias_walk_s": req,
                             "white_ready": T >= self.min_duration_s, "bias_walk_ready": T >= req}}

    def feed(self, items) -> int:
        n = super().feed(items)
        if self.buffer().n_imu - self._checked > 5 * self.rig.imu.rate_hz:
            self._scan_motion()  # bounded work per call, and the buffer does not grow with moving data
        return n

    def _check(self) -> None:
        self.analysis()
        T = self.data().n_imu / self.rig.imu.rate_hz
        if T < self.min_duration_s:
            raise CalibrationError(f"static recording too short: {T:.0f} s at rest, need at least "
                                   f"{self.min_duration_s:.0f} s")

    def _compute(self):
        return cal.calibrate_noise(self.data(), self.rig)


__all__ = ["AccelWizard", "GyroWizard", "NoiseWizard"]
