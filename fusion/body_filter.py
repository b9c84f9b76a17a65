"""Optical-only rigid-body filter on the raw blobs (a tool, a patient reference array).

The same direct measurement idea as the RIEKF (thesis 4.3.4.3): the measurements
are the pixel coordinates of the associated blobs of every camera, not a pose
triangulated per exposure, so a camera that sees only two markers still helps
and the noise is weighted where it lives (in the image). Without an IMU the
motion between exposures comes from a model, selectable:

- ``"cv"`` (constant velocity, hand-held tools): state ``x = [p_C, R_XC, v_C, w_C]``
  (``w_C`` the spatial angular velocity, ``dR/dt = [w_C]x R``), driven by white
  linear and angular acceleration of densities ``q_a`` (m/s^2/sqrt(Hz)) and
  ``q_alpha`` (rad/s^2/sqrt(Hz))::

      dp/dt = v,   dR/dt = [w]x R,   dv/dt = n_a,   dw/dt = n_alpha

- ``"static"`` (near-static, reference arrays): state ``x = [p_C, R_XC]``, a random
  walk of densities ``q_p`` (m/sqrt(s)) and ``q_theta`` (rad/sqrt(s)).

Symbols (fixed here, FilterPy style): ``x`` state, ``P`` error covariance, ``F``
error dynamics, ``Phi = expm(F dt)``, ``Qd`` discrete process noise, ``H``
measurement Jacobian, ``R`` pixel noise ``sigma_px^2 I``, ``S = H P H^T + R``,
``K = P H^T S^-1``.

Error state, this module's order (the pose block is the project's convention,
``fusion.types``): ``e = [dp_C (0:3), dtheta_C (3:6), dv_C (6:9), dw_C (9:12)]`` with
``p = p_hat + dp``, ``R = Exp(dtheta) R_hat`` (left, C frame), ``v = v_hat + dv``,
``w = w_hat + dw``; ``"static"`` keeps the first six.

Prediction (``"cv"``), exact for the linearised model over any ``dt``::

    p <- p + v dt,   R <- Exp(w dt) R                       # the mean, exact under the model
    F = [[0, 0, I, 0], [0, [w]x, 0, I], [0, 0, 0, 0], [0, 0, 0, 0]]
    Phi = expm(F dt): Phi_pv = I dt, Phi_tt = Exp(w dt), Phi_tw = J_l(w dt) dt
    Qd = int_0^dt Phi(s) G Qc G^T Phi(s)^T ds               # closed form (transition), = Van Loan

(``d(dtheta)/dt = [w]x dtheta + dw``: from ``R = Exp(dtheta) R_hat`` and
``dR/dt = [w_hat + dw]x R``.) Because ``w`` is constant during a prediction the
steps compose: predicting to ``t1`` then ``t2`` is predicting to ``t2`` (tested), so
the pose can be read at any instant (:meth:`BodyFilter.predicted`, the IMU instants
of a multi-body tracker) without changing the filter.

Correction with any subset of markers in any cameras: marker ``j`` in camera ``i``::

    h_ij(x) = pi_i(p_C + R m_j),   H_ij = J_uv_XC [I, -[R m_j]x, 0, 0]

(``fusion.camera.project_with_jacobian``; ``d(Exp(dth) R m)/d dth = -[R m]x``), all
blobs of one exposure in one update, Joseph form; then the error is injected
(``p += dp``, ``R <- Exp(dtheta) R``, ...) and the covariance reset to the new
linearisation point to first order, ``P_tt <- G P_tt G^T``, ``G = I + [dtheta]x / 2``
(``Log(Exp(e) Exp(-dtheta)) = (I + [dtheta]x / 2) e - dtheta + O(2)``). With
``iterations > 1`` the update is iterated (IEKF, Gauss-Newton on the same prior):
worth it only after a long coast when the prediction is far off.

Pure numpy (scipy only in the Van Loan reference), no I/O; times are device seconds (``t_s``) and nothing reads a clock.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from fusion import _nav_kernels as _k
from fusion import so3
from rig.model import Camera

MODELS = ("cv", "static")
_Z3V = np.zeros(3)
_NAN3 = np.full(3, np.nan)
_NAN33 = np.full((3, 3), np.nan)
IDX_P = slice(0, 3)
IDX_TH = slice(3, 6)
IDX_V = slice(6, 9)
IDX_W = slice(9, 12)


@dataclass(frozen=True)
class MotionModel:
    """Process noise of a body filter (densities, see the module docstring).

    The densities follow from the motion: a white-noise acceleration of density ``q`` stands for
    an acceleration of RMS ``a`` correlated over ``tau`` when ``q^2 ~ 2 a^2 tau``. Presets:

    - :meth:`hand` (the default, ``"cv"``): deliberate hand motion, pointing and pivoting a
      stylus: ``a ~ 0.3 m/s^2``, ``alpha ~ 1 rad/s^2`` over ``tau ~ 0.5 s``: ``q_a = 0.3``,
      ``q_alpha = 1``. Tremor at 8-12 Hz is not in it (it averages out between exposures).
    - :meth:`reference` (``"cv"``): a reference array on a breathing patient, a few mm at
      0.2-0.3 Hz (2.5 mm at 0.25 Hz peaks at 6 mm/s^2): ``q_a = q_alpha = 0.01``.
    - :meth:`static` (``"static"``): an array that does not move (fixed to the table or a
      clamp): random walk ``q_p = 0.2 mm/sqrt(s)``, ``q_theta = 0.1 mrad/sqrt(s)`` (thermal drift,
      vibration). On a breathing patient it lags (its NEES shows it: bench/navigation.py).

    These are choices about the motion, not about this rig; measured on the simulator's
    navigation scenario (``python -m bench.navigation``).
    """

    kind: str = "cv"
    q_a: float = 0.3  # m/s^2/sqrt(Hz), "cv"
    q_alpha: float = 1.0  # rad/s^2/sqrt(Hz), "cv"
    q_p: float = 2e-4  # m/sqrt(s), "static"
    q_theta: float = 1e-4  # rad/sqrt(s), "static"

    def __post_init__(self):
        if self.kind not in MODELS:
            raise ValueError(f"unknown motion model {self.kind!r}; choose one of {', '.join(MODELS)}")
        for k in ("q_a", "q_alpha", "q_p", "q_theta"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{k} must be a finite non-negative density, got {v!r}")

    @property
    def n(self) -> int:
        return 12 if self.kind == "cv" else 6

    @staticmethod
    def hand(**kw) -> "MotionModel":
        return MotionModel("cv", **kw)

    @staticmethod
    def reference(**kw) -> "MotionModel":
        return MotionModel("cv", **{"q_a": 0.01, "q_alpha": 0.01, **kw})

    @staticmethod
    def static(**kw) -> "MotionModel":
        return MotionModel("static", **kw)

    @staticmethod
    def named(name: str) -> "MotionModel":
        """``"hand"``, ``"reference"`` or ``"static"``."""
        presets = {"hand": MotionModel.hand, "reference": MotionModel.reference, "static": MotionModel.static}
        if name not in presets:
            raise ValueError(f"unknown motion preset {name!r}; choose one of {', '.join(presets)}")
        return presets[name]()


@dataclass(frozen=True)
class BodyEstimate:
    """The filter's estimate at ``t_s``: pose of ``X`` in ``C`` with its covariance."""

    t_s: float
    p_C: np.ndarray
    q_XC: np.ndarray  # wxyz
    v_C: np.ndarray
    w_C: np.ndarray
    P: np.ndarray  # (n, n) in this module's error order
    n_used: int = 0  # blobs used by the last correction
    nis: float = float("nan")  # of the last correction
    dof: int = 0

    @property
    def P_pose(self) -> np.ndarray:
        """``[dp_C, dtheta_C]`` 6x6 (the project's convention)."""
        return self.P[:6, :6].copy()

    @property
    def R_XC(self) -> np.ndarray:
        return so3.quat_to_rot(self.q_XC)


@dataclass(frozen=True)
class Correction:
    """What one correction did."""

    n_used: int
    nis: float  # y^T S^-1 y of the update (nan without blobs)
    dof: int  # 2 n_used
    rms_px: float  # RMS pixel residual before the update
    rms_after_px: float  # after


@dataclass
class _State:
    t_s: float
    p: np.ndarray
    R: np.ndarray
    v: np.ndarray
    w: np.ndarray
    P: np.ndarray
    extra: dict = field(default_factory=dict)


def transition(model: MotionModel, w_C: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Qd)`` over ``dt`` s, closed form (module docstring).

    ``"cv"``: with ``a = |w|``, ``u = w / a``, ``K = [u]x``, ``P_perp = I - u u^T`` (``Exp(w s) = u u^T
    + cos(a s) P_perp + sin(a s) K``), integrating ``Phi_tw(t) = int_0^t Exp(w s) ds`` gives::

        Phi_tw(dt)       = dt u u^T + sin(a dt)/a P_perp + (1 - cos(a dt))/a K          (= J_l(w dt) dt)
        Qd_tw / q_alpha^2 = dt^2/2 u u^T + (1 - cos(a dt))/a^2 P_perp + (a dt - sin(a dt))/a^2 K
        Qd_tt / q_alpha^2 = dt^3/3 u u^T + 2 (a dt - sin(a dt))/a^3 P_perp
        Qd_ww / q_alpha^2 = dt I,   Qd_pp, Qd_pv, Qd_vv = q_a^2 (dt^3/3, dt^2/2, dt) I

    (series for small ``a dt``), equal to Van Loan's ``expm`` (tested). Compiled
    (:func:`fusion._nav_kernels.cv_transition`, the one implementation).
    """
    n = model.n
    if dt == 0.0:
        return np.eye(n), np.zeros((n, n))
    if model.kind == "static":
        Qd = np.diag([model.q_p ** 2] * 3 + [model.q_theta ** 2] * 3) * dt
        return np.eye(6), Qd
    return _k.cv_transition(np.asarray(w_C, dtype=float), float(dt), model.q_a, model.q_alpha)


def transition_van_loan(model: MotionModel, w_C: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Phi, Qd)`` by Van Loan (1978) with ``scipy.linalg.expm`` (the reference for :func:`transition`)."""
    if model.kind == "static":
        return transition(model, w_C, dt)
    F = np.zeros((12, 12))
    F[IDX_P, IDX_V] = np.eye(3)
    F[IDX_TH, IDX_TH] = so3.skew(w_C)
    F[IDX_TH, IDX_W] = np.eye(3)
    Qc = np.zeros((12, 12))
    Qc[IDX_V, IDX_V] = np.eye(3) * model.q_a ** 2
    Qc[IDX_W, IDX_W] = np.eye(3) * model.q_alpha ** 2
    A = np.zeros((24, 24))  # expm([[-F, Qc], [0, F^T]] dt) = [[., Phi^-1 Qd], [0, Phi^T]]
    A[:12, :12] = -F
    A[:12, 12:] = Qc
    A[12:, 12:] = F.T
    from scipy.linalg import expm  # lazy: start time (the reference only; scipy.linalg costs ~0.25 s)

    B = expm(A * dt)
    Phi = B[12:, 12:].T
    Qd = Phi @ B[:12, 12:]
    return Phi, 0.5 * (Qd + Qd.T)


def measurement(cam: Camera, markers_X: np.ndarray, p_C: np.ndarray, R_XC: np.ndarray, n: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(uv (k, 2), H (2k, n), depth (k,))`` of markers ``markers_X (k, 3)`` (module docstring), by
    the compiled pixel model (:func:`fusion._nav_kernels.project_body`)."""
    mX = np.ascontiguousarray(markers_X, dtype=float).reshape(-1, 3)
    k = len(mX)
    uv, Hp, z = _k.project_body(_k.camera_rows([cam]), 0, mX, np.arange(k), np.asarray(p_C, dtype=float),
                                np.ascontiguousarray(R_XC, dtype=float))
    H = np.zeros((k, 2, n))
    H[:, :, :6] = Hp
    return uv, H.reshape(2 * k, n), z


class BodyFilter:
    """``BodyFilter(cameras, markers_X_m, model=MotionModel(), sigma_px=0.5)``, then :meth:`init`.

    - :meth:`init` ``(t_s, p_C, q_XC, P_pose, v_C=0, w_C=0, sigma_v=0.2, sigma_w=1.0)``: from a
      pose (``fusion.init`` / ``fusion.optical.OpticalPose``) and its 6x6 ``[dp, dtheta]`` covariance;
      :meth:`init_from_optical` takes an ``OpticalPose``.
    - :meth:`predict` ``(t_s)``: move the filter to ``t_s`` (not before its time);
      :meth:`predicted` ``(t_s)``: the estimate at ``t_s`` without changing the filter.
    - :meth:`predict_blobs` ``(camera)``: predicted pixels and ``S`` per marker (for gating).
    - :meth:`correct` ``(t_s, [(camera, blob_uv (k, 2), marker_idx (k,)), ...])``.
    - :meth:`estimate` the current :class:`BodyEstimate`.

    ``sigma_px``: the blob noise (0.5 px default; the tracker's estimate of the pixel noise
    belongs here). ``max_dt_s``: a prediction longer than this is refused (the caller
    re-initialises: a pose that old is not a track).
    """

    def __init__(self, cameras: Sequence[Camera], markers_X_m: np.ndarray, model: MotionModel | None = None,
                 *, sigma_px: float = 0.5, iterations: int = 1, max_dt_s: float = 5.0):
        if not (np.isfinite(sigma_px) and sigma_px > 0):
            raise ValueError(f"sigma_px must be positive, got {sigma_px!r}")
        m = np.asarray(markers_X_m, dtype=float)
        if m.ndim != 2 or m.shape[1] != 3 or len(m) < 3:
            raise ValueError("markers_X_m must be at least 3 points [x, y, z]")
        if int(iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations!r}")
        self.cameras = tuple(cameras)
        self.markers_X = m
        self.model = model if model is not None else MotionModel()
        self.sigma_px = float(sigma_px)
        self.iterations = int(iterations)
        self.max_dt_s = float(max_dt_s)
        self._cams = _k.camera_rows(self.cameras)  # the compiled camera model's rows
        self._s: _State | None = None
        self._last = Correction(0, float("nan"), 0, float("nan"), float("nan"))

    # -- state ---------------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._s is not None

    @property
    def t_s(self) -> float:
        return float("nan") if self._s is None else self._s.t_s

    def reset(self) -> None:
        self._s = None

    def snapshot(self):
        """The filter's state (for a roll-back; the arrays of a state are never written in place)."""
        s = self._s
        return None if s is None else (_State(s.t_s, s.p, s.R, s.v, s.w, s.P), self._last)

    def restore(self, snap) -> None:
        if snap is None:
            self._s = None
            return
        s, self._last = snap
        self._s = _State(s.t_s, s.p, s.R, s.v, s.w, s.P)

    def state_arrays(self):
        """``(t_s, p_C, R_XC, v_C, w_C, P)`` of the current state (read-only: never written in place)."""
        s = self._need()
        return s.t_s, s.p, s.R, s.v, s.w, s.P

    def init(self, t_s: float, p_C, q_XC, P_pose, v_C=None, w_C=None, *, sigma_v: float = 0.2,
             sigma_w: float = 1.0) -> None:
        """Start from a pose with its ``[dp_C, dtheta_C]`` covariance; velocities ``v_C``, ``w_C``
        (default 0) with standard deviations ``sigma_v`` (m/s), ``sigma_w`` (rad/s) per axis."""
        P_pose = np.asarray(P_pose, dtype=float)
        if P_pose.shape != (6, 6) or not np.all(np.isfinite(P_pose)):
            raise ValueError("P_pose must be a finite 6x6 [dp_C, dtheta_C] covariance")
        n = self.model.n
        P = np.zeros((n, n))
        P[:6, :6] = 0.5 * (P_pose + P_pose.T)
        if n == 12:
            P[IDX_V, IDX_V] = np.eye(3) * sigma_v ** 2
            P[IDX_W, IDX_W] = np.eye(3) * sigma_w ** 2
        z3 = np.zeros(3)
        self._s = _State(float(t_s), np.asarray(p_C, dtype=float).copy(), so3.quat_to_rot(so3.quat_normalize(q_XC)),
                         z3.copy() if v_C is None or n == 6 else np.asarray(v_C, dtype=float).copy(),
                         z3.copy() if w_C is None or n == 6 else np.asarray(w_C, dtype=float).copy(), P)
        self._last = Correction(0, float("nan"), 0, float("nan"), float("nan"))

    def init_from_optical(self, pose, **kw) -> None:
        """:meth:`init` from a good :class:`fusion.optical.OpticalPose` (its ``P_pose``)."""
        if not getattr(pose, "ok", False):
            raise ValueError(f"cannot initialise from a failed optical pose: {getattr(pose, 'reason', '')}")
        self.init(pose.t_s, pose.p_C, pose.q_BC, pose.P_pose, **kw)

    def _need(self) -> _State:
        if self._s is None:
            raise RuntimeError("the body filter is not initialised (init() first)")
        return self._s

    def _advanced(self, t_s: float) -> _State:
        s = self._need()
        dt = float(t_s) - s.t_s
        if not np.isfinite(dt) or dt < -1e-9:
            raise ValueError(f"cannot predict back in time: the filter is at t = {s.t_s:.6f} s, asked for {t_s:.6f} s")
        if dt > self.max_dt_s:
            raise ValueError(f"prediction over {dt:.3f} s > max_dt_s = {self.max_dt_s:g} s: re-initialise")
        dt = max(dt, 0.0)
        m = self.model
        if m.kind == "cv":  # compiled: a prediction per IMU sample and body (fusion._nav_kernels)
            p, R, P = _k.cv_predict(s.p, s.R, s.v, s.w, s.P, dt, m.q_a, m.q_alpha)
            return _State(float(t_s), p, R, s.v, s.w, P)
        Phi, Qd = transition(m, s.w, dt)
        P = Phi @ s.P @ Phi.T + Qd
        return _State(float(t_s), s.p + s.v * dt, so3.exp(s.w * dt) @ s.R, s.v, s.w, 0.5 * (P + P.T))

    def predict(self, t_s: float) -> None:
        """Move the filter to ``t_s`` (module docstring)."""
        self._s = self._advanced(t_s)

    def predicted(self, t_s: float) -> BodyEstimate:
        """The estimate at ``t_s`` (>= the filter's time), the filter unchanged."""
        return self._estimate(self._advanced(t_s))

    def estimate(self) -> BodyEstimate:
        return self._estimate(self._need())

    def pose_covariance(self) -> np.ndarray:
        """``[dp_C, dtheta_C]`` 6x6 at the filter's time."""
        return np.ascontiguousarray(self._need().P[:6, :6])

    def pose_at(self, t_s: float, tip_X_m: np.ndarray | None = None):
        """``(p_C, q_XC, P_pose, tip_C, P_tip, r95_m)`` predicted to ``t_s`` (>= the filter's time),
        the filter unchanged: the lean form of :meth:`predicted` for a tracker's every IMU sample,
        with the tip in ``C`` (``fusion.relative.tip``; NaN without ``tip_X_m``)."""
        s = self._need()
        dt = float(t_s) - s.t_s
        m = self.model
        if m.kind == "cv" and 0.0 <= dt <= self.max_dt_s:
            has = tip_X_m is not None
            return _k.cv_pose(s.p, s.R, s.v, s.w, s.P, dt, m.q_a, m.q_alpha, tip_X_m if has else _Z3V, has)
        a = self._advanced(t_s)
        P6 = np.ascontiguousarray(a.P[:6, :6])
        if tip_X_m is None:
            return a.p, so3.rot_to_quat(a.R), P6, _NAN3, _NAN33, float("nan")
        tp, tP, r95 = _k.tip(a.p, a.R, P6, tip_X_m, _NAN33, False)
        return a.p, so3.rot_to_quat(a.R), P6, tp, tP, r95

    def _estimate(self, s: _State) -> BodyEstimate:
        c = self._last
        return BodyEstimate(s.t_s, s.p.copy(), so3.rot_to_quat(s.R), s.v.copy(), s.w.copy(), s.P.copy(),
                            c.n_used, c.nis, c.dof)

    # -- measurements --------------------------------------------------------------------------
    def predict_blobs(self, camera: int, t_s: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(uv (n, 2), S (n, 2, 2), depth (n,))`` of every marker in ``camera`` at ``t_s``
        (default: the filter's time): the predicted pixels and their innovation covariances
        ``H_j P H_j^T + sigma_px^2 I`` (``fusion.association.associate`` takes them)."""
        s = self._need() if t_s is None else self._advanced(t_s)
        return _k.body_gating(self._cams, int(camera), self.markers_X, s.p, s.R, np.ascontiguousarray(s.P[:6, :6]),
                              self.sigma_px)

    def correct(self, t_s: float, observations: Sequence[tuple[int, np.ndarray, np.ndarray]]) -> Correction:
        """Predict to ``t_s`` and correct with associated blobs ``[(camera, uv (k, 2), marker_idx (k,))]``
        (any cameras, any subset of markers; an empty list only predicts)."""
        self.predict(t_s)
        s = self._s
        obs = [(int(c), np.asarray(u, dtype=float).reshape(-1, 2), np.asarray(j, dtype=int).reshape(-1))
               for c, u, j in observations]
        for c, u, j in obs:
            if not 0 <= c < len(self.cameras):
                raise ValueError(f"camera {c} not in the rig ({len(self.cameras)} cameras)")
            if len(u) != len(j):
                raise ValueError(f"camera {c}: {len(u)} blobs but {len(j)} marker indices")
            if len(j) and (j.min() < 0 or j.max() >= len(self.markers_X)):
                raise ValueError(f"camera {c}: marker index out of range 0..{len(self.markers_X) - 1}")
        obs = [o for o in obs if len(o[2])]
        n_used = sum(len(o[2]) for o in obs)
        if n_used == 0:
            self._last = Correction(0, float("nan"), 0, float("nan"), float("nan"))
            return self._last
        z = np.concatenate([u.reshape(-1) for _, u, _ in obs])
        cam_of = np.concatenate([np.full(len(j), c, dtype=np.int64) for c, _, j in obs])
        idx = np.concatenate([j for _, _, j in obs]).astype(np.int64)
        s.p, s.R, s.v, s.w, s.P, nis, rms0, rms1 = _k.body_update(
            self._cams, self.markers_X, s.p, s.R, s.v, s.w, s.P, cam_of, z, idx, self.sigma_px, self.iterations)
        self._last = Correction(n_used, nis, 2 * n_used, rms0, rms1)
        return self._last


def pose_error(p_true, q_true, p_hat, q_hat) -> np.ndarray:
    """``[dp_C, dtheta_C]`` of the truth relative to an estimate (``R_true = Exp(dtheta) R_hat``)."""
    R = so3.quat_to_rot(q_true) @ so3.quat_to_rot(q_hat).T
    return np.r_[np.asarray(p_true, dtype=float) - p_hat, so3.log(R)]


__all__ = ["BodyFilter", "BodyEstimate", "Correction", "MotionModel", "MODELS", "transition", "transition_van_loan",
           "measurement",
           "pose_error"]
