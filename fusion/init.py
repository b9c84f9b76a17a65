"""Initialisation of the navigation state from nothing (observability, thesis 4.3.1).

The thesis shows observability constructively (4.3.1): the pose is a
function of one output (triangulation + absolute orientation, eq. 4.14),
the velocity of its derivative (4.15), the biases of the inputs and higher
derivatives. This module does exactly the first two steps, and leaves the
biases to the filter, at zero with a prior variance:

- pose ``(p_C, q_BC)`` of the body from the last exposure
  (:class:`fusion.optical.OpticalTracker`: stereo matching, triangulation,
  model correspondence, absolute orientation, reprojection refinement), or,
  when no two cameras see three common markers, from one camera that sees
  at least four (:func:`monocular_pose`: ``cv2.solvePnP`` over all
  labellings, checked by the residual margin between the best labelling and
  the next);
- velocity ``v_C`` from two successive optical poses and the IMU between them
  (:func:`velocity_from_imu`: eq. 4.15 with the motion in between integrated
  instead of assumed uniform; better than the thesis's finite difference, which
  with 12.5 Hz cameras and a 7 Hz oscillation is off by the velocity's whole
  amplitude), with its covariance and its correlation with the last pose; a
  least-squares line through the poses when no IMU covers the span; zero with
  a small variance when the IMU is static; when moving and only one pose is
  there, no initialisation (``waiting``: a velocity ``v_sigma0_m_s`` unknown
  makes the position uncertainty grow by ~0.9 m/s, 70 mm before a 12.5 Hz
  camera's next frame);
- the pixel noise behind the pose covariances from the fits themselves (their
  residuals, :func:`fit_residuals`, through the caller's ``sigma_for_fits``: the
  tracker's running estimate seeded with them), not the rig's tuning (10.6 px at
  50 Hz for the thesis rig: a covariance 600 times too large);
- biases zero, standard deviations ``max(floor, walk density * sqrt(horizon))``
  from the rig's random-walk densities (the rig file gives no turn-on bias
  figure; the floors -- 0.1 m/s^2, 0.01 rad/s -- are conservative for a
  calibrated MEMS IMU and cover the in-run biases of the sample recording);
- a gravity plausibility check when the IMU is roughly static: the measured
  specific force ``a_m = R_BC^T (dv/dt - g_C) + b_a`` must point along
  ``-R_BC^T g_C``; the angle is reported, and a large one (wrong rig, wrong
  marker-body transform, a mirrored labelling) fails the initialisation. When
  moving the angle is reported but not used.

``P0`` is 15x15 in the order ``[dp, dv, dtheta, dba, dbw]`` (``fusion.types``),
the attitude error a left (``C``-frame) perturbation, as the optical pose
covariance already is.

Pure numpy/OpenCV (imported by :func:`monocular_pose` only: start time), no I/O.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fusion import camera as cam_model
from fusion import so3
from fusion.optical import OpticalPose, OpticalTracker, refine_pose
from fusion.types import IDX_BA, IDX_BW, IDX_P, IDX_TH, IDX_V, N_ERR, CameraObservation, ImuSample, NavState
from rig.model import Camera, Rig


@dataclass(frozen=True)
class InitResult:
    """Outcome of an initialisation attempt (``state``/``P0`` are None unless ``ok``)."""

    ok: bool
    reason: str
    t_s: float
    residual_px: float = float("nan")
    n_markers: int = 0
    state: NavState | None = None
    P0: np.ndarray | None = None  # (15, 15) [dp, dv, dtheta, dba, dbw]
    source: str = ""  # "stereo" | "monocular"
    static: bool | None = None  # None: no IMU data given
    gravity_angle_deg: float = float("nan")
    pose: OpticalPose | None = None
    extra: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# monocular fallback


def monocular_pose(cam: Camera, uv_px: np.ndarray, markers_B: np.ndarray, *, t_s: float = float("nan"),
                   cam_index: int = 0, sigma_px: float = 0.5, max_residual_px: float = 2.0,
                   ambiguity_ratio: float = 3.0, max_blobs: int = 6) -> OpticalPose:
    """Body pose from one camera that sees at least 4 markers, unlabelled (``cv2.solvePnP``).

    Every injective labelling of ``min(k, n)`` blobs by the ``n`` markers is
    solved by SQPnP, refined by Gauss-Newton on the reprojection error, and
    scored by its RMS; points behind the camera disqualify. The best is
    accepted only when its RMS is at most ``max_residual_px`` and the next
    best labelling is at least ``ambiguity_ratio`` times worse and above
    ``max_residual_px`` (near-planar models have near-valid wrong labellings;
    the thesis tool's markers are coplanar within 2 mm). The covariance is
    ``(J^T J)^-1 sigma^2`` of the one-camera reprojection (depth is weak).
    """
    import cv2  # lazy: start time (a stereo start never needs OpenCV)

    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    k, n = len(uv), len(markers_B)
    if k < 4 or n < 4:
        return OpticalPose(False, f"monocular pose needs >= 4 blobs and markers (camera {cam_index}: {k} blobs)", t_s)
    if k > max_blobs:
        return OpticalPose(False, f"too many blobs for a monocular labelling search ({k} > {max_blobs})", t_s)
    R_C_Ci = np.linalg.inv(cam.R_Ci_C)
    use = min(k, n)
    scored = []
    for blobs in itertools.combinations(range(k), use):
        b = np.array(blobs)
        for marks in itertools.permutations(range(n), use):
            j = np.array(marks)
            ok, rvec, tvec = cv2.solvePnP(markers_B[j].astype(np.float64), uv[b].astype(np.float64), cam.K,
                                          cam.dist, flags=cv2.SOLVEPNP_SQPNP)
            if not ok:
                continue
            R_B_Ci = cv2.Rodrigues(rvec)[0]
            # x_Ci = R_B_Ci m_B + t  ->  x_C = R_C_Ci (x_Ci - t_Ci_C)
            R_BC = R_C_Ci @ R_B_Ci
            p_C = R_C_Ci @ (tvec.reshape(3) - cam.t_Ci_C_m)
            fit = refine_pose([cam], [uv[b]], [j], markers_B, p_C, R_BC, steps=2)
            z = cam_model.to_camera(cam, markers_B[j] @ fit.R_BC.T + fit.p_C)[:, 2]
            if np.any(z <= 0.0) or not np.isfinite(fit.rms_px):
                continue
            scored.append((fit.rms_px, b, j, fit))
    if not scored:
        return OpticalPose(False, f"solvePnP found no pose in front of camera {cam_index}", t_s)
    scored.sort(key=lambda s: s[0])
    rms, b, j, fit = scored[0]
    second = scored[1][0] if len(scored) > 1 else float("inf")
    common = dict(residual_px=rms, n_markers=len(j), n_blobs=len(j),
                  extra={"camera": cam_index, "second_residual_px": second, "labellings": len(scored)})
    labels = tuple((b, j) if i == cam_index else (np.zeros(0, int), np.zeros(0, int))
                   for i in range(cam_index + 1))
    if rms > max_residual_px:
        return OpticalPose(False, f"monocular residual {rms:.2f} px > {max_residual_px} px", t_s, **common)
    if second < max(ambiguity_ratio * rms, max_residual_px):
        return OpticalPose(False, f"ambiguous monocular labelling (residuals {rms:.2f} and {second:.2f} px)",
                           t_s, **common)
    P = np.linalg.inv(fit.H) * sigma_px ** 2
    return OpticalPose(True, "", t_s, fit.p_C, so3.rot_to_quat(fit.R_BC), 0.5 * (P + P.T), labels=labels, **common)


# ----------------------------------------------------------------------------------------------
# static detection and gravity check


def static_imu(imu: Sequence[ImuSample], g_norm_m_s2: float, *, gyro_max_rad_s: float = 0.05,
               accel_dev_max_m_s2: float = 0.3) -> tuple[bool, np.ndarray | None]:
    """``(static, mean specific force)``: the tool is taken as static when every sample's
    angular rate is below ``gyro_max_rad_s`` and its specific-force norm within
    ``accel_dev_max_m_s2`` of ``|g|``."""
    if not imu:
        return False, None
    w = np.array([s.omega_B_rad_s for s in imu], dtype=float).reshape(-1, 3)
    a = np.array([s.a_B_m_s2 for s in imu], dtype=float).reshape(-1, 3)
    static = bool(np.all(np.linalg.norm(w, axis=1) < gyro_max_rad_s)
                  and np.all(np.abs(np.linalg.norm(a, axis=1) - g_norm_m_s2) < accel_dev_max_m_s2))
    return static, a.mean(axis=0)


def gravity_angle_deg(q_BC: np.ndarray, a_B_m_s2: np.ndarray, g_C_m_s2: np.ndarray) -> float:
    """Angle (deg) between the measured specific force and ``-R_BC^T g_C`` (static expectation)."""
    expected = -so3.quat_to_rot(q_BC).T @ np.asarray(g_C_m_s2, dtype=float)
    a = np.asarray(a_B_m_s2, dtype=float)
    c = float(a @ expected / (np.linalg.norm(a) * np.linalg.norm(expected)))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


# ----------------------------------------------------------------------------------------------
# velocity and pixel noise from the initialisation's own data


def fit_residuals(poses: Sequence[OpticalPose]) -> tuple[float, int]:
    """``(rss_px2, dof)`` of pose fits: the residual sum of squares (``residual_px`` is the RMS 2D
    residual over ``n`` labelled blobs) and its ``2n - 6`` degrees of freedom per fit of >= 4 blobs,
    the redundancy estimate of the pixel noise (:mod:`fusion.pixel_noise`)."""
    fits = [p for p in poses if p.n_blobs >= 4 and np.isfinite(p.residual_px)]
    return (float(sum(p.residual_px ** 2 * p.n_blobs for p in fits)), int(sum(2 * p.n_blobs - 6 for p in fits)))


def velocity_from_imu(p0_C: np.ndarray, t0_s: float, p1_C: np.ndarray, R1_BC: np.ndarray, t1_s: float,
                      imu: Sequence[ImuSample], g_C: np.ndarray, a_b_B: np.ndarray | None = None,
                      w_b_B: np.ndarray | None = None) -> np.ndarray | None:
    """Velocity at ``t1`` from the positions at ``t0`` and ``t1`` and the IMU between (eq. 4.15
    with the model 2.17-2.19 integrated, not a uniform motion)::

        p1 = p0 + v0 T + int_t0^t1 (t1 - s) f(s) ds,   v1 = v0 + int_t0^t1 f(s) ds
        =>  v1 = (p1 - p0 + int_t0^t1 (s - t0) f(s) ds) / T,    f = R_BC(s) (a_m - a_b) + g_C

    The attitude along the span is ``R1_BC`` integrated backwards with the gyro (``R(s - ds) =
    R(s) Exp(-(w_m - w_b) ds)``); inputs linearly interpolated between the samples, the integral by
    the trapezoidal rule. ``None`` when the samples do not cover ``[t0, t1]`` (to within one sample
    interval at either end, where the nearest sample is held)."""
    T = t1_s - t0_s
    if not T > 0.0 or len(imu) < 2:
        return None
    ts = np.array([s.t_s for s in imu], dtype=float)
    order = np.argsort(ts, kind="stable")
    ts = ts[order]
    w = np.array([imu[i].omega_B_rad_s for i in order], dtype=float).reshape(-1, 3)
    a = np.array([imu[i].a_B_m_s2 for i in order], dtype=float).reshape(-1, 3)
    if a_b_B is not None:
        a = a - np.asarray(a_b_B, dtype=float)
    if w_b_B is not None:
        w = w - np.asarray(w_b_B, dtype=float)
    dt_max = float(np.max(np.diff(ts))) if len(ts) > 1 else 0.0
    if ts[0] > t0_s + dt_max + 1e-9 or ts[-1] < t1_s - dt_max - 1e-9:  # held at most one interval
        return None
    inner = ts[(ts > t0_s) & (ts < t1_s)]
    grid = np.concatenate(([t0_s], inner, [t1_s]))
    wg = np.stack([np.interp(grid, ts, w[:, k]) for k in range(3)], axis=1)
    ag = np.stack([np.interp(grid, ts, a[:, k]) for k in range(3)], axis=1)
    R = np.empty((len(grid), 3, 3))
    R[-1] = R1_BC
    for k in range(len(grid) - 2, -1, -1):
        ds = grid[k + 1] - grid[k]
        R[k] = R[k + 1] @ so3.exp(-0.5 * (wg[k] + wg[k + 1]) * ds)
    f = np.einsum("kij,kj->ki", R, ag) + np.asarray(g_C, dtype=float)
    h = (grid - t0_s)[:, None] * f
    integral = np.sum(0.5 * (h[1:] + h[:-1]) * np.diff(grid)[:, None], axis=0)
    return (np.asarray(p1_C, dtype=float) - np.asarray(p0_C, dtype=float) + integral) / T


# ----------------------------------------------------------------------------------------------
# initialisation


def _is_exposure(x) -> bool:
    return len(x) == 0 or isinstance(x[0], CameraObservation)


def initialise(rig: Rig, exposures: Sequence, imu: Sequence[ImuSample] | None = None, *,
               tracker: OpticalTracker | None = None, monocular: bool = True, max_gravity_angle_deg: float = 10.0,
               v_sigma0_m_s: float = 0.5, v_sigma_static_m_s: float = 0.02, accel_scale_m_s2: float = 3.0,
               max_span_s: float = 0.2, bias_horizon_s: float = 600.0, accel_bias_floor_m_s2: float = 0.1,
               gyro_bias_floor_rad_s: float = 0.01, unit_index: int = 0,
               imu_span: Sequence[ImuSample] | None = None, require_velocity: bool = False,
               sigma_for_fits=None, biases: tuple | None = None) -> InitResult:
    """State and covariance at the last exposure, from nothing.

    ``exposures`` is one exposure (a sequence of :class:`CameraObservation`
    with one ``t_s``, one per camera) or a time-ordered sequence of up to a few
    exposures; the last defines the pose, the earlier ones (within
    ``max_span_s``) the velocity. ``imu`` are calibrated samples around the
    last exposure (for the static/gravity check), optional; ``imu_span`` the
    samples since the earliest exposure (for :func:`velocity_from_imu`), with
    ``biases = (a_b_B, w_b_B)`` known from an earlier track. With
    ``require_velocity`` a moving tool with a single pose is not initialised
    (``extra["waiting"]``). ``sigma_for_fits(rss_px2, dof) -> sigma_px`` gives the
    pixel noise of the pose covariances from the fits' residuals
    (:func:`fit_residuals`, also returned in ``extra``); default: the optical
    tracker's ``sigma_px``.
    """
    if len(exposures) and _is_exposure(exposures):
        exposures = [exposures]
    exposures = [list(e) for e in exposures]
    if not exposures or not any(len(e) for e in exposures):
        return InitResult(False, "no camera frames", float("nan"))
    tr = tracker or OpticalTracker(rig, unit_index)
    unit = rig.sensor_units[unit_index]
    last = exposures[-1]
    if not last:
        return InitResult(False, "the last exposure has no camera frames", float("nan"))
    t_last = float(np.median([o.t_s for o in last]))
    pose = tr.process(last)
    source = "stereo"
    if not pose.ok and monocular:
        tries = []
        for o in sorted(last, key=lambda o: -len(o.uv_px)):
            if len(o.uv_px) >= 4 and 0 <= o.camera < len(rig.cameras):
                mp = monocular_pose(rig.cameras[o.camera], o.uv_px, unit.markers_B_m, t_s=t_last,
                                    cam_index=o.camera, sigma_px=tr.sigma_px)
                tries.append(mp)
                if mp.ok:
                    break
        ok_tries = [m for m in tries if m.ok]
        if ok_tries:
            pose, source = ok_tries[0], "monocular"
        elif tries:
            pose = OpticalPose(False, f"stereo: {pose.reason}; monocular: {tries[0].reason}", t_last,
                               residual_px=tries[0].residual_px, n_markers=pose.n_markers)
        else:
            pose = OpticalPose(False, f"stereo: {pose.reason}; monocular: no camera sees >= 4 blobs", t_last,
                               residual_px=pose.residual_px, n_markers=pose.n_markers)
    if not pose.ok:
        blobs = {o.camera: len(o.uv_px) for o in last}
        return InitResult(False, pose.reason, t_last, pose.residual_px, pose.n_markers, pose=pose,
                          extra={"blobs": blobs})
    g_C = rig.gravity_C_m_s2
    static, a_mean = static_imu(list(imu) if imu is not None else [], float(np.linalg.norm(g_C)))
    angle = gravity_angle_deg(pose.q_BC, a_mean, g_C) if a_mean is not None else float("nan")
    common = dict(residual_px=pose.residual_px, n_markers=pose.n_markers, source=source,
                  static=None if imu is None else static, gravity_angle_deg=angle, pose=pose)
    if static and angle > max_gravity_angle_deg:
        return InitResult(False, f"gravity check failed: specific force {angle:.1f} deg from -R^T g "
                          f"(> {max_gravity_angle_deg} deg) while static", t_last, **common)
    # velocity
    P0 = np.zeros((N_ERR, N_ERR))
    poses = [pose]
    for e in exposures[:-1]:
        if not e:
            continue
        t_e = float(np.median([o.t_s for o in e]))
        if 0.0 < t_last - t_e <= max_span_s:
            pe = tr.process(e)
            if pe.ok:
                poses.append(pe)
    fit_rss, fit_dof = fit_residuals(poses)
    scale = 1.0  # of the pose covariances ((J^T J)^-1 sigma^2): the fits' pixel noise over the optical tracker's
    if sigma_for_fits is not None and tr.sigma_px > 0.0:
        scale = (float(sigma_for_fits(fit_rss, fit_dof)) / tr.sigma_px) ** 2
    P_pose = pose.P_pose * scale
    nz = rig.imu.noise
    s_ba = max(accel_bias_floor_m_s2, nz.accel_bias_walk_m_s3_rtHz * np.sqrt(bias_horizon_s))
    s_bw = max(gyro_bias_floor_rad_s, nz.gyro_bias_walk_rad_s2_rtHz * np.sqrt(bias_horizon_s))
    P_pv = np.zeros((3, 3))  # cov(p, v)
    P_thv = np.zeros((3, 3))  # cov(theta, v)
    v = None
    if len(poses) >= 2 and imu_span:
        p0 = min(poses[1:], key=lambda p: p.t_s)  # the earliest: the longest baseline
        T = pose.t_s - p0.t_s
        ab, wb = (None, None) if biases is None else biases
        v = velocity_from_imu(p0.p_C, p0.t_s, pose.p_C, so3.quat_to_rot(pose.q_BC), pose.t_s, imu_span, g_C,
                              ab, wb)
        if v is not None:
            # v1 = (p1 - p0 + I) / T: the pose errors enter by 1/T; the integral's errors are the
            # accelerometer bias and white noise and the attitude error on the specific force
            a_mag = float(np.mean([np.linalg.norm(s.a_B_m_s2) for s in imu_span]))
            var_th = float(np.trace(P_pose[3:, 3:])) / 3.0
            extra_var = ((s_ba ** 2 + a_mag ** 2 * var_th) * (T / 2.0) ** 2
                         + nz.accel_white_m_s2_rtHz ** 2 * T / 3.0)
            Pv = (P_pose[:3, :3] + p0.P_pose[:3, :3] * scale) / T ** 2 + extra_var * np.eye(3)
            P_pv = P_pose[:3, :3] / T
            P_thv = P_pose[3:, :3] / T
            v_src = f"two optical poses {T * 1e3:.0f} ms apart and the IMU between them"
    if v is None and len(poses) >= 2:
        t = np.array([p.t_s for p in poses])
        tc = t - t.mean()
        c = tc / float(tc @ tc)
        v = sum(ci * p.p_C for ci, p in zip(c, poses))
        span = float(t.max() - t.min())
        Pv = (sum(ci * ci * p.P_pose[:3, :3] for ci, p in zip(c, poses)) * scale
              + (accel_scale_m_s2 * span / 2.0) ** 2 * np.eye(3))
        v_src = f"finite difference of {len(poses)} optical poses over {span * 1e3:.0f} ms"
    elif v is None and static:
        v, Pv, v_src = np.zeros(3), v_sigma_static_m_s ** 2 * np.eye(3), "zero (static IMU)"
    elif v is None and require_velocity:
        return InitResult(False, "waiting for a second exposure (velocity)", t_last, extra={"waiting": True},
                          **common)
    elif v is None:
        v, Pv, v_src = np.zeros(3), v_sigma0_m_s ** 2 * np.eye(3), "zero (unknown)"
    P0[IDX_P, IDX_P] = P_pose[:3, :3]
    P0[IDX_P, IDX_TH] = P_pose[:3, 3:]
    P0[IDX_TH, IDX_P] = P_pose[3:, :3]
    P0[IDX_TH, IDX_TH] = P_pose[3:, 3:]
    P0[IDX_V, IDX_V] = Pv
    P0[IDX_P, IDX_V] = P_pv
    P0[IDX_V, IDX_P] = P_pv.T
    P0[IDX_TH, IDX_V] = P_thv
    P0[IDX_V, IDX_TH] = P_thv.T
    P0[IDX_BA, IDX_BA] = s_ba ** 2 * np.eye(3)
    P0[IDX_BW, IDX_BW] = s_bw ** 2 * np.eye(3)
    state = NavState(pose.p_C.copy(), np.asarray(v, float), pose.q_BC.copy(), np.zeros(3), np.zeros(3))
    return InitResult(True, "", t_last, state=state, P0=P0,
                      extra={"velocity": v_src, "sigma_ba_m_s2": s_ba, "sigma_bw_rad_s": s_bw,
                             "fit_rss_px2": fit_rss, "fit_dof": fit_dof}, **common)
