"""Accelerometer misalignment/scale matrix and bias (Dorveaux et al. 2009; thesis 3.3.2, eq. 3.10-3.15).

Model (thesis 3.10, rig ``imu.accel_A``, ``imu.accel_bias_m_s2``)::

    a = A @ a_raw + b          with |a| = g for every (quasi-)static sample

Iteration (thesis 3.11-3.15): with the current calibrated vectors ``y_i,k``,
solve the linear least squares ``min sum |A y_i,k + B - g y_i,k / |y_i,k||^2``
for ``(A_k, B_k)``, update ``y_i,k+1 = A_k y_i,k + B_k`` and accumulate
``A~_k = A_k A~_k-1``, ``B~_k = A_k B~_k-1 + B_k``. At the fixed point
(``A_k = I``, ``B_k = 0``) the normal equations read
``sum (|y_i| - g) u_i [y_i^T, 1] = 0`` (``u_i`` the unit direction), which are
exactly the stationarity conditions of ``sum (|A a_raw,i + b| - g)^2``: the
iteration converges to the maximum-likelihood fit of the norm constraint.

Convention (the constraint cannot see a rotation): ``|Q (A y + b)| = |A y + b|``
for any rotation ``Q``, so ``(A, b)`` and ``(Q A, Q b)`` fit the data equally.
We remove the rotation by the polar decomposition ``A = R S`` and report the
SYMMETRIC ``S`` with ``R^T b``: the calibrated frame is the one closest to the raw
sensor axes (no rotation added by the calibration). The rotation between the
accelerometer axes and the rest of the Sensor Unit is what the marker-body
calibration (thesis 4.4.2, :mod:`marker_body`) determines afterwards.
:func:`compare_calibrations` compares two calibrations after removing it.

Observability: one static orientation gives one equation (its norm); the 9
symmetric-model parameters need at least 9 distinct orientations, and the
directions must fill 3-D space (the covariance of the unit directions has
eigenvalues 1/3 for the whole sphere, 1/12 for a hemisphere, ~0 for a plane or a
narrow cone). Uncertainties come from the Jacobian of ``|S y + b| - g`` with the
a-posteriori residual variance.

Lazy imports (deliberate, start time): OpenCV, scipy and allantools are imported by the function
that uses them (the console imports the wizards without calibrating).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib_wizard.algorithms._common import (
    clean,
    CalibrationError,
    as_array,
    count_distinct_directions,
    direction_spread,
    listify,
    polar,
    unit_rows,
)

G_STANDARD = 9.80665


@dataclass(frozen=True)
class AccelCalibration:
    """``a = A @ a_raw + bias`` with ``A`` symmetric (rotation removed, see module docstring)."""

    A: np.ndarray  # (3, 3) symmetric
    bias_m_s2: np.ndarray  # (3,)
    A_dorveaux: np.ndarray  # (3, 3) as the iteration returned it (arbitrary small rotation)
    bias_dorveaux_m_s2: np.ndarray
    residual_rms_m_s2: float
    std_A: np.ndarray  # (3, 3)
    std_bias_m_s2: np.ndarray  # (3,)
    n_samples: int
    n_orientations: int
    direction_min_eig: float
    iterations: int  # Dorveaux iterations (max_iter + 1: finished by Gauss-Newton)
    g_m_s2: float

    def to_fields(self) -> dict:
        return {"imu.accel_A": listify(self.A), "imu.accel_bias_m_s2": listify(self.bias_m_s2)}

    def quality(self) -> dict:
        return clean({
            "residual_rms_m_s2": self.residual_rms_m_s2,
            "std_A_max": float(self.std_A.max()),
            "std_bias_m_s2_max": float(self.std_bias_m_s2.max()),
            "n_samples": self.n_samples,
            "n_orientations": self.n_orientations,
            "direction_min_eig": self.direction_min_eig,
            "iterations": self.iterations,
        })

    def apply(self, a_raw_m_s2: np.ndarray) -> np.ndarray:
        return np.asarray(a_raw_m_s2, dtype=float) @ self.A.T + self.bias_m_s2


def canonical(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S, R^T b)`` of ``A = R S``: the representative of ``(Q A, Q b)`` with ``A`` symmetric."""
    R, S = polar(A)
    return S, R.T @ np.asarray(b, dtype=float)


def compare_calibrations(A1: np.ndarray, b1: np.ndarray, A2: np.ndarray, b2: np.ndarray) -> tuple[float, float]:
    """``(max |S1 - S2|, |b1' - b2'|)`` after removing the unobservable rotation of each."""
    S1, c1 = canonical(A1, b1)
    S2, c2 = canonical(A2, b2)
    return float(np.abs(S1 - S2).max()), float(np.linalg.norm(c1 - c2))


def _dorveaux(y0: np.ndarray, g: float, max_iter: int, tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Thesis 3.11-3.15: iterated linear least squares, returns ``(A~, B~, iterations)``
    (``iterations == max_iter + 1`` when not converged to ``tol``)."""
    A_t, B_t = np.eye(3), np.zeros(3)
    y = y0.copy()
    X = np.empty((len(y), 4))
    X[:, 3] = 1.0
    for k in range(1, max_iter + 1):
        target = g * y / np.linalg.norm(y, axis=1, keepdims=True)  # 3.11
        X[:, :3] = y
        sol, *_ = np.linalg.lstsq(X, target, rcond=None)  # rows of [A_k | B_k] per output axis
        A_k, B_k = sol[:3].T, sol[3]
        y = y @ A_k.T + B_k  # 3.12
        A_t, B_t = A_k @ A_t, A_k @ B_t + B_k  # 3.14, 3.15
        if np.abs(A_k - np.eye(3)).max() < tol and np.abs(B_k).max() < tol * g:
            return A_t, B_t, k
    return A_t, B_t, max_iter + 1


_SYM = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]


def _jacobian(S: np.ndarray, b: np.ndarray, y: np.ndarray) -> np.ndarray:
    """d(|S y + b|)/d[S00, S11, S22, S01, S02, S12, b0, b1, b2]."""
    a = y @ S.T + b
    u = a / np.linalg.norm(a, axis=1, keepdims=True)
    J = np.empty((len(y), 9))
    for c, (j, k) in enumerate(_SYM):
        J[:, c] = u[:, j] * y[:, k] + (u[:, k] * y[:, j] if j != k else 0.0)
    J[:, 6:] = u
    return J


def fit_condition(a_raw_m_s2: np.ndarray, g_m_s2: float = 9.81) -> float:
    """Condition number of the normal matrix of the fit (``J^T J`` of ``|S y + b|`` w.r.t. the nine
    parameters) at the nominal calibration ``S = (g / median |y|) I``, ``b = 0``: what
    :func:`calibrate_accelerometer` refuses above 1e12 at its solution, available before the fit (a
    wizard's "enough data" check). ``inf`` for fewer than nine samples."""
    y = np.asarray(a_raw_m_s2, dtype=float).reshape(-1, 3)
    if len(y) < 9:
        return float("inf")
    S = (g_m_s2 / float(np.median(np.linalg.norm(y, axis=1)))) * np.eye(3)
    J = _jacobian(S, np.zeros(3), y)
    return float(np.linalg.cond(J.T @ J))


def calibrate_accelerometer(
    a_raw_m_s2: np.ndarray,
    *,
    g_m_s2: float = 9.81,
    min_orientations: int = 9,
    distinct_angle_deg: float = 10.0,
    min_direction_eig: float = 0.04,
    max_iter: int = 300,
    tol: float = 1e-12,
    max_std_A: float = 5e-3,
    max_std_bias_m_s2: float = 0.02,
) -> AccelCalibration:
    """Dorveaux et al. 2009 on static means or quasi-static samples ``(N, 3)`` of raw acceleration.

    ``a_raw_m_s2`` is ``accel_lsb_m_s2 * counts`` (uncalibrated), one row per
    static interval mean (preferred: :func:`static_detect.detect_static_intervals`)
    or per quasi-static sample. ``g_m_s2`` is the local gravity the calibrated
    norm is scaled to. Refuses fewer than ``min_orientations`` distinct
    directions (``distinct_angle_deg`` apart) or directions that do not fill
    3-D space (smallest eigenvalue of their covariance < ``min_direction_eig``),
    and results whose standard deviation exceeds ``max_std_A`` / ``max_std_bias_m_s2``.
    """
    y = as_array(a_raw_m_s2, (3,), "a_raw_m_s2")
    if not g_m_s2 > 0:
        raise CalibrationError("g_m_s2 must be positive")
    U = unit_rows(y)
    n_dist = count_distinct_directions(U, distinct_angle_deg)
    if n_dist < min_orientations:
        raise CalibrationError(
            f"too few orientations: {n_dist} distinct (>= {distinct_angle_deg:g} deg apart), need at least "
            f"{min_orientations}; turn the unit to more orientations (ideally all over the sphere)")
    eig, _ = direction_spread(U)
    if eig < min_direction_eig:
        raise CalibrationError(
            f"orientations do not span enough directions (smallest eigenvalue of the direction "
            f"covariance {eig:.3f} < {min_direction_eig:g}; 1/3 for the whole sphere): the gravity directions "
            "lie in a plane or a narrow cone, so scale and bias along the missing direction are not separable")
    A_d, b_d, iters = _dorveaux(y, g_m_s2, max_iter, tol)
    S, b = canonical(A_d, b_d)
    if iters > max_iter:
        # The iteration converges linearly, slowly when the orientations determine the parameters
        # weakly; its fixed point is the least-squares optimum of |S y + b| - g (module docstring),
        # so finish there with Gauss-Newton (Levenberg-Marquardt) from where it got to.
        from scipy.optimize import least_squares

        def fun(x):
            Sx = np.zeros((3, 3))
            for c, (j, k) in enumerate(_SYM):
                Sx[j, k] = Sx[k, j] = x[c]
            return np.linalg.norm(y @ Sx.T + x[6:], axis=1) - g_m_s2

        x0 = np.r_[[S[j, k] for j, k in _SYM], b]
        sol = least_squares(fun, x0, method="lm", xtol=1e-15, ftol=1e-15, max_nfev=2000)
        if not sol.success:
            raise CalibrationError("the accelerometer fit did not converge (samples are probably not static)")
        for c, (j, k) in enumerate(_SYM):
            S[j, k] = S[k, j] = sol.x[c]
        b = sol.x[6:].copy()
    r = np.linalg.norm(y @ S.T + b, axis=1) - g_m_s2
    dof = len(y) - 9
    rms = float(np.sqrt(np.mean(r * r)))
    J = _jacobian(S, b, y)
    JtJ = J.T @ J
    if np.linalg.cond(JtJ) > 1e12 or dof <= 0:
        raise CalibrationError("the accelerometer parameters are not determined by these orientations")
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(JtJ)
    sd = np.sqrt(np.diag(cov))
    std_A = np.zeros((3, 3))
    for c, (j, k) in enumerate(_SYM):
        std_A[j, k] = std_A[k, j] = sd[c]
    if std_A.max() > max_std_A or sd[6:].max() > max_std_bias_m_s2:
        raise CalibrationError(
            f"these orientations do not determine the accelerometer calibration (std of A {std_A.max():.1e}, of the "
            f"bias {1e3 * sd[6:].max():.0f} mm/s^2): hold more, and more different, orientations")
    return AccelCalibration(
        A=S, bias_m_s2=b, A_dorveaux=A_d, bias_dorveaux_m_s2=b_d, residual_rms_m_s2=rms,
        std_A=std_A, std_bias_m_s2=sd[6:], n_samples=len(y), n_orientations=n_dist,
        direction_min_eig=eig, iterations=iters, g_m_s2=float(g_m_s2),
    )
