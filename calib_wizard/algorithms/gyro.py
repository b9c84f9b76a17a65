"""Gyroscope constant bias and g-dependent bias from static orientations (thesis 5.4.3).

Model while static (rig convention ``w = w_raw - bias - G @ a``)::

    w_raw_i = bias + G @ a_i + w_earth_B,i          (thesis: B_g a_i + w_b = w_i)

with ``w_raw_i`` the gyro mean and ``a_i`` the CALIBRATED accelerometer mean of
static interval ``i`` (thesis: 10 s per orientation). Stacked per output axis
``j``: ``[a_i^T, 1] [G_j; bias_j] = w_raw_ij`` -- a linear least squares with
four unknowns per axis (the thesis writes the same system for all 12 at once).
The earth rate (7.3e-5 rad/s, about a third of the bias target) is neglected
unless the caller gives it per interval in body axes (``earth_rate_B_rad_s``).

``G`` needs accelerometer means that span 3-D around their mean (at least 4,
we ask for 6, distinct orientations whose gravity directions are not
coplanar). With fewer, the fit falls back to the bias alone, with ``G`` held
at ``G_assumed`` (zero by default), and says so in ``notes``; both fields are
written so that the rig stays consistent.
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
    unit_rows,
)


@dataclass(frozen=True)
class GyroCalibration:
    bias_rad_s: np.ndarray  # (3,)
    G_rad_s_per_m_s2: np.ndarray  # (3, 3)
    g_sensitivity_estimated: bool
    std_bias_rad_s: np.ndarray  # (3,)
    std_G: np.ndarray  # (3, 3), zeros when not estimated
    residual_rms_rad_s: float
    n_intervals: int
    n_orientations: int
    notes: tuple[str, ...] = ()

    def to_fields(self) -> dict:
        return {
            "imu.gyro_bias_rad_s": listify(self.bias_rad_s),
            "imu.gyro_g_sensitivity_rad_s_per_m_s2": listify(self.G_rad_s_per_m_s2),
        }

    def quality(self) -> dict:
        return clean({
            "residual_rms_rad_s": self.residual_rms_rad_s,
            "std_bias_rad_s_max": float(self.std_bias_rad_s.max()),
            "std_G_max": float(self.std_G.max()),
            "g_sensitivity_estimated": self.g_sensitivity_estimated,
            "n_intervals": self.n_intervals,
            "n_orientations": self.n_orientations,
            "notes": list(self.notes),
        })


def calibrate_gyro(
    gyro_raw_means_rad_s: np.ndarray,
    accel_means_m_s2: np.ndarray,
    *,
    gyro_sem_rad_s: np.ndarray | None = None,
    estimate_g_sensitivity: bool = True,
    G_assumed: np.ndarray | None = None,
    earth_rate_B_rad_s: np.ndarray | None = None,
    min_orientations_G: int = 6,
    distinct_angle_deg: float = 20.0,
    min_direction_eig: float = 0.04,
) -> GyroCalibration:
    """Bias (and ``G``) from per-interval gyro means (raw, rad/s) and calibrated accelerometer means.

    ``gyro_sem_rad_s`` (per interval, per axis) weights the fit and gives the
    uncertainties; without it the residual scatter does (or, for a bias-only
    fit of a single interval, nothing: std is reported as NaN).
    """
    w = as_array(gyro_raw_means_rad_s, (3,), "gyro_raw_means_rad_s", min_rows=1)
    a = as_array(accel_means_m_s2, (3,), "accel_means_m_s2")
    if len(a) != len(w):
        raise CalibrationError(f"{len(w)} gyro means but {len(a)} accelerometer means")
    if earth_rate_B_rad_s is not None:
        w = w - as_array(earth_rate_B_rad_s, (3,), "earth_rate_B_rad_s")
    if gyro_sem_rad_s is not None:
        sem = as_array(gyro_sem_rad_s, (3,), "gyro_sem_rad_s")
        if len(sem) != len(w) or np.any(sem <= 0):
            raise CalibrationError("gyro_sem_rad_s must be positive, one row per interval")
    else:
        sem = None
    G0 = np.zeros((3, 3)) if G_assumed is None else np.asarray(G_assumed, dtype=float).reshape(3, 3)
    U = unit_rows(a)
    n_orient = count_distinct_directions(U, distinct_angle_deg)
    eig, _ = direction_spread(U)
    notes: list[str] = []
    use_G = estimate_g_sensitivity
    if use_G and (n_orient < min_orientations_G or eig < min_direction_eig):
        use_G = False
        notes.append(
            f"g-dependent bias not estimated: {n_orient} distinct orientations (need {min_orientations_G}) and "
            f"direction spread {eig:.3f} (need {min_direction_eig:g}); fitted the constant bias only with G held "
            "at its assumed value")
    n = len(w)
    W = np.ones((n, 3)) if sem is None else 1.0 / sem
    bias = np.empty(3)
    G = G0.copy()
    std_b = np.empty(3)
    std_G = np.zeros((3, 3))
    resid = np.empty((n, 3))
    for j in range(3):
        if use_G:
            X = np.c_[a, np.ones(n)]
            y = w[:, j]
        else:
            X = np.ones((n, 1))
            y = w[:, j] - a @ G0[j]
        Xw, yw = X * W[:, j:j + 1], y * W[:, j]
        sol, *_ = np.linalg.lstsq(Xw, yw, rcond=None)
        r = y - X @ sol
        resid[:, j] = r
        cov_unit = np.linalg.inv(Xw.T @ Xw)
        dof = n - X.shape[1]
        if sem is not None:
            cov = cov_unit  # weights are 1/sigma: covariance is (X^T W^2 X)^-1
        elif dof > 0:
            cov = cov_unit * float(r @ r) / dof
        else:
            cov = np.full_like(cov_unit, np.nan)
        if use_G:
            G[j] = sol[:3]
            bias[j] = sol[3]
            std_G[j] = np.sqrt(np.diag(cov)[:3])
            std_b[j] = np.sqrt(cov[3, 3])
        else:
            bias[j] = sol[0]
            std_b[j] = np.sqrt(cov[0, 0])
    return GyroCalibration(
        bias_rad_s=bias, G_rad_s_per_m_s2=G, g_sensitivity_estimated=use_G, std_bias_rad_s=std_b,
        std_G=std_G, residual_rms_rad_s=float(np.sqrt(np.mean(resid ** 2))), n_intervals=n,
        n_orientations=n_orient, notes=tuple(notes),
    )
