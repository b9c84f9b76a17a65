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
- velocity ``v_C`` by a least-squares line through two or three successive
  optical poses (eq. 4.15 by finite differences), with the variance of that
  slope plus the unmodelled acceleration over the span; zero with a small
  variance when the IMU is static, zero with ``v_sigma0_m_s`` otherwise;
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

Pure numpy/OpenCV, no I/O.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Sequence

import cv2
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
# initialisation


def _is_exposure(x) -> bool:
    return len(x) == 0 or isinstance(x[0], CameraObservation)


def initialise(rig: Rig, exposures: Sequence, imu: Sequence[ImuSample] | None = None, *,
               tracker: OpticalTracker | None = None, monocular: bool = True, max_gravity_angle_deg: float = 10.0,
               v_sigma0_m_s: float = 0.5, v_sigma_static_m_s: float = 0.02, accel_scale_m_s2: float = 3.0,
               max_span_s: float = 0.2, bias_horizon_s: float = 600.0, accel_bias_floor_m_s2: float = 0.1,
               gyro_bias_floor_rad_s: float = 0.01, unit_index: int = 0) -> InitResult:
    """State and covariance at the last exposure, from nothing.

    ``exposures`` is one exposure (a sequence of :class:`CameraObservation`
    with one ``t_s``, one per camera) or a time-ordered sequence of up to a few
    exposures; the last defines the pose, the earlier ones (within
    ``max_span_s``) the velocity. ``imu`` are calibrated samples around the
    last exposure (for the static/gravity check), optional.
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
    if len(poses) >= 2:
        t = np.array([p.t_s for p in poses])
        tc = t - t.mean()
        c = tc / float(tc @ tc)
        v = sum(ci * p.p_C for ci, p in zip(c, poses))
        span = float(t.max() - t.min())
        Pv = sum(ci * ci * p.P_pose[:3, :3] for ci, p in zip(c, poses)) + (accel_scale_m_s2 * span / 2.0) ** 2 * np.eye(3)
        v_src = f"finite difference of {len(poses)} optical poses over {span * 1e3:.0f} ms"
    elif static:
        v, Pv, v_src = np.zeros(3), v_sigma_static_m_s ** 2 * np.eye(3), "zero (static IMU)"
    else:
        v, Pv, v_src = np.zeros(3), v_sigma0_m_s ** 2 * np.eye(3), "zero (unknown)"
    P0[IDX_P, IDX_P] = pose.P_pose[:3, :3]
    P0[IDX_P, IDX_TH] = pose.P_pose[:3, 3:]
    P0[IDX_TH, IDX_P] = pose.P_pose[3:, :3]
    P0[IDX_TH, IDX_TH] = pose.P_pose[3:, 3:]
    P0[IDX_V, IDX_V] = Pv
    nz = rig.imu.noise
    s_ba = max(accel_bias_floor_m_s2, nz.accel_bias_walk_m_s3_rtHz * np.sqrt(bias_horizon_s))
    s_bw = max(gyro_bias_floor_rad_s, nz.gyro_bias_walk_rad_s2_rtHz * np.sqrt(bias_horizon_s))
    P0[IDX_BA, IDX_BA] = s_ba ** 2 * np.eye(3)
    P0[IDX_BW, IDX_BW] = s_bw ** 2 * np.eye(3)
    state = NavState(pose.p_C.copy(), np.asarray(v, float), pose.q_BC.copy(), np.zeros(3), np.zeros(3))
    # the pixel noise these fits show: residual sum of squares and its degrees of freedom (2n - 6 per
    # pose fit of n blobs), for a caller that estimates the pixel noise (fusion.tracker)
    fits = [p for p in poses if p.n_blobs >= 4 and np.isfinite(p.residual_px)]
    rss = float(sum(p.residual_px ** 2 * p.n_blobs for p in fits))
    dof = int(sum(2 * p.n_blobs - 6 for p in fits))
    return InitResult(True, "", t_last, state=state, P0=P0,
                      extra={"velocity": v_src, "sigma_ba_m_s2": s_ba, "sigma_bw_rad_s": s_bw,
                             "fit_rss_px2": rss, "fit_dof": dof}, **common)
