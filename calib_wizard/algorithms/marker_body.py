"""Marker-body transform ``(q_MB, d_B)`` of a Sensor Unit (thesis 4.4.1.1, 4.4.2, 5.4.4.2).

Model (rig convention)::

    m_B = R_MB m_M + d_B                     markers in body (IMU) axes
    R_MC = R_BC R_MB,  r_C = p_C + R_BC d_B  the optical tracker's marker-frame pose (r_C, q_MC)
    f_B = R_BC^T (p_C'' - g_C),  w_B          what the calibrated IMU measures

(a) ROTATION FROM RIEKF BIAS ESTIMATES (thesis 4.4.2). A filter running with a
wrong rotation ``R^_MB = E R_MB`` settles, at rest, on the orientation
``R^_BC = R_MC R^_MB^T = R_BC E^T`` (the optics fit the markers) and on the
accelerometer bias that makes the velocity stationary,
``R^_BC (a_m - b^) + g_C = 0``. With ``f = a_m - b_true`` (the true specific
force) this gives ``a_m - b^ = E f`` for every static orientation. The thesis
linearises it (eq. 4.85: ``2 [a_m - b^]x dq_E = b^ - b``, ``dq_E`` the vector
part of ``q_E``) and solves the stacked system by SVD; we solve the exact
relation instead, Wahba's problem ``min sum |E f_i - (a_m,i - b^_i)|^2`` by SVD
(no small-angle assumption; the linearised form is kept as ``linearized=True``
and agrees for small errors). Then ``R_MB = E^T R^_MB``. Each orientation gives
two equations (rotation about gravity is invisible): at least two orientations
whose gravity directions differ.

(a') ROTATION FROM STATIC OPTICAL POSES, NO FILTER (better than the thesis):
the same physics without running a filter: ``f_B,i = -R_MB R_MC,i^T g_C``, a
joint least squares for ``R_MB`` and ``g_C`` (gravity in C comes out too,
free of the marker-body error that :mod:`gravity` inherits). Needs three or
more orientations turned about at least two axes.

(b) TRANSLATION FROM MOTION (thesis 5.4.4.2). The thesis differentiates the
optical pose twice and solves ``([w]x^2 + [w']x) d = -a + R_MB R_MC^T (r'' - g)``
per frame. Double differentiation of 50 Hz optical positions amplifies their
noise badly; we integrate the same equation against a triangular kernel
instead, which turns it into second divided differences: for camera frames
``t- < t0 < t+`` (``h1 = t0 - t-``, ``h2 = t+ - t0``) and any signal ``x``,
``D[x] = (x(t+) - x(t0)) / h2 - (x(t0) - x(t-)) / h1 = int k(s) x''(s) ds``. With
``p = r - R_MC R_MB^T d``::

    D[r] - D[R_MC] R_MB^T d - g (h1 + h2) / 2 = R_MC(t0) R_MB^T R_g(t0)^T D[I2]

where ``R_g`` is the gyro-integrated orientation (body to an arbitrary frame W,
only relative rotations within a window matter) and ``I2`` the double integral
of ``R_g f_B`` over IMU samples (exact for piecewise-linear samples). Linear in
``d`` (and in ``g_C``, estimated by default so that a gravity error is not
absorbed by ``d``). No smoothing filter, no mismatch of filter responses.
The optical orientation is the noisiest input (~0.4 deg per frame for the
thesis markers at 0.9 m: depth noise over a 15 cm marker spread), so near
each window we write ``R_BC(t) = R_WC R_g(t)`` and take ``R_WC`` as the
rotation nearest to the mean of ``R_MC,j R_MB^T R_g,j^T`` over ``smooth_s``
(the gyro carries the orientation between frames); what is used is then
``D[R_BC] d = R_WC D[R_g] d`` and ``R_WC D[I2]``.

(c) BATCH NONLINEAR LEAST SQUARES for the whole transform (better than the
thesis, which reports that the state-augmented filter of Mirzaei and
Roumeliotis did not converge): ``scipy.optimize.least_squares`` over
``(R_MB, d_B, g_C)`` on a free-hand motion, with two residual groups per
window: the ROTATION residual ``log(dR_M^T R_MB^T dR_B R_MB)`` between the
optical relative rotation and the gyro-integrated one (hand-eye), and the
POSITION residual of (b). Initialised by the closed-form hand-eye rotation
(Wahba on the rotation vectors) and (b), it converges in a few iterations;
each group is weighted by its own residual RMS (two passes).

Time: camera and IMU times are the same device clock ``t_s``; a constant
camera latency is not modelled (it would bias ``d``; calibrate it first).
Gyro and accelerometer samples must be calibrated (:mod:`accel`, :mod:`gyro`).

Lazy imports (deliberate, start time): OpenCV, scipy and allantools are imported by the function
that uses them (the console imports the wizards without calibrating).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_wizard.algorithms._common import (
    CalibrationError,
    as_array,
    as_vector,
    clean,
    kabsch,
    listify,
    unit_rows,
)
from fusion import so3


# ----------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class MarkerBodyRotation:
    q_MB_wxyz: np.ndarray
    correction_deg: float  # angle between the rotation used / initial and the result
    residual_rms_m_s2: float
    std_deg: float
    n_orientations: int
    method: str
    g_C_m_s2: np.ndarray | None = None  # from rotation_from_static_poses
    unit_index: int = 0

    def to_fields(self) -> dict:
        return {f"sensor_units[{self.unit_index}].q_MB_wxyz": listify(self.q_MB_wxyz)}

    def gravity_fields(self) -> dict:
        return {} if self.g_C_m_s2 is None else {"gravity_C_m_s2": listify(self.g_C_m_s2)}

    def quality(self) -> dict:
        return clean({"correction_deg": self.correction_deg, "residual_rms_m_s2": self.residual_rms_m_s2,
                "std_deg": self.std_deg, "n_orientations": self.n_orientations, "method": self.method})


@dataclass(frozen=True)
class MarkerBodyTranslation:
    d_B_m: np.ndarray
    std_d_m: np.ndarray  # (3,)
    g_C_m_s2: np.ndarray  # estimated (or the one given)
    residual_rms_m_s: float
    n_windows: int
    unit_index: int = 0

    def to_fields(self) -> dict:
        return {f"sensor_units[{self.unit_index}].d_B_m": listify(self.d_B_m)}

    def quality(self) -> dict:
        return clean({"std_d_m_max": float(self.std_d_m.max()), "residual_rms_m_s": self.residual_rms_m_s,
                "n_windows": self.n_windows, "g_norm_m_s2": float(np.linalg.norm(self.g_C_m_s2))})


@dataclass(frozen=True)
class MarkerBodyTransform:
    q_MB_wxyz: np.ndarray
    d_B_m: np.ndarray
    g_C_m_s2: np.ndarray
    std_rot_deg: float
    std_d_m: np.ndarray
    rot_residual_rms_rad: float
    pos_residual_rms_m_s: float
    n_windows: int
    iterations: int
    unit_index: int = 0

    def to_fields(self) -> dict:
        i = self.unit_index
        return {f"sensor_units[{i}].q_MB_wxyz": listify(self.q_MB_wxyz),
                f"sensor_units[{i}].d_B_m": listify(self.d_B_m)}

    def quality(self) -> dict:
        return clean({"std_rot_deg": self.std_rot_deg, "std_d_m_max": float(self.std_d_m.max()),
                "rot_residual_rms_rad": self.rot_residual_rms_rad, "pos_residual_rms_m_s": self.pos_residual_rms_m_s,
                "n_windows": self.n_windows, "iterations": self.iterations})


# ----------------------------------------------------------------------------------------------
# (a) rotation from filter bias estimates, (a') from static optical poses


def _check_two_directions(f: np.ndarray, min_angle_deg: float) -> None:
    U = unit_rows(f)
    ev = np.linalg.eigvalsh(U.T @ U / len(U))
    need = (1.0 - np.cos(np.radians(min_angle_deg))) / 2.0  # 2nd eigenvalue of two directions min_angle apart
    if len(U) < 2 or ev[1] < need:
        raise CalibrationError(
            f"orientations too similar: the gravity directions in the body differ by less than ~{min_angle_deg:g} "
            "deg, and rotation about gravity is unobservable; hold the unit in at least two (better 6+) clearly "
            "different orientations")


def rotation_from_bias_estimates(
    a_m_B_m_s2: np.ndarray,
    ba_hat_B_m_s2: np.ndarray,
    q_MB_used_wxyz: np.ndarray,
    *,
    ba_true_B_m_s2: np.ndarray | None = None,
    linearized: bool = False,
    unit_index: int = 0,
    min_angle_deg: float = 20.0,
) -> MarkerBodyRotation:
    """Thesis 4.4.2: ``q_MB`` from per-orientation means of the accelerometer input ``a_m`` fed to an RIEKF
    running with ``q_MB_used``, and of its bias estimate ``b^`` (``(N, 3)`` each).

    ``ba_true_B_m_s2`` is the bias still inside ``a_m`` (zero, the default, when
    the filter is fed calibrated measurements, as in the thesis).
    """
    am = as_array(a_m_B_m_s2, (3,), "a_m_B_m_s2")
    bh = as_array(ba_hat_B_m_s2, (3,), "ba_hat_B_m_s2")
    if len(am) != len(bh):
        raise CalibrationError(f"{len(am)} accelerometer means but {len(bh)} bias estimates")
    q_used = so3.quat_normalize(as_vector(q_MB_used_wxyz, 4, "q_MB_used_wxyz"))
    bt = np.zeros(3) if ba_true_B_m_s2 is None else as_vector(ba_true_B_m_s2, 3, "ba_true_B_m_s2")
    f = am - bt  # true specific force
    g = am - bh  # what the filter believes
    _check_two_directions(f, min_angle_deg)
    if linearized:
        # thesis 4.85: 2 [a_m - b^]x dq_E = b^ - b, stacked, least squares
        A = 2.0 * np.vstack([so3.skew(gi) for gi in g])
        dq, *_ = np.linalg.lstsq(A, (bh - bt).reshape(-1), rcond=None)
        q_E = so3.quat_normalize(np.r_[1.0, dq])
        E = so3.quat_to_rot(q_E)
        method = "bias estimates, linearised (thesis 4.85)"
    else:
        E = kabsch(f, g)
        method = "bias estimates, exact (Wahba)"
    R_MB = E.T @ so3.quat_to_rot(q_used)
    q = so3.rot_to_quat(R_MB)
    r = g - f @ E.T
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    gn = float(np.mean(np.linalg.norm(f, axis=1)))
    std = float(np.degrees(rms / gn / np.sqrt(max(len(f) - 1, 1))))
    return MarkerBodyRotation(q, float(np.degrees(so3.angle_between(q, q_used))), rms, std, len(f), method,
                              None, unit_index)


def rotation_from_static_poses(
    q_MC_wxyz: np.ndarray,
    f_B_m_s2: np.ndarray,
    *,
    g_C_initial: np.ndarray | None = None,
    q_MB_initial_wxyz: np.ndarray | None = None,
    f_sem_m_s2: float | None = None,
    unit_index: int = 0,
    max_std_deg: float = 0.5,
) -> MarkerBodyRotation:
    """``q_MB`` and ``g_C`` jointly from static intervals: optical marker orientations ``q_MC`` ``(N, 4)``
    and calibrated accelerometer means ``f_B`` ``(N, 3)`` (``f_B,i = -R_MB R_MC,i^T g_C``)."""
    from scipy.optimize import least_squares

    q = as_array(q_MC_wxyz, (4,), "q_MC_wxyz")
    f = as_array(f_B_m_s2, (3,), "f_B_m_s2")
    if len(q) != len(f):
        raise CalibrationError(f"{len(q)} orientations but {len(f)} accelerometer means")
    if len(q) < 3:
        raise CalibrationError(f"too few static orientations: {len(q)}, need at least 3 (better 6+) turned about "
                               "two or more axes")
    R_MC = so3.quat_to_rot_batch(q / np.linalg.norm(q, axis=1, keepdims=True))
    g0 = np.array([0.0, 9.81, 0.0]) if g_C_initial is None else as_vector(g_C_initial, 3, "g_C_initial")
    if q_MB_initial_wxyz is None:
        v_M = -np.einsum("nji,j->ni", R_MC, g0)  # -R_MC^T g0
        R0 = kabsch(v_M, f)
    else:
        R0 = so3.quat_to_rot(so3.quat_normalize(as_vector(q_MB_initial_wxyz, 4, "q_MB_initial_wxyz")))

    def resid(x):
        R = so3.exp(x[:3]) @ R0
        v_M = -np.einsum("nji,j->ni", R_MC, x[3:])
        return (f - v_M @ R.T).reshape(-1)

    sol = least_squares(resid, np.r_[np.zeros(3), g0], method="lm", x_scale=np.r_[np.ones(3) * 0.01, np.ones(3)])
    R_MB = so3.exp(sol.x[:3]) @ R0
    r = sol.fun.reshape(-1, 3)
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    dof = 3 * len(f) - 6
    s = max(rms * np.sqrt(3 * len(f) / max(dof, 1)), f_sem_m_s2 or 1e-3)
    JtJ = sol.jac.T @ sol.jac
    w = np.linalg.eigvalsh(JtJ)
    if w[0] <= 1e-12 * w[-1]:
        raise CalibrationError("orientations do not determine the marker-body rotation and gravity together: turn "
                               "the unit about at least two different axes")
    cov = s * s * np.linalg.inv(JtJ)
    std = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
    if std > max_std_deg:
        raise CalibrationError(f"orientations too similar: marker-body rotation uncertain by {std:.2f} deg "
                               f"(> {max_std_deg:g}); turn the unit about at least two different axes")
    qr = so3.rot_to_quat(R_MB)
    return MarkerBodyRotation(qr, float(np.degrees(so3.angle_between(qr, so3.rot_to_quat(R0)))), rms, std, len(f),
                              "static optical poses, joint with gravity", sol.x[3:].copy(), unit_index)


# ----------------------------------------------------------------------------------------------
# shared preprocessing of a free-hand recording


@dataclass(frozen=True)
class _Windows:
    """Per window k (camera frames a < c < b): everything the residuals need."""

    D_r: np.ndarray  # (K, 3) divided difference of the marker origin (C)
    D_Rg: np.ndarray  # (K, 3, 3) divided difference of the gyro attitude R_g (B -> W)
    D_I: np.ndarray  # (K, 3) divided difference of the double integral of R_g f_B (W)
    hsum: np.ndarray  # (K,) (h1 + h2) / 2
    dR_M: np.ndarray  # (K, 3, 3) optical relative rotation centre -> b (in M)
    dR_B: np.ndarray  # (K, 3, 3) gyro relative rotation centre -> b (in B)
    kron_sum: np.ndarray  # (K, 9, 9) sum over the smoothing span of kron(R_MC,j, R_g,j)

    def R_WC(self, R_MB: np.ndarray) -> np.ndarray:
        """``(K, 3, 3)``: ``W -> C`` per window, the rotation nearest to the mean of
        ``R_MC,j R_MB^T R_g,j^T`` over the smoothing span (``vec(A X B^T) = kron(A, B) vec(X)``,
        row-major). Replaces the noisy optical orientation (~0.4 deg per frame) by an average over
        tens of frames carried by the gyro."""
        M = (self.kron_sum @ R_MB.T.reshape(9)).reshape(-1, 3, 3)
        U, _, Vt = np.linalg.svd(M)
        D = np.ones((len(M), 3))
        D[:, 2] = np.sign(np.linalg.det(U @ Vt))
        return (U * D[:, None, :]) @ Vt


def _integrate_imu(t: np.ndarray, w: np.ndarray, f: np.ndarray):
    n = len(t)
    dt = np.diff(t)
    Rg = np.empty((n, 3, 3))
    Rg[0] = np.eye(3)
    for i in range(n - 1):
        Rg[i + 1] = Rg[i] @ so3.exp(0.5 * (w[i] + w[i + 1]) * dt[i])
    F = np.einsum("nij,nj->ni", Rg, f)
    I1 = np.zeros((n, 3))
    I2 = np.zeros((n, 3))
    I1[1:] = np.cumsum(0.5 * (F[:-1] + F[1:]) * dt[:, None], axis=0)
    inc = I1[:-1] * dt[:, None] + (2.0 * F[:-1] + F[1:]) * (dt[:, None] ** 2) / 6.0
    I2[1:] = np.cumsum(inc, axis=0)
    return Rg, I1, I2


def _windows(t_cam, r_C, q_MC, t_imu, w_B, f_B, h_s: float, smooth_s: float) -> _Windows:
    from scipy.interpolate import CubicHermiteSpline
    from scipy.spatial.transform import Rotation, Slerp

    t_cam = np.asarray(t_cam, dtype=float)
    t_imu = np.asarray(t_imu, dtype=float)
    if np.any(np.diff(t_cam) <= 0) or np.any(np.diff(t_imu) <= 0):
        raise CalibrationError("camera and IMU times must be strictly increasing")
    t0 = t_imu[0]  # work relative to the first IMU sample (device times are large)
    ti, tc = t_imu - t0, t_cam - t0
    keep = (tc >= ti[0]) & (tc <= ti[-1])  # camera frames the IMU covers
    tc, r_C, q_MC = tc[keep], r_C[keep], q_MC[keep]
    if len(tc) < 20:
        raise CalibrationError(f"the IMU covers only {len(tc)} camera frames")
    Rg, I1, I2 = _integrate_imu(ti, w_B, f_B)
    spline = CubicHermiteSpline(ti, I2, I1, axis=0)
    slerp = Slerp(ti, Rotation.from_matrix(Rg))
    dtc = float(np.median(np.diff(tc)))
    m = max(1, int(round(h_s / dtc)))
    R_MC = so3.quat_to_rot_batch(q_MC / np.linalg.norm(q_MC, axis=1, keepdims=True))
    I2c = spline(tc)
    Rgc = slerp(tc).as_matrix()
    k = np.arange(m, len(tc) - m)
    a, b = k - m, k + m
    h1, h2 = tc[k] - tc[a], tc[b] - tc[k]
    regular = (np.abs(h1 - m * dtc) < 0.5 * dtc) & (np.abs(h2 - m * dtc) < 0.5 * dtc)  # no dropped frames
    k, a, b, h1, h2 = (x[regular] for x in (k, a, b, h1, h2))
    if len(k) < 20:
        raise CalibrationError(f"too few usable camera windows: {len(k)} (frames without gaps are needed)")

    def D(x):
        return ((x[b] - x[k]).T / h2).T - ((x[k] - x[a]).T / h1).T

    kr = np.einsum("nij,nkl->nikjl", R_MC, Rgc).reshape(-1, 9, 9)  # kron(R_MC,j, R_g,j)
    csum = np.concatenate([np.zeros((1, 9, 9)), np.cumsum(kr, axis=0)])
    s = max(1, int(round(0.5 * smooth_s / dtc)))
    lo = np.searchsorted(tc, tc[k] - s * dtc - 0.5 * dtc)
    hi = np.searchsorted(tc, tc[k] + s * dtc + 0.5 * dtc)
    return _Windows(
        D_r=D(r_C), D_Rg=D(Rgc), D_I=D(I2c), hsum=0.5 * (h1 + h2),
        dR_M=np.einsum("nji,njk->nik", R_MC[k], R_MC[b]),
        dR_B=np.einsum("nji,njk->nik", Rgc[k], Rgc[b]),
        kron_sum=csum[hi] - csum[lo],
    )


def _inputs(t_cam_s, r_M_C_m, q_MC_wxyz, t_imu_s, gyro_B_rad_s, accel_B_m_s2):
    t_cam = as_array(t_cam_s, (), "t_cam_s")
    r = as_array(r_M_C_m, (3,), "r_M_C_m")
    q = as_array(q_MC_wxyz, (4,), "q_MC_wxyz")
    t_imu = as_array(t_imu_s, (), "t_imu_s")
    w = as_array(gyro_B_rad_s, (3,), "gyro_B_rad_s")
    f = as_array(accel_B_m_s2, (3,), "accel_B_m_s2")
    if not (len(t_cam) == len(r) == len(q)):
        raise CalibrationError("t_cam_s, r_M_C_m and q_MC_wxyz must have one row per camera frame")
    if not (len(t_imu) == len(w) == len(f)):
        raise CalibrationError("t_imu_s, gyro_B_rad_s and accel_B_m_s2 must have one row per IMU sample")
    # consistent quaternion signs (the optical tracker may flip them)
    q = q.copy()
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return t_cam, r, q, t_imu, w, f


def _position_system(W: _Windows, R_MB: np.ndarray):
    """Rows ``A [d; g] = y`` of the position relation (module docstring, (b)), with
    ``R_BC(t) = R_WC R_g(t)`` near each window: ``D[r] - R_WC (D[R_g] d + D[I2]) - g (h1 + h2)/2 = 0``."""
    K = len(W.hsum)
    R_WC = W.R_WC(R_MB)
    A = np.zeros((K, 3, 6))
    A[:, :, :3] = R_WC @ W.D_Rg
    A[:, :, 3:] = W.hsum[:, None, None] * np.eye(3)
    y = W.D_r - np.einsum("nij,nj->ni", R_WC, W.D_I)
    return A, y


# ----------------------------------------------------------------------------------------------
# (b) translation by linear least squares


def translation_from_motion(
    t_cam_s: np.ndarray,
    r_M_C_m: np.ndarray,
    q_MC_wxyz: np.ndarray,
    t_imu_s: np.ndarray,
    gyro_B_rad_s: np.ndarray,
    accel_B_m_s2: np.ndarray,
    q_MB_wxyz: np.ndarray,
    *,
    g_C_m_s2: np.ndarray | None = None,
    estimate_gravity: bool = True,
    h_s: float = 0.1,
    smooth_s: float = 1.0,
    unit_index: int = 0,
    max_std_m: float = 3e-3,
) -> MarkerBodyTranslation:
    """Thesis 5.4.4.2: ``d_B`` given ``q_MB`` from a free-hand motion (optical marker-frame poses
    ``r_M_C_m``, ``q_MC`` at ``t_cam_s``; calibrated IMU at ``t_imu_s``), linear least squares.

    ``h_s`` is the half width of the second differences. Refuses a motion
    whose rotation does not determine ``d`` to ``max_std_m``.
    """
    t_cam, r, q, t_imu, w, f = _inputs(t_cam_s, r_M_C_m, q_MC_wxyz, t_imu_s, gyro_B_rad_s, accel_B_m_s2)
    R_MB = so3.quat_to_rot(so3.quat_normalize(as_vector(q_MB_wxyz, 4, "q_MB_wxyz")))
    if not estimate_gravity and g_C_m_s2 is None:
        raise CalibrationError("give g_C_m_s2 or estimate_gravity=True")
    W = _windows(t_cam, r, q, t_imu, w, f, h_s, smooth_s)
    A, y = _position_system(W, R_MB)
    if not estimate_gravity:
        g = as_vector(g_C_m_s2, 3, "g_C_m_s2")
        y = y - A[:, :, 3:] @ g
        A = A[:, :, :3]
    A2, y2 = A.reshape(-1, A.shape[2]), y.reshape(-1)
    sol, *_ = np.linalg.lstsq(A2, y2, rcond=None)
    res = y2 - A2 @ sol
    dof = len(y2) - len(sol)
    m_overlap = max(1.0, h_s / float(np.median(np.diff(t_cam))))  # overlapping windows: inflate (heuristic)
    cov = np.linalg.pinv(A2.T @ A2) * float(res @ res) / dof * m_overlap
    std = np.sqrt(np.diag(cov)[:3])
    if not np.all(np.isfinite(std)) or std.max() > max_std_m:
        raise CalibrationError(f"the motion does not determine the marker-body translation (std {1e3 * std.max():.1f}"
                               f" mm > {1e3 * max_std_m:.1f} mm): rotate the unit briskly about all three axes")
    g = sol[3:] if estimate_gravity else as_vector(g_C_m_s2, 3, "g_C_m_s2")
    return MarkerBodyTranslation(sol[:3], std, g, float(np.sqrt(np.mean(res ** 2))), len(W.hsum), unit_index)


# ----------------------------------------------------------------------------------------------
# (c) batch nonlinear least squares for the whole transform


def hand_eye_rotation(W: _Windows) -> np.ndarray:
    """Closed form ``R_MB`` from ``log(dR_B) = R_MB log(dR_M)`` over the windows (Wahba)."""
    aM = np.array([so3.log(R) for R in W.dR_M])
    aB = np.array([so3.log(R) for R in W.dR_B])
    return kabsch(aM, aB)


def marker_body_batch(
    t_cam_s: np.ndarray,
    r_M_C_m: np.ndarray,
    q_MC_wxyz: np.ndarray,
    t_imu_s: np.ndarray,
    gyro_B_rad_s: np.ndarray,
    accel_B_m_s2: np.ndarray,
    *,
    q_MB0_wxyz: np.ndarray | None = None,
    d_B0_m: np.ndarray | None = None,
    g_C_m_s2: np.ndarray | None = None,
    estimate_gravity: bool = True,
    h_s: float = 0.1,
    smooth_s: float = 1.0,
    unit_index: int = 0,
    max_std_deg: float = 1.0,
    max_std_m: float = 3e-3,
) -> MarkerBodyTransform:
    """Whole marker-body transform from a free-hand motion by batch nonlinear least squares (module doc, (c))."""
    from scipy.optimize import least_squares

    t_cam, r, q, t_imu, w, f = _inputs(t_cam_s, r_M_C_m, q_MC_wxyz, t_imu_s, gyro_B_rad_s, accel_B_m_s2)
    W = _windows(t_cam, r, q, t_imu, w, f, h_s, smooth_s)
    aB = np.array([so3.log(R) for R in W.dR_B])
    ev = np.linalg.eigvalsh(aB.T @ aB / len(aB))
    if ev[1] < 1e-4 * max(ev[2], 1e-12) or ev[1] < (0.01) ** 2:
        raise CalibrationError("the motion turns the unit about one axis only: the marker-body rotation about "
                               "other axes is unobservable; rotate about all three axes")
    R0 = hand_eye_rotation(W) if q_MB0_wxyz is None else so3.quat_to_rot(
        so3.quat_normalize(as_vector(q_MB0_wxyz, 4, "q_MB0_wxyz")))
    if d_B0_m is None or (estimate_gravity and g_C_m_s2 is None):
        A, y = _position_system(W, R0)
        x0_dg, *_ = np.linalg.lstsq(A.reshape(-1, 6), y.reshape(-1), rcond=None)
    else:
        x0_dg = np.r_[as_vector(d_B0_m, 3, "d_B0_m"), as_vector(g_C_m_s2, 3, "g_C_m_s2")]
    d0 = x0_dg[:3] if d_B0_m is None else as_vector(d_B0_m, 3, "d_B0_m")
    g_fixed = None if estimate_gravity else as_vector(g_C_m_s2 if g_C_m_s2 is not None else x0_dg[3:], 3, "g_C_m_s2")
    g0 = x0_dg[3:] if g_C_m_s2 is None else as_vector(g_C_m_s2, 3, "g_C_m_s2")

    def unpack(x):
        R = so3.exp(x[:3]) @ R0
        g = x[6:9] if g_fixed is None else g_fixed
        return R, x[3:6], g

    def groups(x):
        R, d, g = unpack(x)
        # rotation: dR_M vs R_MB^T dR_B R_MB
        E = np.einsum("nji,njk->nik", W.dR_M, R.T @ W.dR_B @ R)
        rr = 0.5 * np.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], axis=1)
        A, y = _position_system(W, R)
        rp = y - A @ np.r_[d, g]
        return rr, rp

    x0 = np.r_[np.zeros(3), d0] if g_fixed is not None else np.r_[np.zeros(3), d0, g0]
    s_rot, s_pos = 1e-3, 1e-2
    total_nfev = 0
    for _ in range(2):  # second pass: each group weighted by its own residual RMS
        def fun(x, s_rot=s_rot, s_pos=s_pos):
            rr, rp = groups(x)
            return np.r_[rr.reshape(-1) / s_rot, rp.reshape(-1) / s_pos]

        sol = least_squares(fun, x0, method="lm", x_scale=np.r_[np.full(3, 1e-3), np.full(len(x0) - 3, 1e-3)])
        total_nfev += sol.nfev
        x0 = sol.x
        rr, rp = groups(x0)
        s_rot = max(float(np.sqrt(np.mean(rr ** 2))), 1e-9)
        s_pos = max(float(np.sqrt(np.mean(rp ** 2))), 1e-9)
    R, d, g = unpack(x0)
    J = sol.jac
    m_overlap = max(1.0, h_s / float(np.median(np.diff(t_cam))))
    cov = np.linalg.pinv(J.T @ J) * float(np.mean(sol.fun ** 2)) * m_overlap
    std_rot = float(np.degrees(np.sqrt(np.trace(cov[:3, :3]))))
    std_d = np.sqrt(np.diag(cov)[3:6])
    if std_rot > max_std_deg:
        raise CalibrationError(f"the motion does not determine the marker-body rotation (std {std_rot:.2f} deg); "
                               "rotate the unit about all three axes")
    if std_d.max() > max_std_m:
        raise CalibrationError(f"the motion does not determine the marker-body translation (std "
                               f"{1e3 * std_d.max():.1f} mm); rotate the unit briskly about all three axes")
    return MarkerBodyTransform(
        q_MB_wxyz=so3.rot_to_quat(R), d_B_m=d, g_C_m_s2=np.asarray(g, dtype=float), std_rot_deg=std_rot,
        std_d_m=std_d, rot_residual_rms_rad=s_rot, pos_residual_rms_m_s=s_pos, n_windows=len(W.hsum),
        iterations=total_nfev, unit_index=unit_index,
    )
