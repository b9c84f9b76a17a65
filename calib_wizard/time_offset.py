"""The camera time-offset calibration on recorded or collected data: the driver around
:mod:`calib_wizard.algorithms.time_offset` (which holds the model and the math).

- :func:`excited_window`: the part of the data with the most angular acceleration;
- :func:`time_offset_rates`: the coarse rate match (optical marker poses by
  :func:`calib_wizard.recording_io.tracked_marker_poses` against the calibrated gyro);
- :class:`LikelihoodReplay`: the filter-likelihood objective (tracker replays, no I/O);
- :func:`calibrate_time_offset`: both, the result for every camera, the refusals.

The data are at the exposure times of the rig's current offsets (``SensorData`` is built through
``pipeline.inputs``); the result is those offsets plus the estimated residual.

Lazy imports (deliberate, start time): the algorithms (OpenCV, scipy) and the tracker (numba) are
imported by the step that runs them.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms import time_offset as tof
from fusion.params import FilterParams
from fusion.types import ImuSample
from rig.model import Rig


def _say(progress, msg: str, frac: float = 0.0) -> None:
    if progress is not None:
        progress(msg, frac)


def excited_window(data: rio.SensorData, rig: Rig, window_s: float | None) -> rio.SensorData:
    """The ``window_s`` seconds of ``data`` with the most angular acceleration (what the time offset feeds
    on), or all of it (``None``, or a shorter recording)."""
    from calib_wizard.algorithms import time_offset as tof

    if window_s is None or data.duration_s <= window_s + 1.0 or data.n_imu < 2:
        return data
    w, _ = rio.calibrated_imu(rig.imu, data.gyro_raw_rad_s, data.accel_raw_m_s2)
    t_imu = data.t_imu_s
    t0s = np.arange(t_imu[0], t_imu[-1] - window_s, 1.0)
    score = [tof.angular_acceleration_rms(t_imu[(t_imu >= a) & (t_imu <= a + window_s)],
                                          w[(t_imu >= a) & (t_imu <= a + window_s)]) for a in t0s]
    a = float(t0s[int(np.argmax(score))])
    return data.imu_slice(a, a + window_s)


def time_offset_rates(data: rio.SensorData, rig: Rig, *, max_lag_s: float = 0.1, window_s: float | None = None,
                      unit_index: int = 0, progress=None):
    """The coarse residual time offset (:func:`time_offset.match_rates_poses`): optical marker poses of
    the most excited ``window_s`` of the recording (:func:`excited_window`; all by default) against the
    calibrated gyro."""
    data = excited_window(data, rig, window_s)
    if data.n_imu < 2 or not data.observations:
        raise CalibrationError("the recording needs IMU samples and camera frames of the moving Sensor Unit")
    w, _ = rio.calibrated_imu(rig.imu, data.gyro_raw_rad_s, data.accel_raw_m_s2)
    t_imu = data.t_imu_s
    obs = data.observations
    spread = max(c.time_offset_s for c in rig.cameras) - min(c.time_offset_s for c in rig.cameras)
    _say(progress, f"time offset: optical poses of {len(obs)} camera frames", 0.05)
    t_p, _, q_p = rio.tracked_marker_poses(rig, obs, unit_index=unit_index, progress=progress, tol_s=0.002 + spread)
    _say(progress, f"time offset: matching the rotation angles of {len(t_p)} optical poses with the gyro", 0.25)
    return tof.match_rates_poses(t_p, q_p, t_imu, w, camera_period_s=1.0 / rig.camera_rate_hz, max_lag_s=max_lag_s)


# The association gate of the likelihood replays: the objective sums the NIS of what was associated,
# and a blob that drops out of the 99.9 % gate at one offset and not at the next makes J jump by the
# gate (13.8 for 2 dof) against a curvature of tens per ms^2. A 1 - 1e-9 gate (d^2 = 41) leaves
# nothing near it in clean data; reflections and spurious blobs are still far outside it.
GATE_PROB = 1.0 - 1e-9


class LikelihoodReplay:
    """``objective(deltas) -> (sum NIS, dof)``: the recording through the tracker (RIEKF) with the frames
    of camera ``i`` moved by ``-deltas[i]``, in device-time order (no roll-back: each innovation is
    conditioned on everything before it, the prediction-error decomposition of the likelihood), with
    a fixed pixel noise (an adaptive one would grow with a wrong offset and flatten the NIS), summed
    over the corrections of the frames STAMPED from ``t_start_s`` on (default: ``settle_s`` after the first
    correction of the first run; by stamp, so that the same frames count whatever the offsets)."""

    def __init__(self, data: rio.SensorData, rig: Rig, *, sigma_px: float, settle_s: float = 1.0,
                 filter_name: str = "riekf", unit_index: int = 0, interpolate: bool = True):
        w, a = rio.calibrated_imu(rig.imu, data.gyro_raw_rad_s, data.accel_raw_m_s2)
        self.imu = [ImuSample(float(t), w[k], a[k]) for k, t in enumerate(data.t_imu_s)]
        self._t, self._w, self._a = np.asarray(data.t_imu_s, float), w, a
        self.interpolate = interpolate
        self.obs = list(data.observations)
        self.rig = rig
        self.sigma_px = float(sigma_px)
        self.settle_s = float(settle_s)
        self.filter_name = filter_name
        self.unit_index = unit_index
        self.evaluations = 0
        self.t_start_s: float | None = None

    def inputs(self, deltas: np.ndarray) -> list:
        d = np.asarray(deltas, dtype=float).reshape(-1)
        moved = [replace(o, t_s=round(o.t_s - float(d[o.camera]), 6)) if 0 <= o.camera < len(d) else o
                 for o in self.obs]
        extra = []
        if self.interpolate:
            # an IMU sample interpolated at each exposure: the filter then integrates up to the exposure
            # with the linear input model it uses between samples, instead of holding the last sample
            # (the real-time best guess); otherwise J depends on where the candidate exposure falls
            # between two IMU samples, a ripple with the IMU period that pulls the optimum
            te = np.array(sorted({o.t_s for o in moved}))
            k = np.clip(np.searchsorted(self._t, te) - 1, 0, len(self._t) - 2)
            u = (te - self._t[k]) / (self._t[k + 1] - self._t[k])
            inside = (u > 1e-9) & (u < 1 - 1e-9)
            for j in np.nonzero(inside)[0]:
                i, f = k[j], u[j]
                extra.append(ImuSample(float(te[j]), (1 - f) * self._w[i] + f * self._w[i + 1],
                                       (1 - f) * self._a[i] + f * self._a[i + 1]))
        return sorted(self.imu + extra + moved, key=lambda i: (i.t_s, not isinstance(i, ImuSample)))

    def run(self, deltas: np.ndarray, *, adaptive: bool = False):
        """``(sum NIS, dof, tracker)`` of one replay."""
        from fusion.tracker import Tracker, TrackerConfig

        params = FilterParams.from_rig(self.rig, sigma_px=self.sigma_px)
        d = np.asarray(deltas, dtype=float).reshape(-1)
        acc = [0.0, 0]

        def book(rep) -> None:  # every correction's report (the inputs are in order: no roll-back)
            if rep.n_used == 0 or not math.isfinite(rep.nis):
                return
            dc = float(d[rep.camera]) if 0 <= rep.camera < len(d) else float(d.mean())  # -1: an exposure
            if self.t_start_s is None:  # midway between frames: no stamp is near the boundary
                self.t_start_s = rep.t_s + dc + self.settle_s + 0.5 / self.rig.camera_rate_hz
            if rep.t_s + dc >= self.t_start_s:
                acc[0] += rep.nis
                acc[1] += rep.dof

        # the tracker's rig carries the candidate offsets: frames of one trigger are then still one exposure
        # (initialisation) and one tick of the camera clock when the candidates move the cameras apart
        cams = tuple(replace(c, time_offset_s=c.time_offset_s + float(d[i])) if i < len(d) else c
                     for i, c in enumerate(self.rig.cameras))
        tr = Tracker(replace(self.rig, cameras=cams), self.filter_name, params, TrackerConfig(adaptive_pixel_noise=adaptive, gate_prob=GATE_PROB),
                     self.unit_index, report_sink=book)
        for inp in self.inputs(deltas):
            tr.step(inp)
        self.evaluations += 1
        return acc[0], int(acc[1]), tr

    def __call__(self, deltas: np.ndarray) -> tuple[float, int]:
        nis, dof, _ = self.run(deltas)
        return nis, dof


def calibrate_time_offset(data: rio.SensorData, rig: Rig, *, per_camera: bool = False, max_lag_s: float = 0.1,
                          max_sigma_s: float = 0.5e-3, coarse_max_sigma_s: float = 5e-3, fine: bool = True,
                          settle_s: float = 1.0, window_s: float | None = None, unit_index: int = 0,
                          coarse=None, progress=None):
    """``cameras[i].time_offset_s`` of every camera (module doc, :mod:`calib_wizard.algorithms.time_offset`).

    One offset for all cameras by default (they are triggered together; their current differences
    are kept), ``per_camera`` for one each. ``fine=False`` stops after the rate match. Refused
    (:class:`CalibrationError`, saying what motion is needed) when the result is less precise than
    ``max_sigma_s``. ``window_s``: only the most excited ``window_s`` seconds (each likelihood replay
    costs about a tenth of the recording's duration)."""
    data = excited_window(data, rig, window_s)
    m = len(rig.cameras)
    previous = np.array([c.time_offset_s for c in rig.cameras], dtype=float)
    if coarse is None:
        coarse = time_offset_rates(data, rig, max_lag_s=max_lag_s, unit_index=unit_index, progress=progress)
    dt = 1.0 / rig.camera_rate_hz
    _say(progress, f"time offset: rate match {1e3 * (coarse.delta_s + previous.mean()):+.2f} ms "
                   f"+- {1e3 * coarse.sigma_s:.2f} ms", 0.3)
    tof.check_precision(coarse.sigma_s, coarse_max_sigma_s if fine else max_sigma_s, coarse, dt)
    notes = []
    fit = None
    if fine:
        probe = LikelihoodReplay(data, rig, sigma_px=_rig_sigma_px(rig), settle_s=settle_s,
                                 unit_index=unit_index)
        _, _, tr = probe.run(np.full(m, coarse.delta_s), adaptive=True)
        sigma_px = float(tr.health()["sigma_px"])
        _say(progress, f"time offset: pixel noise {sigma_px:.3f} px (estimated at the rate match's offset)", 0.3)
        obj = LikelihoodReplay(data, rig, sigma_px=sigma_px, settle_s=settle_s, unit_index=unit_index)
        obj.t_start_s = probe.t_start_s
        half = float(np.clip(2.0 * coarse.sigma_s, 1e-3, 8e-3))  # the track holds over +-8 ms of hand motion
        fit = tof.maximise_likelihood(obj, m, coarse.delta_s, half, per_camera=per_camera, progress=progress)
        delta, sigma = fit.delta_s, fit.sigma_s
        if abs(float(np.mean(delta)) - coarse.delta_s) > 3 * math.hypot(coarse.sigma_s, float(np.mean(sigma))):
            notes.append(f"the likelihood's optimum is {1e3 * (float(np.mean(delta)) - coarse.delta_s):+.2f} ms from "
                         "the rate match's (more than 3 sigma)")
    else:
        delta, sigma = np.full(m, coarse.delta_s), np.full(m, coarse.sigma_s)
    res = tof.TimeOffsetCalibration(previous + delta, np.asarray(sigma, float), previous, bool(per_camera and fine),
                                    coarse, fit, float(data.duration_s), tuple(notes))
    tof.check_precision(float(np.max(res.sigma_s)), max_sigma_s, coarse, dt)
    return res


def _rig_sigma_px(rig: Rig) -> float:
    """The rig's pixel-noise tuning as a standard deviation per frame (thesis 4.59)."""
    return float(rig.filter.pixel_noise_px_rtHz * np.sqrt(rig.camera_rate_hz))


__all__ = ["excited_window", "time_offset_rates", "LikelihoodReplay", "calibrate_time_offset", "GATE_PROB"]
