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
- ``pivot`` / ``pivot_unit``: optical poses of the chosen body (by name, a tool or a Sensor
  Unit) from the frames with its marker model (:func:`recording_io.body_poses`: the optical
  pose code, no multi-body tracker), optionally in another body's frame (``relative_to``: a
  divot that moves with the patient); :func:`algorithms.pivot.pivot_calibration`. The kind
  follows from the body (``rig.fields.PIVOT_KINDS``).
- ``time_offset``: the frames at the rig's current offsets (``SensorData`` is built through
  ``pipeline.inputs``), the calibrated IMU, the rig's filter: the residual offset from the
  optical rotation angles against the gyro (coarse), then the RIEKF's likelihood over it (fine);
  the result is the rig's offsets plus the residual (:mod:`calib_wizard.time_offset`, the math in
  :mod:`calib_wizard.algorithms.time_offset`).

Lazy imports (deliberate, start time): the algorithms (OpenCV, scipy) and the tracker (numba) are
imported by the step that runs them.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.algorithms.accel import calibrate_accelerometer
from calib_wizard.algorithms.gravity import estimate_gravity
from calib_wizard.algorithms.gyro import calibrate_gyro as cg
from calib_wizard.algorithms.pivot import pivot_calibration
from calib_wizard.time_offset import calibrate_time_offset
from fusion import so3
from rig import fields as rf
from rig.fields import PIVOT_KINDS, classify, diff_fields, extract_fields, to_json_value
from rig.io import load_target, rig_to_dict
from rig.model import Rig, Target

KIND_NAMES = tuple(rf.KINDS)  # the calibration kinds are defined once, with their rig fields (rig.fields)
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


def pivot_body(rig: Rig, body: str | None = None, kind: str = "pivot", index: int | None = None):
    """The body a pivot calibration is for: by ``body`` name, else ``index`` into the tools
    (``pivot``) or the Sensor Units (``pivot_unit``); :class:`CalibrationError` naming the bodies."""
    if body is not None:
        try:
            return rig.body(body)
        except KeyError as e:
            raise CalibrationError(str(e.args[0])) from None
    coll = rig.tools if kind == "pivot" else rig.sensor_units
    i = 0 if index is None else int(index)
    if not 0 <= i < len(coll):
        what = "tools" if kind == "pivot" else "sensor units"
        raise CalibrationError(f"{what[:-1]} {i} out of range: the rig has {len(coll)} {what}"
                               + (f" (bodies: {', '.join(rig.body_names)})" if rig.body_names else ""))
    return next(b for b in rig.bodies if b.kind == ("tool" if kind == "pivot" else "sensor_unit") and b.index == i)


def calibrate_pivot(data: rio.SensorData, rig: Rig, *, body: str | None = None, index: int | None = None,
                    kind: str = "pivot", relative_to: str | None = None, method: str = "ransac", every: int = 2,
                    poses: tuple | None = None, progress=None, **kw):
    """Pivot calibration of ``body``'s tip (module docstring); ``every``: every n-th exposure (the
    optical pose of a frame with several bodies costs tens of ms; 25 poses/s are plenty).
    ``poses`` ``(p_F (N, 3), q (N, 4))`` skips the optical step (the wizard's own)."""
    b = pivot_body(rig, body, kind, index)
    if relative_to is not None and relative_to == b.name:
        raise CalibrationError(f"{b.name!r} cannot pivot relative to itself")
    if poses is None:
        _say(progress, f"pivot {b.name}: optical poses of every {max(1, int(every))}. exposure", 0.05)
        a = rio.body_poses(rig, data.observations, b.name, every=every, progress=progress)
        if relative_to is not None:
            try:
                rig.body(relative_to)
            except KeyError as e:
                raise CalibrationError(str(e.args[0])) from None
            ref = rio.body_poses(rig, data.observations, relative_to, every=every, progress=progress)
            _, p, q = rio.relative_poses(a, ref)
        else:
            p, q = a[1], a[2]
    else:
        p, q = poses
    _say(progress, f"pivot {b.name}: {len(p)} poses; {method}", 0.9)
    res = pivot_calibration(p, q, method=method, tip_field=b.tip_field, body=b.name, **kw)
    if relative_to is not None:
        res.extra["relative_to"] = relative_to
    res.extra["kind"] = PIVOT_KINDS[b.kind]
    return res


CALIBRATORS: dict[str, Callable[..., Any]] = {
    "camera": calibrate_camera, "stereo": calibrate_stereo, "accel": calibrate_accel, "gyro": calibrate_gyro,
    "marker_body": calibrate_marker_body, "noise": calibrate_noise, "gravity": calibrate_gravity,
    "pivot": calibrate_pivot, "pivot_unit": calibrate_pivot,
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
            target = load_target(None)
        return fn(data, rig, target, index=(0 if kind == "camera" else 1) if index is None else index,
                  progress=progress, **options)
    if kind in ("marker_body", "gravity") and index is not None:
        options["unit_index"] = index
    if kind in ("pivot", "pivot_unit"):
        return fn(data, rig, kind=kind, index=index, progress=progress, **options)
    return fn(data, rig, progress=progress, **options)


def result_index(kind: str, result) -> int:
    """The rig-field target index of a result (camera / unit index; 0 for single-target kinds)."""
    return classify(next(iter(result.to_fields())))[1]


def result_indices(kind: str, result) -> list[int]:
    """Every rig-field target index of a result (several for the time offsets of all cameras)."""
    return sorted({classify(p)[1] for p in result.to_fields()})


def review_document(kind: str, result, rig_doc: dict) -> dict:
    """JSON-ready ``{kind, index, indices, fields, quality, current, diff}``: the result beside the values
    of the same fields in ``rig_doc`` (e.g. the store's active rig document), :func:`rig.fields.diff_fields`.
    ``indices``: every target the result sets (one, except for a time offset of all cameras)."""
    fields = to_json_value(result.to_fields(), "fields")
    kind = classify(next(iter(fields)))[0]  # the fields say which kind (pivot: a tool's or a unit's tip)
    indices = sorted({classify(p)[1] for p in fields})  # several: the time offsets of all cameras
    current = {}
    for i in indices:
        current.update({k: v for k, v in extract_fields(rig_doc, kind, i).items() if k in fields})
    return {"kind": kind, "index": indices[0], "indices": indices, "fields": fields, "quality": result.quality(),
            "current": current, "diff": diff_fields(current, fields)}


def fields_by_index(kind: str, fields: dict) -> dict[int, dict]:
    """``{index: {path: value}}`` of a result's fields (for storing one version per target)."""
    out: dict[int, dict] = {}
    for path, value in fields.items():
        out.setdefault(classify(path)[1], {})[path] = value
    return out


def current_fields(rig: Rig, kind: str, index: int) -> dict:
    """The rig's current values of the fields of ``kind`` / ``index``."""
    return extract_fields(rig_to_dict(rig), kind, index)


__all__ = ["KIND_NAMES", "CALIBRATORS", "run", "calibrate_camera", "calibrate_stereo", "calibrate_accel",
           "calibrate_gyro", "calibrate_marker_body", "calibrate_noise", "calibrate_gravity", "static_rotation",
           "accel_blocks", "camera_flags", "result_index", "current_fields", "review_document", "DISTORTION_MODES",
           "calibrate_pivot", "pivot_body", "calibrate_time_offset", "result_indices", "fields_by_index"]
