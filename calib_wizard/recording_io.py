"""Recordings and live streams -> the arrays the calibration algorithms need (I/O at the edge).

The algorithms (:mod:`calib_wizard.algorithms`) are pure functions of arrays;
this module makes those arrays, the same way for a recording file (the CLI,
the benchmark) and for a live stream (the wizard steps feed a
:class:`SensorBuffer`):

- IMU: RAW physical values, ``gyro_lsb_rad_s * counts`` and
  ``accel_lsb_m_s2 * counts`` (thesis 3.10: the accelerometer and gyro
  calibrations are fitted to uncalibrated values). From wire frames this is
  exact; from calibrated :class:`fusion.types.ImuSample` (the pipeline's
  inputs, :mod:`pipeline.inputs`) the rig's calibration is un-applied
  (:func:`uncalibrate`, exact inverse of :func:`rig.imu.counts_to_physical`).
- Cameras: :class:`fusion.types.CameraObservation` per frame at its EXPOSURE time, the stamp
  minus the rig's ``cameras[i].time_offset_s`` (:func:`pipeline.inputs.camera_observation`,
  the pipeline's own conversion: a calibration sees the instants the filter sees); still periods of
  the target (:func:`still_views`), pairs of views seen by two cameras at once
  (:func:`stereo_pairs`).
- Optical poses of the MARKER frame (``r_C``, ``q_MC``) from the optical tracker
  run with an identity marker-body transform (:func:`marker_poses`), for the
  marker-body and gravity calibrations.

API: :class:`SensorData`, :class:`SensorBuffer`, :class:`LoadedRecording`,
:func:`load_recording`, :func:`sensor_data`, :func:`calibrated_imu`,
:func:`uncalibrate`, :func:`camera_stream`, :func:`still_views`,
:func:`stereo_pairs`, :func:`static_intervals`, :func:`marker_poses`,
:func:`interval_orientations`, :func:`body_to_marker`.

Lazy imports (deliberate, start time): the algorithms (OpenCV, scipy) and the tracker (numba) are
imported by the step that runs them.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from fusion import camera as cam_model
from fusion import so3
from fusion.types import CameraObservation, Estimate, ImuSample
from pipeline.inputs import camera_observation
from rig.io import load_rig, parse_rig
from rig.model import Imu, Rig
from sensor.decoder import decode_bytes
from sensor.frames import CameraFrame, ImuFrame
from sensor.recording import read_recording

Progress = Callable[[str, float], None]


@dataclass
class SensorData:
    """IMU (raw, see module docstring) and camera data of one recording or stream, in time order."""

    t_imu_s: np.ndarray  # (N,)
    gyro_raw_rad_s: np.ndarray  # (N, 3) lsb * counts
    accel_raw_m_s2: np.ndarray  # (N, 3) lsb * counts
    observations: list[CameraObservation] = field(default_factory=list)
    estimates: list[Estimate] = field(default_factory=list)

    @property
    def n_imu(self) -> int:
        return int(len(self.t_imu_s))

    @property
    def duration_s(self) -> float:
        r = self.t_range()
        return 0.0 if r is None else r[1] - r[0]

    def imu_gaps(self, rate_hz: float) -> int:
        """Missing IMU samples (time steps longer than 1.5 sample periods)."""
        if self.n_imu < 2:
            return 0
        dt = np.diff(self.t_imu_s) * rate_hz
        return int(np.sum(np.maximum(np.rint(dt[dt > 1.5]) - 1, 0)))

    def imu_slice(self, t0: float, t1: float) -> "SensorData":
        k = (self.t_imu_s >= t0) & (self.t_imu_s <= t1)
        return replace(self, t_imu_s=self.t_imu_s[k], gyro_raw_rad_s=self.gyro_raw_rad_s[k],
                       accel_raw_m_s2=self.accel_raw_m_s2[k],
                       observations=[o for o in self.observations if t0 <= o.t_s <= t1],
                       estimates=[e for e in self.estimates if t0 <= e.t_s <= t1])

    def shifted(self, dt_s: float) -> "SensorData":
        """The same data with every time moved by ``dt_s``."""
        return SensorData(self.t_imu_s + dt_s, self.gyro_raw_rad_s, self.accel_raw_m_s2,
                          [replace(o, t_s=o.t_s + dt_s) for o in self.observations],
                          [replace(e, t_s=e.t_s + dt_s) for e in self.estimates])

    def t_range(self) -> tuple[float, float] | None:
        ts = ([self.t_imu_s[0], self.t_imu_s[-1]] if self.n_imu else []) + \
             ([self.observations[0].t_s, self.observations[-1].t_s] if self.observations else [])
        return (float(min(ts)), float(max(ts))) if ts else None

    @staticmethod
    def concat(parts: Sequence["SensorData"], gap_s: float = 100.0) -> "SensorData":
        """Several recordings one after the other, for the view-based calibrations (camera, stereo).
        Each recording is moved in time to start ``gap_s`` after the previous one ended (recordings
        of one device share its clock and would overlap; views of different recordings must not be
        paired as one instant, and the gap ends every still period and static interval)."""
        out: list[SensorData] = []
        end = None
        for p in parts:
            r = p.t_range()
            if r is None:
                continue
            dt = 0.0 if end is None else max(0.0, end + gap_s - r[0])
            q = p.shifted(dt) if dt else p
            out.append(q)
            end = r[1] + dt
        if not out:
            return SensorData(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
        return SensorData(np.concatenate([p.t_imu_s for p in out]),
                          np.vstack([p.gyro_raw_rad_s for p in out]),
                          np.vstack([p.accel_raw_m_s2 for p in out]),
                          [o for p in out for o in p.observations], [e for p in out for e in p.estimates])


def uncalibrate(imu: Imu, omega_B_rad_s: np.ndarray, a_B_m_s2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw ``(gyro, accel)`` (lsb * counts) from values calibrated by ``imu`` (inverse of
    :func:`rig.imu.counts_to_physical`): ``a_raw = A^-1 (a - b_a)``, ``w_raw = w + b_w + G a``."""
    a = np.asarray(a_B_m_s2, dtype=float)
    w = np.asarray(omega_B_rad_s, dtype=float)
    a_raw = (a - imu.accel_bias_m_s2) @ np.linalg.inv(imu.accel_A).T
    w_raw = w + imu.gyro_bias_rad_s + a @ imu.gyro_g_sensitivity_rad_s_per_m_s2.T
    return w_raw, a_raw


def calibrated_imu(imu: Imu, gyro_raw_rad_s: np.ndarray, accel_raw_m_s2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(omega_B, a_B)`` from raw values through the rig calibration (thesis 3.10, 5.4.3)."""
    a = np.asarray(accel_raw_m_s2, dtype=float) @ imu.accel_A.T + imu.accel_bias_m_s2
    w = np.asarray(gyro_raw_rad_s, dtype=float) - imu.gyro_bias_rad_s - a @ imu.gyro_g_sensitivity_rad_s_per_m_s2.T
    return w, a


class _Rows:
    """A growable float64 table (``n`` rows of ``width``), capacity doubling: 8 bytes per value
    instead of a Python list of small arrays (about 300 bytes per IMU sample)."""

    def __init__(self, width: int, capacity: int = 1024):
        self._a = np.empty((capacity, width))
        self.n = 0

    def append(self, t: float, g, a) -> None:
        if self.n == len(self._a):
            grown = np.empty((2 * len(self._a), self._a.shape[1]))
            grown[:self.n] = self._a[:self.n]
            self._a = grown
        row = self._a[self.n]
        row[0] = t
        row[1:4] = g
        row[4:7] = a
        self.n += 1

    def view(self) -> np.ndarray:
        return self._a[:self.n]

    def drop_front(self, k: int) -> None:
        k = max(0, min(int(k), self.n))
        if k:
            self._a[:self.n - k] = self._a[k:self.n]
            self.n -= k


class SensorBuffer:
    """Accumulates a live stream into :class:`SensorData` (what the wizard steps feed).

    :meth:`add` takes wire frames (:class:`sensor.frames.ImuFrame` with counts,
    :class:`sensor.frames.CameraFrame`), pipeline inputs (:class:`ImuSample`,
    calibrated by ``rig``: un-applied; :class:`CameraObservation`) and tracker
    :class:`Estimate`; status/hello frames and ``None`` are ignored. Give one
    IMU form per stream, not both (each sample would count twice). IMU samples are
    held as rows ``[t, gyro(3), accel(3)]`` of one float table (56 bytes each): a
    session open for long holds a bounded, small amount per sample.
    """

    def __init__(self, rig: Rig):
        self.rig = rig
        self.clear()

    def clear(self) -> None:
        self._imu = _Rows(7)
        self.observations: list[CameraObservation] = []
        self.estimates: list[Estimate] = []
        self._cache: SensorData | None = None

    def add(self, item: Any) -> str | None:
        """Add one item; returns what it was (``"imu"``, ``"camera"``, ``"estimate"``) or None."""
        imu = self.rig.imu
        if isinstance(item, ImuFrame):
            g, a = item.gyro, item.accel
            lg, la = imu.gyro_lsb_rad_s, imu.accel_lsb_m_s2
            self._imu.append(float(item.t_s), (g[0] * lg, g[1] * lg, g[2] * lg), (a[0] * la, a[1] * la, a[2] * la))
            kind = "imu"
        elif isinstance(item, ImuSample):
            w, a = uncalibrate(imu, item.omega_B_rad_s, item.a_B_m_s2)
            self._imu.append(float(item.t_s), w, a)
            kind = "imu"
        elif isinstance(item, CameraFrame):
            self.observations.append(camera_observation(item, self.rig))
            kind = "camera"
        elif isinstance(item, CameraObservation):
            self.observations.append(item)
            kind = "camera"
        elif isinstance(item, Estimate):
            self.estimates.append(item)
            kind = "estimate"
        else:
            return None
        self._cache = None
        return kind

    @property
    def n_imu(self) -> int:
        return self._imu.n

    def keep_from(self, k: int) -> None:
        """Forget the IMU samples before index ``k`` and everything else older than sample ``k``."""
        rows = self._imu.view()
        k = max(0, min(int(k), len(rows)))
        t0 = float(rows[k, 0]) if k < len(rows) else float("inf")
        self._imu.drop_front(k)
        self.observations = [o for o in self.observations if o.t_s >= t0]
        self.estimates = [e for e in self.estimates if e.t_s >= t0]
        self._cache = None

    def data(self) -> SensorData:
        if self._cache is None:
            rows = self._imu.view()
            self._cache = SensorData(rows[:, 0].copy(), rows[:, 1:4].copy(), rows[:, 4:7].copy(),
                                     list(self.observations), list(self.estimates))
        return self._cache


def sensor_data(frames: Iterable, rig: Rig) -> SensorData:
    """Decoded wire frames -> :class:`SensorData` (raw IMU from counts, camera observations)."""
    frames = list(frames)
    imf = [f for f in frames if isinstance(f, ImuFrame)]
    n = len(imf)
    t = np.array([f.t_s for f in imf], dtype=float).reshape(n)
    g = np.array([f.gyro for f in imf], dtype=float).reshape(n, 3) * rig.imu.gyro_lsb_rad_s
    a = np.array([f.accel for f in imf], dtype=float).reshape(n, 3) * rig.imu.accel_lsb_m_s2
    obs = [camera_observation(f, rig) for f in frames if isinstance(f, CameraFrame)]
    return SensorData(t, g, a, obs)


@dataclass
class LoadedRecording:
    path: Path
    data: SensorData
    rig: Rig
    rig_source: str  # "--rig FILE", "the recording's sidecar" or "the built-in thesis rig"
    sidecar: dict | None
    stats: Any  # sensor.decoder.DecoderStats


def load_recording(path: str | Path, rig: Rig | None = None) -> LoadedRecording:
    """Read and decode a recording; the rig is ``rig`` if given, else the sidecar's, else the
    built-in thesis rig. Raises ValueError for a file that holds no frames."""
    p = Path(path)
    data, sidecar = read_recording(p)
    if rig is not None:
        source = "the given rig"
    elif sidecar and isinstance(sidecar.get("rig"), dict):
        rig, source = parse_rig(sidecar["rig"]), "the recording's sidecar"
    else:
        rig, source = load_rig(None), "the built-in thesis rig"
    frames, stats = decode_bytes(data)
    sd = sensor_data(frames, rig)
    if sd.n_imu == 0 and not sd.observations:
        raise ValueError(f"{p}: no IMU or camera frames in the recording ({len(data)} bytes)")
    return LoadedRecording(p, sd, rig, source, sidecar, stats)


# ----------------------------------------------------------------------------------------------
# cameras


def camera_stream(observations: Sequence[CameraObservation], camera: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """``(t_s, [blobs (n, 2)])`` of one camera's frames."""
    obs = [o for o in observations if o.camera == camera]
    return np.array([o.t_s for o in obs], dtype=float), [np.asarray(o.uv_px, dtype=float).reshape(-1, 2) for o in obs]


def still_views(observations: Sequence[CameraObservation], camera: int, n_markers: int, **kw) -> list:
    """Still periods of the target in one camera, averaged (:func:`camera.average_still_views`)."""
    from calib_wizard.algorithms.camera import average_still_views

    t, blobs = camera_stream(observations, camera)
    return average_still_views(t, blobs, n_markers=n_markers, **kw)


def stereo_pairs(views_ref: Sequence, views_i: Sequence, min_overlap_s: float = 0.3) -> list[tuple]:
    """Pairs of still views (one per camera) that overlap in time by ``min_overlap_s``: the same pose."""
    out = []
    for v0 in views_ref:
        for v1 in views_i:
            if min(v0.t_end_s, v1.t_end_s) - max(v0.t_start_s, v1.t_start_s) > min_overlap_s:
                out.append((v0, v1))
    return out


# ----------------------------------------------------------------------------------------------
# IMU


def static_intervals(rig: Rig, data: SensorData, **kw) -> list:
    """Static intervals of the raw IMU (:func:`static_detect.detect_static_intervals`, rig noise)."""
    from calib_wizard.algorithms.static_detect import detect_static_intervals

    imu = rig.imu
    if data.n_imu == 0:
        return []
    return detect_static_intervals(data.gyro_raw_rad_s, data.accel_raw_m_s2, imu.rate_hz, imu.noise,
                                   t_s=data.t_imu_s, gyro_lsb_rad_s=imu.gyro_lsb_rad_s,
                                   accel_lsb_m_s2=imu.accel_lsb_m_s2, **kw)


# ----------------------------------------------------------------------------------------------
# optical poses


def marker_rig(rig: Rig, unit_index: int = 0) -> Rig:
    """``rig`` with an identity marker-body transform for unit ``unit_index``: the optical tracker's
    'body' pose is then the marker frame ``(r_C, q_MC)``."""
    units = list(rig.sensor_units)
    units[unit_index] = replace(units[unit_index], q_MB_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), d_B_m=np.zeros(3))
    return replace(rig, sensor_units=tuple(units))


def marker_poses(rig: Rig, observations: Sequence[CameraObservation], *, windows: Sequence[tuple] | None = None,
                 every: int = 1, unit_index: int = 0, progress: Progress | None = None, tol_s: float = 0.002
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marker-frame poses ``(t_s (K,), r_C (K, 3), q_MC (K, 4))`` from the optical tracker, one per
    exposure (every ``every``-th, only inside ``windows`` ``[(t0, t1)]`` when given; frames within ``tol_s``
    are one exposure); exposures without a pose are left out. Independent of the rig's marker-body
    transform."""
    from fusion.optical import OpticalTracker, group_exposures

    tracker = OpticalTracker(marker_rig(rig, unit_index), unit_index, use_prior=False)
    groups = group_exposures(list(observations), tol_s)
    if windows is not None:
        w = np.asarray(windows, dtype=float).reshape(-1, 2)
        groups = [gr for gr in groups if np.any((w[:, 0] <= gr[0].t_s) & (gr[0].t_s <= w[:, 1]))]
    groups = groups[::max(1, int(every))]
    t, r, q = [], [], []
    n = len(groups)
    for k, gr in enumerate(groups):
        if progress is not None and k % 500 == 0 and n > 1000:
            progress(f"optical poses {k}/{n}", k / n)
        p = tracker.process(gr)
        if p.ok:
            t.append(p.t_s)
            r.append(p.p_C)
            q.append(p.q_BC)
    m = len(t)
    return np.array(t, dtype=float), np.array(r, dtype=float).reshape(m, 3), np.array(q, dtype=float).reshape(m, 4)


class MarkerPoseTracker:
    """Marker-frame poses exposure by exposure, five to ten times cheaper than the optical tracker
    alone on a continuous stream: each exposure is labelled by projecting the previous exposure's
    pose (at most ``max_age_s`` old; a hand moves the markers a few pixels in a camera period, the
    gate is ``gate_px``) and refined by Gauss-Newton on the reprojection error
    (:func:`fusion.optical.refine_pose`, the optical tracker's own refinement); the full optical
    tracker (stereo, model correspondence) only when that fails (start, occlusion, residual above
    ``max_rms_px``). Every pose is still fitted to its own exposure alone. Pure (no I/O)."""

    def __init__(self, rig: Rig, unit_index: int = 0, *, gate_px: float = 6.0, max_rms_px: float = 2.0,
                 max_age_s: float = 0.1):
        from fusion.optical import OpticalTracker

        mrig = marker_rig(rig, unit_index)
        self.tracker = OpticalTracker(mrig, unit_index, use_prior=False)
        self.markers = mrig.sensor_units[unit_index].markers_B_m
        self.cams = mrig.cameras
        self.gate_px, self.max_rms_px, self.max_age_s = gate_px, max_rms_px, max_age_s
        self.prev = None  # (t_s, r_C, R_MC)

    def process(self, exposure: Sequence[CameraObservation]) -> tuple[float, np.ndarray, np.ndarray] | None:
        """``(t_s, r_C, R_MC)`` of one exposure (its frames), or ``None``."""
        from fusion import association
        from fusion.optical import refine_pose

        t_s = float(np.median([o.t_s for o in exposure]))
        fit = None
        prev = self.prev
        if prev is not None and 0.0 < t_s - prev[0] <= self.max_age_s:
            uv_l, mk_l = [], []
            X = self.markers @ prev[2].T + prev[1]
            for i, cam in enumerate(self.cams):
                u = next((np.asarray(o.uv_px, float).reshape(-1, 2) for o in exposure if o.camera == i),
                         np.zeros((0, 2)))
                z = cam_model.to_camera(cam, X)[:, 2]
                if len(u) == 0 or not np.all(z > 0):
                    uv_l.append(np.zeros((0, 2)))
                    mk_l.append(np.zeros(0, int))
                    continue
                a = association.associate_px(u, cam_model.project(cam, X), gate_px=self.gate_px)
                uv_l.append(u[a.blob_idx])
                mk_l.append(a.marker_idx)
            if sum(len(m) for m in mk_l) >= 4 and len(set(np.concatenate(mk_l).tolist())) >= 3:
                f = refine_pose(self.cams, uv_l, mk_l, self.markers, prev[1], prev[2], steps=2)
                if f.rms_px <= self.max_rms_px:
                    fit = (f.p_C, f.R_BC)
        if fit is None:
            p = self.tracker.process(exposure)
            if p.ok:
                fit = (p.p_C, so3.quat_to_rot(p.q_BC))
        if fit is None:
            self.prev = None
            return None
        self.prev = (t_s, fit[0], fit[1])
        return self.prev


def tracked_marker_poses(rig: Rig, observations: Sequence[CameraObservation], *, unit_index: int = 0,
                         tol_s: float = 0.002, progress: Progress | None = None, **kw
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Like :func:`marker_poses` (same output), by :class:`MarkerPoseTracker`."""
    from fusion.optical import group_exposures

    mt = MarkerPoseTracker(rig, unit_index, **kw)
    groups = group_exposures(list(observations), tol_s)
    t, r, q = [], [], []
    n = len(groups)
    for k, gr in enumerate(groups):
        if progress is not None and k % 1000 == 0 and n > 2000:
            progress(f"optical poses {k}/{n}", k / n)
        res = mt.process(gr)
        if res is not None:
            t.append(res[0])
            r.append(res[1])
            q.append(so3.rot_to_quat(res[2]))
    m = len(t)
    return np.array(t, dtype=float), np.array(r, dtype=float).reshape(m, 3), np.array(q, dtype=float).reshape(m, 4)


def body_rig(rig: Rig, name: str) -> Rig:
    """``rig`` whose only Sensor Unit is body ``name`` (a tool or a Sensor Unit) with an identity
    marker-body transform, without the other bodies: the optical tracker's "body pose" is then the
    pose of that body's own frame ``X`` (``T`` of a tool, ``B`` of a Sensor Unit). KeyError for an
    unknown name. The other bodies' blobs stay in the frames: the tracker takes them for spurious."""
    return rig.single_body(name)


def body_poses(rig: Rig, observations: Sequence[CameraObservation], name: str, *, every: int = 1,
               windows: Sequence[tuple] | None = None, progress: Progress | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Poses of body ``name`` from the optical tracker with its marker model, one per exposure (every
    ``every``-th, inside ``windows`` when given): ``(t_s (K,), p_C (K, 3), q_XC (K, 4), P_pose (K, 6, 6))``."""
    from fusion.optical import OpticalTracker, group_exposures

    tracker = OpticalTracker(body_rig(rig, name), 0, use_prior=False)
    groups = group_exposures(list(observations))
    if windows is not None:
        w = np.asarray(windows, dtype=float).reshape(-1, 2)
        groups = [gr for gr in groups if np.any((w[:, 0] <= gr[0].t_s) & (gr[0].t_s <= w[:, 1]))]
    groups = groups[::max(1, int(every))]
    t, r, q, P = [], [], [], []
    n = len(groups)
    for k, gr in enumerate(groups):
        if progress is not None and k % 200 == 0 and n > 400:
            progress(f"optical poses of {name} {k}/{n}", k / n)
        o = tracker.process(gr)
        if o.ok:
            t.append(o.t_s)
            r.append(o.p_C)
            q.append(o.q_BC)
            P.append(o.P_pose)
    m = len(t)
    return (np.array(t, dtype=float), np.array(r, dtype=float).reshape(m, 3), np.array(q, dtype=float).reshape(m, 4),
            np.array(P, dtype=float).reshape(m, 6, 6))


def relative_poses(a: tuple, b: tuple, tol_s: float = 1e-4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses of body a in body b's frame at the exposures both have: ``(t_s, p_B, q_AB)`` from two
    :func:`body_poses` results (``p_B = R_b^T (p_a - p_b)``, ``q_AB = q_b^-1 q_a``)."""
    ta, pa, qa = a[0], a[1], a[2]
    tb, pb, qb = b[0], b[1], b[2]
    j = np.searchsorted(tb, ta)
    j = np.clip(j, 0, max(len(tb) - 1, 0))
    ok = (len(tb) > 0) & (np.abs(tb[j] - ta) <= tol_s) if len(tb) else np.zeros(len(ta), bool)
    ia, ib = np.nonzero(ok)[0], j[ok]
    Rb = so3.quat_to_rot_batch(qb[ib]) if len(ib) else np.zeros((0, 3, 3))
    p = np.einsum("nji,nj->ni", Rb, pa[ia] - pb[ib])
    q = np.array([so3.quat_mul(so3.quat_conj(qb[k]), qa[i]) for i, k in zip(ia, ib)]).reshape(-1, 4)
    return ta[ia], p, q


def body_to_marker(rig: Rig, p_C: np.ndarray, q_BC: np.ndarray, unit_index: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Marker-frame pose from a body pose computed with the rig's marker-body transform
    (``R_MC = R_BC R_MB``, ``r_C = p_C + R_BC d_B``; the inverse of :func:`fusion.optical.marker_to_body`)."""
    u = rig.sensor_units[unit_index]
    R = so3.quat_to_rot_batch(np.asarray(q_BC, dtype=float).reshape(-1, 4))
    r = np.asarray(p_C, dtype=float).reshape(-1, 3) + R @ u.d_B_m
    q = np.array([so3.quat_mul(qb, u.q_MB_wxyz) for qb in np.asarray(q_BC, dtype=float).reshape(-1, 4)])
    return r, q.reshape(-1, 4)


def mean_quaternion(q: np.ndarray) -> np.ndarray:
    """Chordal mean of unit quaternions (sign-insensitive): the principal eigenvector of ``sum q q^T``."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    m = np.linalg.eigh(q.T @ q)[1][:, -1]
    return m if m[0] >= 0 else -m


def interval_orientations(t_pose: np.ndarray, q_pose: np.ndarray, intervals: Sequence, min_poses: int = 3
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Per static interval the mean optical orientation: ``(q (M, 4), index of the interval (M,))``,
    intervals with fewer than ``min_poses`` poses left out."""
    qs, idx = [], []
    for i, s in enumerate(intervals):
        k = (t_pose >= s.t_start_s) & (t_pose <= s.t_end_s)
        if k.sum() >= min_poses:
            qs.append(mean_quaternion(q_pose[k]))
            idx.append(i)
    return np.array(qs, dtype=float).reshape(-1, 4), np.array(idx, dtype=int)


__all__ = ["SensorData", "SensorBuffer", "LoadedRecording", "load_recording", "sensor_data", "calibrated_imu",
           "uncalibrate", "camera_stream", "still_views", "stereo_pairs", "static_intervals", "marker_rig",
           "marker_poses", "tracked_marker_poses", "MarkerPoseTracker", "body_to_marker", "body_rig", "body_poses",
           "relative_poses", "mean_quaternion", "interval_orientations"]
