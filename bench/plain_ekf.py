"""A plain error-state EKF on the raw pixels: the accuracy and throughput reference of the benchmarks.

The textbook multiplicative (error-state) EKF of an IMU-driven rigid body observed through point
projections (Trawny & Roumeliotis 2005, "Indirect Kalman filter for 3D attitude estimation";
Sola 2017, "Quaternion kinematics for the error-state Kalman filter", sections 5 and 7), written
independently of ``fusion/`` (numpy and OpenCV only; the association and the initial pose may be
borrowed from ``fusion.association`` / ``fusion.init``, nothing of the filter): a second opinion
on every model choice of the product's RIEKF (thesis 4.3.4.3), and the "plain numpy EKF" that
throughput is quoted against (issue #14).

Symbols (one set, FilterPy style): nominal state ``x = [p_C, v_C, q_BC, b_a (B), b_w (B)]``;
error state ``dx = [dp_C, dv_C, dth_B, db_a, db_w]`` (15) with a *local* (right, body-frame)
attitude error ``R = R_hat Exp(dth_B)`` (Sola eq. 5.4) -- the RIEKF uses a left, camera-frame
error, so the two filters are not one filter in two coordinate systems (see
``fusion/filter_base.py``, "Equivalence of the direct filters"); the pose covariance handed out
is converted to the common ``[dp_C, dth_C]`` (``dth_C = R_hat dth_B``).

Model (thesis 2.17-2.21)::

    p' = v,  v' = g_C + R (a_m - b_a - n_a),  R' = R [w_m - b_w - n_w]x,  b_a' = n_ba,  b_w' = n_bw

Propagation, one step per IMU sample ``k`` over ``dt = t_k - t_{k-1}`` (``integration``):

- ``"midpoint"`` (default): the input is the mean of the samples ``k-1`` and ``k`` (trapezoid on the
  rate and the specific force, as VINS-Mono's mid-point integration): ``R_k = R_{k-1} Exp(w dt)``,
  ``f = g + (R_{k-1} a_{k-1} + R_k a_k) / 2``, ``v_k = v_{k-1} + f dt``, ``p_k = p_{k-1} + v_{k-1} dt + f dt^2 / 2``;
- ``"euler"``: the previous sample held over the interval (Sola 5.3.1, zero-order hold);
- ``"latest"``: the new sample held over the interval (right for an IMU that reports the *average*
  over its sample interval).

A camera frame between two IMU samples is reached by holding the last sample. Covariance:
``P <- Phi P Phi^T + Qd`` with ``Phi = I + F dt + (F dt)^2 / 2`` and ``Qd = Qc dt`` (first order;
Sola 5.4.3), ``F`` (Sola eq. 5.60, local attitude error)::

    d dp  = dv
    d dv  = -R [a]x dth - R db_a            (a = a_m - b_a)
    d dth = -[w]x dth - db_w                (w = w_m - b_w)
    Qc    = diag(0, xi_a^2 I, xi_w^2 I, xi_ab^2 I, xi_wb^2 I)     (rig noise densities)

Correction per camera frame (sequentially, as frames arrive): markers ``m_C = p + R m_B``, pixels
``uv = pi_i(m_C)`` (``cv2.projectPoints``, the OpenCV model of the rig contract, independent of
``fusion.camera``), ``H = J [I, 0, -R [m_B]x, 0, 0]`` with ``J = d uv / d m_C`` from OpenCV's own
Jacobian (points mapped into the camera by the contract's ``R_Ci_C``, ``t_Ci_C``; ``d uv / d tvec`` at
``rvec = tvec = 0`` is ``d uv / d X_Ci``; times ``R_Ci_C``); ``R_d = sigma_px^2 I`` with a *fixed* ``sigma_px``
(the caller's: the benchmarks give the simulator's effective noise, an oracle the product does not
have); association of the blobs by the chi-square gate and optimal assignment of
``fusion.association`` (``ambiguity_margin_d2`` as there; 0 disables the ambiguity refusal);
``K = P H^T S^-1``, Joseph form; injection ``p += dp, v += dv, q <- q Exp(dth), b += db``; reset
``P <- G P G^T`` with ``G = diag(I, I, I - [dth / 2]x, I, I)`` (Sola eq. 7.18).

Initialisation from nothing: the first exposure that :func:`fusion.init.initialise` turns into a
pose (its velocity too); textbook covariance ``P0 = diag(P_pose, P_v, sigma_ba0^2 I, sigma_bw0^2 I)``
with the pose block from that initialisation at this filter's ``sigma_px``. No loss detection, no
re-initialisation, late frames dropped: plain.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fusion.association import associate, chi2_gate
from fusion.init import initialise
from fusion.optical import OpticalTracker
from fusion.types import CameraObservation, Estimate, ImuSample, NavState, TrackStatus
from pipeline.inputs import to_inputs
from sensor.decoder import decode_bytes

N = 15
P_, V_, TH, BA, BW = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
INTEGRATIONS = ("midpoint", "euler", "latest")
_ZERO3 = np.zeros(3)


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_so3(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula ``Exp(phi)``."""
    a = float(np.linalg.norm(phi))
    K = skew(phi)
    if a < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / (a * a) * K @ K


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """wxyz of a rotation matrix (OpenCV Rodrigues -> axis-angle -> quaternion; independent of fusion.so3)."""
    rv = cv2.Rodrigues(np.ascontiguousarray(R))[0].reshape(3)
    a = float(np.linalg.norm(rv))
    if a < 1e-12:
        return np.array([1.0, *(0.5 * rv)])
    return np.array([math.cos(a / 2), *(math.sin(a / 2) / a * rv)])


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class PlainConfig:
    sigma_px: float  # fixed pixel noise, 1 sigma per coordinate
    integration: str = "midpoint"
    sigma_ba0_m_s2: float = 0.1  # initial bias standard deviations (per axis)
    sigma_bw0_rad_s: float = 0.01
    gate_prob: float = 0.999
    ambiguity_margin_d2: float = 9.21
    min_depth_m: float = 0.05

    def __post_init__(self):
        if not self.sigma_px > 0:
            raise ValueError(f"sigma_px must be positive, got {self.sigma_px}")
        if self.integration not in INTEGRATIONS:
            raise ValueError(f"integration must be one of {INTEGRATIONS}, got {self.integration!r}")


class PlainEKF:
    """``PlainEKF(rig, config)``; :meth:`step` takes ``ImuSample`` / ``CameraObservation`` in wire
    order and returns an :class:`fusion.types.Estimate` per IMU sample once initialised."""

    def __init__(self, rig, config: PlainConfig):
        self.rig, self.cfg = rig, config
        n = rig.imu.noise
        self.Qc = np.diag(np.repeat([0.0, n.accel_white_m_s2_rtHz ** 2, n.gyro_white_rad_s_rtHz ** 2,
                                     n.accel_bias_walk_m_s3_rtHz ** 2, n.gyro_bias_walk_rad_s2_rtHz ** 2], 3))
        self.g_C = np.asarray(rig.gravity_C_m_s2, float)
        self.m_B = np.asarray(rig.unit.markers_B_m, float)
        self.cams = []
        for c in rig.cameras:  # the extrinsics as the contract states them: x_Ci = R_Ci_C x_C + t_Ci_C
            self.cams.append((np.asarray(c.t_Ci_C_m, float), np.asarray(c.K, float), np.asarray(c.dist, float),
                              np.asarray(c.R_Ci_C, float)))
        self.gate = chi2_gate(config.gate_prob, 2)
        self._optical = OpticalTracker(rig, sigma_px=config.sigma_px)
        self._imu_recent: list[ImuSample] = []
        self._pending: list[CameraObservation] = []
        self.initialized = False
        self.t_s = math.nan
        self.last: ImuSample | None = None  # the held sample
        self.n_updates = self.n_used = self.n_dropped_late = 0

    # ---------------------------------------------------------------- state
    def _set(self, t_s: float, x: NavState, P0: np.ndarray) -> None:
        self.p, self.v = np.array(x.p_C, float), np.array(x.v_C, float)
        self.R = quat_to_rot(x.q_BC)
        self.ba, self.bw = np.array(x.a_b_B_m_s2, float), np.array(x.w_b_B_rad_s, float)
        self.P = P0
        self.t_s = t_s
        self.initialized = True

    def pose_covariance(self) -> np.ndarray:
        """``[dp_C, dth_C]`` with ``dth_C = R dth_B`` (the common convention of ``fusion.types``)."""
        T = np.eye(6)
        T[3:, 3:] = self.R
        ix = np.r_[0:3, 6:9]
        return T @ self.P[np.ix_(ix, ix)] @ T.T

    def estimate(self) -> Estimate:
        return Estimate(self.t_s, self.p.copy(), rot_to_quat(self.R), self.v.copy(), self.ba.copy(), self.bw.copy(),
                        self.pose_covariance(), TrackStatus.TRACKING)

    # ---------------------------------------------------------------- prediction
    def _F(self, R: np.ndarray, a: np.ndarray, w: np.ndarray) -> np.ndarray:
        F = np.zeros((N, N))
        F[P_, V_] = np.eye(3)
        F[V_, TH] = -R @ skew(a)
        F[V_, BA] = -R
        F[TH, TH] = -skew(w)
        F[TH, BW] = -np.eye(3)
        return F

    def _advance(self, w0, a0, w1, a1, dt: float) -> None:
        """Integrate over ``dt`` with raw inputs ``(w0, a0)`` at the start and ``(w1, a1)`` at the end."""
        if dt <= 0.0:
            return
        w = 0.5 * (w0 + w1) - self.bw
        ah0, ah1 = a0 - self.ba, a1 - self.ba
        R0 = self.R
        R1 = R0 @ exp_so3(w * dt)
        f0, f1 = R0 @ ah0, R1 @ ah1
        f = self.g_C + 0.5 * (f0 + f1)
        self.p = self.p + self.v * dt + 0.5 * f * dt * dt
        self.v = self.v + f * dt
        self.R = R1
        Fdt = self._F(R0, 0.5 * (ah0 + ah1), w) * dt
        Phi = np.eye(N) + Fdt + 0.5 * Fdt @ Fdt
        P = Phi @ self.P @ Phi.T + self.Qc * dt
        self.P = 0.5 * (P + P.T)

    def _propagate_imu(self, s: ImuSample) -> None:
        dt = s.t_s - self.t_s
        wn, an = np.asarray(s.omega_B_rad_s, float), np.asarray(s.a_B_m_s2, float)
        if dt > 0.0:
            if self.last is None or self.cfg.integration == "latest":
                self._advance(wn, an, wn, an, dt)
            elif self.cfg.integration == "euler":
                self._advance(self.last.omega_B_rad_s, self.last.a_B_m_s2, self.last.omega_B_rad_s,
                              self.last.a_B_m_s2, dt)
            else:
                # the filter may sit between the held sample and this one (a camera frame): the input
                # there is the interpolation of the two
                th = self.last.t_s
                u = (self.t_s - th) / (s.t_s - th) if s.t_s > th else 1.0
                w0 = self.last.omega_B_rad_s + u * (wn - self.last.omega_B_rad_s)
                a0 = self.last.a_B_m_s2 + u * (an - self.last.a_B_m_s2)
                self._advance(w0, a0, wn, an, dt)
            self.t_s = s.t_s
        self.last = s

    def _propagate_to(self, t_s: float) -> None:
        if self.last is not None and t_s > self.t_s:
            w, a = np.asarray(self.last.omega_B_rad_s, float), np.asarray(self.last.a_B_m_s2, float)
            self._advance(w, a, w, a, t_s - self.t_s)
            self.t_s = t_s

    # ---------------------------------------------------------------- correction
    def predict_pixels(self, cam: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(uv (n, 2), H (n, 2, 15), depth (n,))`` of every marker in camera ``cam``."""
        t_Ci_C, K, dist, R_Ci_C = self.cams[cam]
        m_C = self.p + self.m_B @ self.R.T
        X_Ci = m_C @ R_Ci_C.T + t_Ci_C
        uv, jac = cv2.projectPoints(X_Ci.reshape(-1, 1, 3), _ZERO3, _ZERO3, K, dist)
        n = len(m_C)
        J = jac[:, 3:6].reshape(n, 2, 3) @ R_Ci_C  # d uv / d tvec = d uv / d X_Ci (rvec = 0), then d uv / d m_C
        H = np.zeros((n, 2, N))
        H[:, :, P_] = J
        H[:, :, TH] = J @ (-self.R @ np.stack([skew(m) for m in self.m_B]))  # d(R Exp(dth) m_B) = -R [m_B]x dth
        depth = X_Ci[:, 2]
        return uv.reshape(n, 2), H, depth

    def _correct(self, obs: CameraObservation) -> None:
        uv = np.asarray(obs.uv_px, float).reshape(-1, 2)
        if not len(uv) or not 0 <= obs.camera < len(self.cams):
            return
        uv_hat, H, depth = self.predict_pixels(obs.camera)
        r2 = self.cfg.sigma_px ** 2
        S = np.einsum("nij,jk,nlk->nil", H, self.P, H) + r2 * np.eye(2)
        a = associate(uv, uv_hat, S, gate_d2=self.gate, ambiguity_margin_d2=self.cfg.ambiguity_margin_d2,
                      valid=depth > self.cfg.min_depth_m)
        if not len(a.blob_idx):
            return
        Hk = H[a.marker_idx].reshape(-1, N)
        y = (uv[a.blob_idx] - uv_hat[a.marker_idx]).reshape(-1)
        Sk = Hk @ self.P @ Hk.T + r2 * np.eye(len(y))
        K = np.linalg.solve(Sk, Hk @ self.P).T  # P H^T S^-1 (S, P symmetric)
        dx = K @ y
        IKH = np.eye(N) - K @ Hk
        P = IKH @ self.P @ IKH.T + r2 * K @ K.T
        self.p = self.p + dx[P_]
        self.v = self.v + dx[V_]
        self.R = self.R @ exp_so3(dx[TH])
        self.ba = self.ba + dx[BA]
        self.bw = self.bw + dx[BW]
        G = np.eye(N)
        G[TH, TH] -= skew(0.5 * dx[TH])
        P = G @ P @ G.T
        self.P = 0.5 * (P + P.T)
        self.n_updates += 1
        self.n_used += len(a.blob_idx)

    # ---------------------------------------------------------------- initialisation and inputs
    def _try_init(self, obs: CameraObservation) -> None:
        if self._pending and abs(obs.t_s - self._pending[0].t_s) > 0.002:
            self._pending = []
        self._pending.append(obs)
        if len(self._pending) < len(self.cams):
            return
        res = initialise(self.rig, [self._pending], self._imu_recent[-25:], tracker=self._optical)
        self._pending = []
        if not res.ok:
            return
        P0 = np.zeros((N, N))
        ix = np.r_[0:3, 6:9]
        T = np.eye(6)
        R = quat_to_rot(res.state.q_BC)
        T[3:, 3:] = R.T  # dth_B = R^T dth_C
        P0[np.ix_(ix, ix)] = T @ res.P0[np.ix_(ix, ix)] @ T.T
        P0[V_, V_] = res.P0[V_, V_]
        P0[BA, BA] = self.cfg.sigma_ba0_m_s2 ** 2 * np.eye(3)
        P0[BW, BW] = self.cfg.sigma_bw0_rad_s ** 2 * np.eye(3)
        self._set(res.t_s, res.state, P0)
        held = [s for s in self._imu_recent if s.t_s <= res.t_s + 1e-7]
        self.last = held[-1] if held else None

    def step(self, inp) -> Estimate | None:
        if isinstance(inp, ImuSample):
            if not self.initialized:
                self._imu_recent = (self._imu_recent + [inp])[-64:]
                return None
            if inp.t_s < self.t_s - 1e-7:
                return None
            self._propagate_imu(inp)
            return self.estimate()
        if isinstance(inp, CameraObservation):
            if not self.initialized:
                self._try_init(inp)
            elif inp.t_s < self.t_s - 1e-7:
                self.n_dropped_late += 1
            else:
                self._propagate_to(inp.t_s)
                self._correct(inp)
            return None
        raise TypeError(f"not a filter input: {type(inp).__name__}")


def replay_plain(data: bytes, rig, config: PlainConfig) -> tuple[list[Estimate], dict]:
    """Decode a recording (the product's decoder and rig conversion) and run the plain EKF over it."""
    frames, _ = decode_bytes(data)
    f = PlainEKF(rig, config)
    out = []
    for inp in to_inputs(frames, rig):
        e = f.step(inp)
        if e is not None:
            out.append(e)
    health = {"status": "tracking" if f.initialized else "initialising", "losses": 0, "sigma_px": config.sigma_px,
              "updates": f.n_updates, "markers_used": f.n_used, "late_dropped": f.n_dropped_late}
    return out, health


__all__ = ["PlainEKF", "PlainConfig", "INTEGRATIONS", "replay_plain"]
