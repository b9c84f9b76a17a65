"""Posterior Cramer-Rao bound (PCRB) of the pose along the true trajectory.

Tichavsky, Muravchik, Nehorai (1998), "Posterior Cramer-Rao bounds for discrete-time
nonlinear filtering": for ``x_{k+1} = f(x_k) + w_k``, ``y_k = h(x_k) + v_k`` with additive
Gaussian noises the Fisher information of the state obeys::

    J_{k+1} = (Q_k + F_k J_k^-1 F_k^T)^-1 + E[H_{k+1}^T R^-1 H_{k+1}]

with ``F_k``, ``H_k`` the Jacobians at the true state. Evaluated along one true trajectory
(the expectation replaced by the Jacobians at the truth, the usual approximation when the
estimation errors are small against the curvature of the model) it is exactly the EKF
covariance recursion run with every Jacobian at the truth: ``P = J^-1`` propagated with
``Phi P Phi^T + Qd`` and updated with ``P+ = (P^-1 + H^T R^-1 H)^-1``, which does not depend
on the innovation.

The model is the RIEKF's own (:class:`fusion.riekf.RIEKF`: its ``A``/``Phi``/``Qd`` and its
pixel ``H``, its update), so the bound and the filter share one model; the filter
instance is only used as the covariance machine:

- before every step its nominal state is reset to the truth (``_set_state``), and it is
  propagated with the true specific force and rate plus the true in-run biases as the
  input (``a_m = f_B + b_a``, ``w_m = omega_B + b_w``), so that ``A`` sees the true inputs;
- at every camera exposure, an update with every marker the simulator actually sent
  (``Truth.cam_visible`` and ``cam_sent``) at the true pose, with zero innovation (the
  state does not move; only ``P`` is updated) and the *effective* pixel variance
  ``sigma_eff^2 = sigma_px^2 + q^2 / 12`` (Gaussian pixel noise plus rounding to a quantum
  ``q``; the rounding error is uniform, not Gaussian, so this is the bound of the best
  estimator that treats it as noise of that variance).

Prior (:func:`default_P0`): what an ideal initialisation would give, in the structure of the
tracker's own (:func:`fusion.init.initialise`): pose from the first exposure alone (inverse
of its pixel information at ``sigma_eff``), velocity 0.1 m/s, biases the initialisation's
floors 0.1 m/s^2 and 0.01 rad/s (1 sigma per axis). After the convergence period of the
benchmark (5 s) the prior no longer matters except in directions the data hardly observe.

Where it is sampled: at each IMU time *before* a camera update at the same instant, i.e. on
the information the tracker's estimate of that IMU sample has (the wire carries the IMU frame
of an instant before its camera frames); the posterior at each exposure is kept too.

Also here: :func:`pose_information` (the information ``sum J^T J / sigma^2`` of one exposure
about the pose, the CRB of a purely optical tracker) and :func:`kinematics_from_poses` (rates
and specific forces by differentiating a sampled truth, for truth files without them).
Pure numpy; no I/O.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fusion import camera as cam_model
from fusion import so3
from fusion.params import FilterParams
from fusion.riekf import RIEKF
from fusion.types import IDX_BA, IDX_BW, IDX_V, N_ERR, ImuSample, NavState

_POSE = np.array([0, 1, 2, 6, 7, 8])


def effective_sigma_px(sigma_px: float, quantum_px: float) -> float:
    """``sqrt(sigma_px^2 + q^2 / 12)``: Gaussian pixel noise plus rounding to a quantum ``q``."""
    if sigma_px < 0 or quantum_px < 0:
        raise ValueError(f"sigma_px and quantum_px must be >= 0, got {sigma_px}, {quantum_px}")
    return math.sqrt(sigma_px ** 2 + quantum_px ** 2 / 12.0)


def pose_jacobian(rig, p_C: np.ndarray, q_BC: np.ndarray, visible: np.ndarray,
                  markers_B_m: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(uv (k, 2), H (2k, 6))`` of the markers ``visible (n_cam, n_mk)`` at the pose: the
    projections and ``d uv / d[dp_C, dtheta_C]`` (left attitude error) stacked camera by camera,
    ``H_i = J_i [I, -[R m_B,i]x]`` with ``J_i = d uv_i / d m_C`` (OpenCV model with distortion,
    :func:`fusion.camera.project_with_jacobian`)."""
    m_B = rig.unit.markers_B_m if markers_B_m is None else np.asarray(markers_B_m, float)
    R = so3.quat_to_rot(so3.quat_normalize(np.asarray(q_BC, float)))
    r_C = m_B @ R.T
    m_C = np.asarray(p_C, float) + r_C
    vis = np.asarray(visible, bool)
    uvs, Hs = [], []
    for c, cam in enumerate(rig.cameras):
        sel = np.nonzero(vis[c])[0]
        if len(sel) == 0:
            continue
        uv, J, _ = cam_model.project_with_jacobian(cam, m_C[sel])
        for Ji, ri in zip(J, r_C[sel]):
            Hs.append(np.hstack((Ji, -Ji @ so3.skew(ri))))
        uvs.append(uv)
    if not Hs:
        return np.zeros((0, 2)), np.zeros((0, 6))
    return np.concatenate(uvs), np.concatenate(Hs)


def pose_information(rig, p_C: np.ndarray, q_BC: np.ndarray, visible: np.ndarray, sigma_px: float,
                     markers_B_m: np.ndarray | None = None) -> np.ndarray:
    """Fisher information (6, 6) about ``[dp_C, dtheta_C]`` of one exposure,
    ``sum_i H_i^T H_i / sigma^2`` over the markers ``visible (n_cam, n_mk)`` (:func:`pose_jacobian`)."""
    _, H = pose_jacobian(rig, p_C, q_BC, visible, markers_B_m)
    return H.T @ H / sigma_px ** 2


def default_P0(rig, p_C, q_BC, visible, sigma_eff_px: float, *, sigma_v_m_s: float = 0.1,
               sigma_ba_m_s2: float = 0.1, sigma_bw_rad_s: float = 0.01) -> np.ndarray:
    """Prior (15, 15), common convention: pose from the first exposure (inverse information),
    velocity and biases isotropic (see the module docstring)."""
    P0 = np.zeros((N_ERR, N_ERR))
    info = pose_information(rig, p_C, q_BC, visible, sigma_eff_px)
    if np.linalg.matrix_rank(info) < 6:
        Pp = np.diag(np.repeat([0.01 ** 2, math.radians(3.0) ** 2], 3))  # the filters' defaults
    else:
        Pp = np.linalg.inv(info)
    P0[np.ix_(_POSE, _POSE)] = 0.5 * (Pp + Pp.T)
    P0[IDX_V, IDX_V] = sigma_v_m_s ** 2 * np.eye(3)
    P0[IDX_BA, IDX_BA] = sigma_ba_m_s2 ** 2 * np.eye(3)
    P0[IDX_BW, IDX_BW] = sigma_bw_rad_s ** 2 * np.eye(3)
    return P0


@dataclass
class TruthTrack:
    """What the bound needs of the truth, at every IMU sample (device time)."""

    t_s: np.ndarray  # (N,)
    p_C: np.ndarray  # (N, 3)
    q_BC: np.ndarray  # (N, 4)
    v_C: np.ndarray  # (N, 3)
    b_a: np.ndarray  # (N, 3)
    b_w: np.ndarray  # (N, 3)
    omega_B: np.ndarray  # (N, 3) true body rate
    f_B: np.ndarray  # (N, 3) true specific force
    cam_t_s: np.ndarray  # (M,) exposure times
    visible: np.ndarray  # (M, n_cam, n_mk) blob of that marker sent

    @staticmethod
    def from_sim(truth) -> "TruthTrack":
        """From :class:`sim.truth.Truth`; a marker counts when its blob was reported and the camera
        frame was sent."""
        vis = np.asarray(truth.cam_visible, bool) & np.asarray(truth.cam_sent, bool)[:, :, None]
        return TruthTrack(truth.t_s, truth.p_C, truth.q_BC, truth.v_C, truth.b_a, truth.b_w, truth.omega_B,
                          truth.f_B, truth.cam_t_s, vis)

    def every_nth_exposure(self, n: int) -> "TruthTrack":
        """The same trajectory seen at a camera rate ``n`` times lower."""
        return TruthTrack(self.t_s, self.p_C, self.q_BC, self.v_C, self.b_a, self.b_w, self.omega_B, self.f_B,
                          self.cam_t_s[::n], self.visible[::n])


def kinematics_from_poses(t_s, p_C, q_BC, v_C, g_C) -> tuple[np.ndarray, np.ndarray]:
    """``(omega_B, f_B)`` from a sampled truth: the body rate from the relative rotation of
    neighbouring samples (``Log(R_k^T R_k+1) / dt``, centred by averaging both sides), the
    acceleration from the central difference of ``v_C``, ``f_B = R^T (a_C - g_C)``. Second order
    in the sample interval (for truth files that carry no rates or forces)."""
    t = np.asarray(t_s, float)
    q = np.asarray(q_BC, float)
    R = so3.quat_to_rot_batch(q)
    dt = np.diff(t)
    rel = np.einsum("nji,njk->nik", R[:-1], R[1:])  # R_k^T R_{k+1}
    from scipy.spatial.transform import Rotation

    w_mid = Rotation.from_matrix(rel).as_rotvec() / dt[:, None]  # body rate at the midpoints
    omega = np.empty((len(t), 3))
    omega[1:-1] = 0.5 * (w_mid[:-1] + w_mid[1:])
    omega[0], omega[-1] = w_mid[0], w_mid[-1]
    a_C = np.gradient(np.asarray(v_C, float), t, axis=0)
    f_B = np.einsum("nji,nj->ni", R, a_C - np.asarray(g_C, float))
    return omega, f_B


@dataclass
class PcrbResult:
    """The bound along the trajectory."""

    t_s: np.ndarray  # (N,) IMU times
    P_pose: np.ndarray  # (N, 6, 6) [dp_C, dtheta_C] at the IMU times (prior at exposure instants)
    cam_t_s: np.ndarray  # (M,) exposure times
    P_pose_post: np.ndarray  # (M, 6, 6) after each exposure's update
    P_post: np.ndarray  # (M, 15, 15) common convention after each exposure's update
    sigma_eff_px: float
    P_end: np.ndarray  # (15, 15) common convention at the end

    def rms(self, mask: np.ndarray | None = None) -> tuple[float, float]:
        """``(sqrt(mean_t trace P_pos) in m, sqrt(mean_t trace P_theta) in rad)`` over ``mask``."""
        P = self.P_pose if mask is None else self.P_pose[mask]
        if len(P) == 0:
            return float("nan"), float("nan")
        tr_p = np.trace(P[:, :3, :3], axis1=1, axis2=2)
        tr_t = np.trace(P[:, 3:, 3:], axis1=1, axis2=2)
        return float(np.sqrt(np.mean(tr_p))), float(np.sqrt(np.mean(tr_t)))

    def window(self, t0: float, t1: float = math.inf) -> tuple[float, float]:
        return self.rms((self.t_s >= t0) & (self.t_s <= t1))


def pcrb(rig, track: TruthTrack, sigma_eff_px: float, *, params: FilterParams | None = None,
         P0: np.ndarray | None = None, time_tol_s: float = 1e-7) -> PcrbResult:
    """The bound of :mod:`this module <bench.pcrb>` along ``track``.

    ``params``: IMU noise densities (default the rig's, as the tracker uses; ``sigma_px`` is
    replaced by ``sigma_eff_px``); ``P0`` (15, 15) common convention (default :func:`default_P0`)."""
    if not sigma_eff_px > 0:
        raise ValueError(f"sigma_eff_px must be positive, got {sigma_eff_px}")
    t = np.asarray(track.t_s, float)
    N = len(t)
    if N < 2:
        raise ValueError("the truth needs at least two IMU samples")
    tc = np.asarray(track.cam_t_s, float)
    vis = np.asarray(track.visible, bool)
    if vis.shape[0] != len(tc) or vis.ndim != 3:
        raise ValueError(f"visible must be (M, n_cam, n_mk) with M = {len(tc)} exposures, got {vis.shape}")
    base = params if params is not None else FilterParams.from_rig(rig)
    f = RIEKF(rig, base.with_(sigma_px=float(sigma_eff_px)))
    n_mk = len(f.markers_B_m)
    if vis.shape[2] < n_mk:
        raise ValueError(f"visible has {vis.shape[2]} markers, the rig {n_mk}")

    q = np.asarray(track.q_BC, float)
    ba, bw = np.asarray(track.b_a, float), np.asarray(track.b_w, float)
    w_m = np.asarray(track.omega_B, float) + bw
    a_m = np.asarray(track.f_B, float) + ba
    p, v = np.asarray(track.p_C, float), np.asarray(track.v_C, float)

    # truth at the exposures (linear / slerp between IMU samples; exact where they coincide)
    from bench.metrics import TruthSeries

    ts = TruthSeries(t, p, q, v, ba, bw).at(tc) if len(tc) else None

    def state_imu(k):
        return NavState(p[k], v[k], q[k], ba[k], bw[k])

    def state_cam(j):
        return NavState(ts.p_C[j], ts.v_C[j], ts.q_BC[j], ts.b_a[j], ts.b_w[j])

    if P0 is None:
        j0 = int(np.argmin(np.abs(tc - t[0]))) if len(tc) else None
        P0 = default_P0(rig, p[0], q[0], vis[j0, :, :n_mk] if j0 is not None else np.zeros((len(rig.cameras), n_mk)),
                        sigma_eff_px)
    f.initialize(t[0], state_imu(0), P0)
    f.propagate(ImuSample(t[0], w_m[0], a_m[0]))  # dt = 0: holds the first input

    out = np.empty((N, 6, 6))
    post = np.full((len(tc), 6, 6), np.nan)
    post_full = np.full((len(tc), N_ERR, N_ERR), np.nan)

    def update(j):
        obs = []
        for c in range(len(rig.cameras)):
            idx = np.nonzero(vis[j, c, :n_mk])[0]
            if len(idx):
                uv, _, _ = f.predict_markers(c)
                obs.append((c, uv[idx], idx))  # zero innovation: only P changes
        if obs:
            f.correct_frame(tc[j], obs)
        post[j] = f.pose_covariance()
        post_full[j] = f.covariance_common()

    j = 0
    while j < len(tc) and tc[j] < t[0] - time_tol_s:
        j += 1  # exposures before the truth starts
    for k in range(N):
        if k > 0:
            # exposures strictly between the previous IMU sample and this one
            while j < len(tc) and tc[j] < t[k] - time_tol_s:
                f.propagate_to(tc[j])
                f._set_state(state_cam(j))
                update(j)
                j += 1
            f.propagate(ImuSample(t[k], w_m[k], a_m[k]))
        f._set_state(state_imu(k))
        out[k] = f.pose_covariance()
        while j < len(tc) and abs(tc[j] - t[k]) <= time_tol_s:
            update(j)
            j += 1
        if k + 1 < N:
            f._set_state(state_imu(k))  # the next step starts from the truth
    return PcrbResult(t, out, tc, post, post_full, float(sigma_eff_px), f.covariance_common())


def optical_crb(rig, track: TruthTrack, sigma_eff_px: float) -> np.ndarray:
    """Per-exposure CRB (M, 6, 6) of a purely optical pose (no prior, no IMU): the inverse of
    :func:`pose_information` at the true pose (NaN where fewer markers make it singular)."""
    from bench.metrics import TruthSeries

    tc = np.asarray(track.cam_t_s, float)
    ts = TruthSeries(np.asarray(track.t_s, float), np.asarray(track.p_C, float), np.asarray(track.q_BC, float)).at(tc)
    out = np.full((len(tc), 6, 6), np.nan)
    n_mk = len(rig.unit.markers_B_m)
    for j in range(len(tc)):
        info = pose_information(rig, ts.p_C[j], ts.q_BC[j], track.visible[j, :, :n_mk], sigma_eff_px)
        if np.linalg.cond(info) < 1e12:
            out[j] = np.linalg.inv(info)
    return out


__all__ = ["effective_sigma_px", "pose_jacobian", "pose_information", "default_P0", "TruthTrack", "kinematics_from_poses",
           "PcrbResult", "pcrb", "optical_crb"]
