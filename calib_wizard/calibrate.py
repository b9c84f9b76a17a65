"""One calibration per kind from :class:`~calib_wizard.recording_io.SensorData`: arrays -> algorithm.

The single code path of the CLI (``oitrack calibrate``), the benchmark
(``bench/calibration.py``) and the wizard steps (:mod:`calib_wizard.steps`):
each function takes the data, the STARTING rig (its current calibration is
used only where the algorithm needs a prior or a calibrated input, see
below) and options, and returns the algorithm's result (``to_fields()``,
``quality()``) or raises :class:`CalibrationError` saying why.

What each kind uses (the rig's current values):

- ``camera``: still periods of camera ``index`` (averaged), labelled with the
  rig's ``K``/``dist`` as the first guess; Zhang/OpenCV.
- ``stereo``: still periods seen by camera 0 and camera ``index`` at the same
  time; the rig's intrinsics (held fixed).
- ``accel``: quasi-static samples of the RAW accelerometer averaged in 0.1 s
  blocks; the norm test of the quasi-static selection runs on the rig's
  calibration first, then again on the first fit (an uncalibrated bias of
  0.7 m/s^2 would otherwise reject whole orientations); Dorveaux.
- ``gyro``: static intervals (detected automatically) of the raw gyro with
  the rig's accelerometer calibration for ``G @ a``.
- ``marker_body``: optical marker-frame poses (tracker run with an identity
  marker-body transform) and the IMU calibrated by the rig; batch least
  squares on the whole recording, started from the static-pose rotation when
  the recording has three or more static orientations (else the hand-eye
  rotation). ``part="rotation"``: the static-pose rotation only.
- ``noise``: the whole recording must be at rest; Allan deviation of the
  calibrated IMU.
- ``gravity``: static intervals, the body orientation from optics with the
  rig's marker-body transform, the calibrated accelerometer means.
- ``time_offset``: the frames at the rig's current offsets (``SensorData`` is built through
  ``pipeline.inputs``), the calibrated IMU, the rig's filter: the residual offset from the
  optical rotation angles against the gyro (coarse), then the RIEKF's likelihood over it (fine,
  :mod:`calib_wizard.algorithms.time_offset`); the result is the rig's offsets plus the residual.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from fusion import so3
from rig.model import Rig, Target

KIND_NAMES = ("camera", "stereo", "accel", "gyro", "marker_body", "noise", "gravity", "time_offset")
DISTORTION_MODES = ("none", "radial", "full")


def _say(progress, msg: str, frac: float = 0.0) -> None:
    if progress is not None:
        progress(msg, frac)


def camera_flags(distortion: str):
    from calib_wizard.algorithms.camera import CameraFlags

    if distortion == "none":
        return CameraFlags(no_distortion=True)
    if distortion == "radial":
        return CameraFlags(fix_tangential=True)
    if distortion == "full":
        return CameraFlags()
    raise CalibrationError(f"distortion must be one of {', '.join(DISTORTION_MODES)}, got {distortion!r}")


def _check_camera(rig: Rig, index: int, min_index: int = 0) -> None:
    if not (min_index <= index < len(rig.cameras)):
        raise CalibrationError(f"camera index {index} out of range: the rig has cameras "
                               f"{min_index}..{len(rig.cameras) - 1}" if len(rig.cameras) > min_index
                               else f"the rig has {len(rig.cameras)} camera(s)")


def calibrate_camera(data: rio.SensorData, rig: Rig, target: Target, *, index: int = 0, distortion: str = "radial",
                     min_views: int = 15, views: list | None = None, progress=None):
    from calib_wizard.algorithms.camera import calibrate_intrinsics

    _check_camera(rig, index)
    cam = rig.cameras[index]
    if views is None:
        views = rio.still_views(data.observations, index, len(target.markers_T_m))
    _say(progress, f"camera {index}: {len(views)} still views; calibrating", 0.5)
    if not views:
        raise CalibrationError(f"no still view of the {len(target.markers_T_m)}-LED target in camera {index}: hold "
                               "the target still (0.5 s or more) in view")
    return calibrate_intrinsics(views, target, (cam.width, cam.height), cam.K, camera_flags(distortion),
                                dist0=cam.dist, camera_index=index, min_views=min_views)


def calibrate_stereo(data: rio.SensorData, rig: Rig, target: Target, *, index: int = 1, min_views: int = 10,
                     pairs: list | None = None, progress=None):
    from calib_wizard.algorithms.stereo import calibrate_stereo as cs

    _check_camera(rig, index, 1)
    if pairs is None:
        n = len(target.markers_T_m)
        pairs = rio.stereo_pairs(rio.still_views(data.observations, 0, n), rio.still_views(data.observations, index, n))
    _say(progress, f"stereo 0-{index}: {len(pairs)} view pairs; calibrating", 0.5)
    if not pairs:
        raise CalibrationError(f"no still view of the target seen by camera 0 and camera {index} at once")
    return cs([p[0] for p in pairs], [p[1] for p in pairs], target, rig.cameras[0], rig.cameras[index],
              camera_index=index, min_views=min_views)


def accel_blocks(data: rio.SensorData, rig: Rig, mask_prior: tuple[np.ndarray, np.ndarray] | None = None,
                 block_s: float = 0.1) -> np.ndarray:
    """Block means of the quasi-static raw accelerometer samples; the norm test uses ``mask_prior``
    ``(A, b)`` (default: the rig's calibration)."""
    from calib_wizard.algorithms.static_detect import block_means, quasi_static_mask

    imu = rig.imu
    A, b = (imu.accel_A, imu.accel_bias_m_s2) if mask_prior is None else mask_prior
    prior = data.accel_raw_m_s2 @ np.asarray(A).T + np.asarray(b)
    mask = quasi_static_mask(prior, imu.rate_hz, imu.noise, accel_lsb_m_s2=imu.accel_lsb_m_s2)
    return block_means(data.accel_raw_m_s2, mask, max(2, int(round(block_s * imu.rate_hz))))


def calibrate_accel(data: rio.SensorData, rig: Rig, *, block_s: float = 0.1, g_m_s2: float | None = None,
                    progress=None):
    from calib_wizard.algorithms.accel import calibrate_accelerometer

    if data.n_imu < rig.imu.rate_hz * 5:
        raise CalibrationError(f"too little IMU data: {data.n_imu / rig.imu.rate_hz:.1f} s; turn the unit slowly "
                               "through many orientations for a minute or more")
    g = float(np.linalg.norm(rig.gravity_C_m_s2)) if g_m_s2 is None else float(g_m_s2)
    y = accel_blocks(data, rig, None, block_s)
    _say(progress, f"accelerometer: {len(y)} quasi-static blocks; first fit", 0.3)
    try:
        first = calibrate_accelerometer(y, g_m_s2=g)
    except CalibrationError:
        # the rig's calibration may be too far off for the norm test: select on variance only
        first = calibrate_accelerometer(_variance_only_blocks(data, rig, block_s), g_m_s2=g)
    y2 = accel_blocks(data, rig, (first.A, first.bias_m_s2), block_s)
    _say(progress, f"accelerometer: {len(y2)} quasi-static blocks after the first fit; final fit", 0.7)
    return calibrate_accelerometer(y2, g_m_s2=g)


def _variance_only_blocks(data, rig, block_s):
    from calib_wizard.algorithms.static_detect import block_means, quasi_static_mask

    imu = rig.imu
    mask = quasi_static_mask(data.accel_raw_m_s2, imu.rate_hz, imu.noise, accel_lsb_m_s2=imu.accel_lsb_m_s2,
                             norm_tol_m_s2=1.5)
    return block_means(data.accel_raw_m_s2, mask, max(2, int(round(block_s * imu.rate_hz))))


def _need_intervals(intervals, what: str, n: int = 1) -> None:
    if len(intervals) < n:
        raise CalibrationError(f"{len(intervals)} static interval(s) found, need at least {n} for {what}: hold the "
                               "unit still (2 s or more) in each orientation")


def calibrate_gyro(data: rio.SensorData, rig: Rig, *, intervals: list | None = None,
                   estimate_g_sensitivity: bool = True, progress=None):
    from calib_wizard.algorithms.gyro import calibrate_gyro as cg

    iv = rio.static_intervals(rig, data) if intervals is None else intervals
    _need_intervals(iv, "the gyro bias")
    _say(progress, f"gyro: {len(iv)} static intervals", 0.5)
    imu = rig.imu
    a = np.array([imu.accel_A @ s.accel_mean_m_s2 + imu.accel_bias_m_s2 for s in iv])
    return cg(np.array([s.gyro_mean_rad_s for s in iv]), a, gyro_sem_rad_s=np.array([s.gyro_sem_rad_s for s in iv]),
              estimate_g_sensitivity=estimate_g_sensitivity, G_assumed=imu.gyro_g_sensitivity_rad_s_per_m_s2)


def static_rotation(rig: Rig, intervals: list, t_p: np.ndarray, q_p: np.ndarray, unit_index: int = 0):
    """Marker-body rotation (and gravity) from the static intervals that have optical poses."""
    from calib_wizard.algorithms.marker_body import rotation_from_static_poses

    imu = rig.imu
    q_MC, idx = rio.interval_orientations(t_p, q_p, intervals)
    if len(idx) < 3:
        raise CalibrationError(f"{len(idx)} static orientations with optical poses, need at least 3 (better 6+) "
                               "turned about two or more axes, the markers in view of both cameras")
    f = np.array([imu.accel_A @ intervals[i].accel_mean_m_s2 + imu.accel_bias_m_s2 for i in idx])
    sem = float(np.median([np.linalg.norm(intervals[i].accel_sem_m_s2) for i in idx]))
    return rotation_from_static_poses(q_MC, f, g_C_initial=rig.gravity_C_m_s2,
                                      q_MB_initial_wxyz=None, f_sem_m_s2=sem, unit_index=unit_index)


def calibrate_marker_body(data: rio.SensorData, rig: Rig, *, unit_index: int = 0, part: str = "full",
                          poses: tuple | None = None, intervals: list | None = None,
                          q_MB0_wxyz: np.ndarray | None = None, progress=None):
    from calib_wizard.algorithms.marker_body import marker_body_batch

    if not (0 <= unit_index < len(rig.sensor_units)):
        raise CalibrationError(f"sensor unit {unit_index} out of range: the rig has {len(rig.sensor_units)}")
    if part not in ("full", "rotation"):
        raise CalibrationError(f"part must be 'full' or 'rotation', got {part!r}")
    iv = rio.static_intervals(rig, data) if intervals is None else intervals
    if poses is None:
        _say(progress, "marker-body: optical poses of every exposure", 0.05)
        poses = rio.marker_poses(rig, data.observations, unit_index=unit_index, progress=progress,
                                 windows=[(s.t_start_s, s.t_end_s) for s in iv] if part == "rotation" else None)
    t_p, r_p, q_p = poses
    if len(t_p) < 20:
        raise CalibrationError(f"only {len(t_p)} optical poses of the Sensor Unit: keep all markers in view of both "
                               "cameras")
    rot = None
    if q_MB0_wxyz is not None and part == "full":  # the caller has a rotation (the wizard's static step)
        iv = []
    if len(iv) >= 3:
        try:
            rot = static_rotation(rig, iv, t_p, q_p, unit_index)
        except CalibrationError as e:
            if part == "rotation":
                raise
            _say(progress, f"marker-body: no rotation from the static intervals ({e.reason})", 0.5)
    if part == "rotation":
        if rot is None:
            _need_intervals(iv, "the marker-body rotation", 3)
        return rot
    w, f = rio.calibrated_imu(rig.imu, data.gyro_raw_rad_s, data.accel_raw_m_s2)
    _say(progress, f"marker-body: batch least squares on {len(t_p)} poses", 0.8)
    q0 = q_MB0_wxyz if rot is None else rot.q_MB_wxyz
    return marker_body_batch(t_p, r_p, q_p, data.t_imu_s, w, f, q_MB0_wxyz=q0, unit_index=unit_index)


def check_rest(data: rio.SensorData, rig: Rig, chunk_s: float = 60.0) -> None:
    """The whole recording at rest, else :class:`CalibrationError` naming when it moved:
    :func:`static_detect.check_static_step` on consecutive ``chunk_s`` pieces. Not on the whole at
    once: over tens of minutes the bias random walk itself moves the mean by many standard errors
    of the whole mean, which the step test would take for slow turning (its quarter means are
    meant for a step of seconds)."""
    from calib_wizard.algorithms.static_detect import check_static_step

    imu = rig.imu
    n = data.n_imu
    m = max(int(chunk_s * imu.rate_hz), 1)
    edges = list(range(0, n, m))
    if len(edges) > 1 and n - edges[-1] < m // 2:
        edges.pop()  # a short tail joins the last piece
    for k, s0 in enumerate(edges):
        s1 = edges[k + 1] if k + 1 < len(edges) else n
        check_static_step(data.gyro_raw_rad_s[s0:s1], data.accel_raw_m_s2[s0:s1], imu.rate_hz, imu.noise,
                          t_s=data.t_imu_s[s0:s1], min_duration_s=min(10.0, 0.9 * (s1 - s0) / imu.rate_hz),
                          gyro_lsb_rad_s=imu.gyro_lsb_rad_s, accel_lsb_m_s2=imu.accel_lsb_m_s2)


def calibrate_noise(data: rio.SensorData, rig: Rig, *, progress=None, **kw):
    from calib_wizard.algorithms.allan import allan_noise

    imu = rig.imu
    if data.n_imu < 2:
        raise CalibrationError("no IMU data in the recording")
    gaps = data.imu_gaps(imu.rate_hz)
    if gaps > 0.001 * data.n_imu:
        raise CalibrationError(f"{gaps} IMU samples missing ({100 * gaps / data.n_imu:.1f} %): the Allan deviation "
                               "needs an unbroken recording")
    _say(progress, "noise: checking that the recording is static", 0.1)
    check_rest(data, rig)
    w, a = rio.calibrated_imu(imu, data.gyro_raw_rad_s, data.accel_raw_m_s2)
    _say(progress, f"noise: Allan deviation of {data.n_imu} samples", 0.5)
    return allan_noise(w, a, imu.rate_hz, prior=imu.noise, **kw)


def calibrate_gravity(data: rio.SensorData, rig: Rig, *, unit_index: int = 0, intervals: list | None = None,
                      poses: tuple | None = None, progress=None):
    from calib_wizard.algorithms.gravity import estimate_gravity

    imu = rig.imu
    iv = rio.static_intervals(rig, data) if intervals is None else intervals
    _need_intervals(iv, "gravity", 2)
    if poses is None:
        _say(progress, f"gravity: optical poses in {len(iv)} static intervals", 0.3)
        poses = rio.marker_poses(rig, data.observations, windows=[(s.t_start_s, s.t_end_s) for s in iv], every=5,
                                 unit_index=unit_index)
    t_p, _, q_p = poses
    q_MC, idx = rio.interval_orientations(t_p, q_p, iv)
    if len(idx) < 2:
        raise CalibrationError(f"{len(idx)} static interval(s) with optical poses, need at least 2: keep the "
                               "markers in view of both cameras while holding still")
    q_MB = rig.sensor_units[unit_index].q_MB_wxyz
    q_BC = np.array([so3.quat_mul(q, so3.quat_conj(q_MB)) for q in q_MC])
    f = np.array([imu.accel_A @ iv[i].accel_mean_m_s2 + imu.accel_bias_m_s2 for i in idx])
    return estimate_gravity(q_BC, f, g_C_initial=rig.gravity_C_m_s2)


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
    from calib_wizard.algorithms import time_offset as tof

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
        from fusion.types import ImuSample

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
        from dataclasses import replace

        from fusion.types import ImuSample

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
        from fusion.params import FilterParams
        from fusion.tracker import Tracker, TrackerConfig
        from fusion.types import ImuSample

        params = FilterParams.from_rig(self.rig, sigma_px=self.sigma_px)
        tr = Tracker(self.rig, self.filter_name, params, TrackerConfig(adaptive_pixel_noise=adaptive, gate_prob=GATE_PROB),
                     self.unit_index)
        d = np.asarray(deltas, dtype=float).reshape(-1)
        nis, dof = 0.0, 0
        for inp in self.inputs(deltas):
            if isinstance(inp, ImuSample):
                tr.on_imu(inp)
                continue
            rep = tr.on_camera(inp)
            if rep is None or rep.n_used == 0 or not math.isfinite(rep.nis):
                continue
            if self.t_start_s is None:  # midway between frames: no stamp is near the boundary
                self.t_start_s = rep.t_s + float(d[inp.camera]) + self.settle_s + 0.5 / self.rig.camera_rate_hz
            if inp.t_s + float(d[inp.camera]) >= self.t_start_s:
                nis += rep.nis
                dof += rep.dof
        self.evaluations += 1
        return nis, dof, tr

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
    from calib_wizard.algorithms import time_offset as tof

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


CALIBRATORS: dict[str, Callable[..., Any]] = {
    "camera": calibrate_camera, "stereo": calibrate_stereo, "accel": calibrate_accel, "gyro": calibrate_gyro,
    "marker_body": calibrate_marker_body, "noise": calibrate_noise, "gravity": calibrate_gravity,
    "time_offset": calibrate_time_offset,
}
NEEDS_TARGET = ("camera", "stereo")


def run(kind: str, data: rio.SensorData, rig: Rig, *, target: Target | None = None, index: int | None = None,
        progress=None, **options):
    """The calibration of ``kind`` (one of :data:`KIND_NAMES`); ``index`` is the camera (camera,
    stereo) or sensor unit (marker_body, gravity)."""
    if kind not in CALIBRATORS:
        raise CalibrationError(f"unknown calibration kind {kind!r}; known: {', '.join(CALIBRATORS)}")
    fn = CALIBRATORS[kind]
    if kind in NEEDS_TARGET:
        if target is None:
            from rig.io import load_target
            target = load_target(None)
        return fn(data, rig, target, index=(0 if kind == "camera" else 1) if index is None else index,
                  progress=progress, **options)
    if kind in ("marker_body", "gravity") and index is not None:
        options["unit_index"] = index
    return fn(data, rig, progress=progress, **options)


def result_index(kind: str, result) -> int:
    """The rig-field target index of a result (camera / unit index; 0 for single-target kinds)."""
    from rig.fields import classify

    return classify(next(iter(result.to_fields())))[1]


def result_indices(kind: str, result) -> list[int]:
    """Every rig-field target index of a result (several for the time offsets of all cameras)."""
    from rig.fields import classify

    return sorted({classify(p)[1] for p in result.to_fields()})


def review_document(kind: str, result, rig_doc: dict) -> dict:
    """JSON-ready ``{kind, index, indices, fields, quality, current, diff}``: the result beside the values
    of the same fields in ``rig_doc`` (e.g. the store's active rig document), :func:`rig.fields.diff_fields`.
    ``indices``: every target the result sets (one, except for a time offset of all cameras)."""
    from rig.fields import diff_fields, extract_fields, to_json_value

    fields = to_json_value(result.to_fields(), "fields")
    indices = result_indices(kind, result)
    current = {}
    for i in indices:
        current.update({k: v for k, v in extract_fields(rig_doc, kind, i).items() if k in fields})
    return {"kind": kind, "index": indices[0], "indices": indices, "fields": fields, "quality": result.quality(),
            "current": current, "diff": diff_fields(current, fields)}


def fields_by_index(kind: str, fields: dict) -> dict[int, dict]:
    """``{index: {path: value}}`` of a result's fields (for storing one version per target)."""
    from rig.fields import classify

    out: dict[int, dict] = {}
    for path, value in fields.items():
        out.setdefault(classify(path)[1], {})[path] = value
    return out


def current_fields(rig: Rig, kind: str, index: int) -> dict:
    """The rig's current values of the fields of ``kind`` / ``index``."""
    from rig.fields import extract_fields
    from rig.io import rig_to_dict

    return extract_fields(rig_to_dict(rig), kind, index)


__all__ = ["KIND_NAMES", "CALIBRATORS", "run", "calibrate_camera", "calibrate_stereo", "calibrate_accel",
           "calibrate_gyro", "calibrate_marker_body", "calibrate_noise", "calibrate_gravity", "static_rotation",
           "accel_blocks", "camera_flags", "result_index", "current_fields", "review_document", "DISTORTION_MODES",
           "calibrate_time_offset", "time_offset_rates", "LikelihoodReplay", "result_indices", "fields_by_index"]
