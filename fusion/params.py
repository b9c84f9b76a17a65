"""Filter parameters (thesis 4.3.5, 4.59, 5.1.5.3), built from a rig.

Continuous noise densities (thesis 2.16, 4.3.5), one isotropic value per triad:

- ``xi_a``  accelerometer white noise (velocity random walk), m/s^2/sqrt(Hz)
- ``xi_w``  gyroscope white noise (angle random walk), rad/s/sqrt(Hz)
- ``xi_ab`` accelerometer bias random walk, m/s^3/sqrt(Hz)
- ``xi_wb`` gyroscope bias random walk, rad/s^2/sqrt(Hz)

so the continuous process-noise spectral density is
``Qc = diag(0, xi_a^2 I, xi_w^2 I, xi_ab^2 I, xi_wb^2 I)`` in the error order
``[dp, dv, dtheta, dba, dbw]`` (the filters' noise input matrices are
rotations or identities, which leave isotropic blocks unchanged).

Pixel noise: the thesis tunes a continuous output density ``xi_y`` and
discretises it as ``R_d = xi_y^2 / dt_cam`` (4.59), i.e. a per-coordinate
standard deviation ``sigma_px = xi_y * sqrt(camera_rate)``; with the thesis
value 1.5 px/sqrt(Hz) at 50 Hz that is 10.6 px. That number folds calibration
errors of a real Wiimote rig into the noise; it is far larger than the pixel
noise of a calibrated (or simulated) rig (0.3 px + rounding to whole pixels
= sqrt(0.3^2 + 1/12) = 0.42 px). :meth:`FilterParams.from_rig` follows the
rig file (the tuning is the rig owner's decision); pass ``sigma_px=`` to
override. Measured with the direct RIEKF on the independent sample
(``shared/samples/freehand-20s``, after the first 5 s; tests/fusion/test_riekf.py):

    sigma_px   pos RMSE   att RMSE   NIS/dof   pose NEES (6 dof)
    0.30 px    0.41 mm    0.084 deg  1.86      11.6   (over-confident)
    0.42 px    0.40 mm    0.079 deg  0.98       7.1   (matched)
    0.50 px    0.40 mm    0.079 deg  0.70       5.8   (recommended)
    1.0 px     0.46 mm    0.094 deg  0.20       3.5
    10.6 px    1.97 mm    0.167 deg  0.010      1.8   (rig tuning, thesis 5.1.5.3)

Recommendation for a calibrated rig: ``sigma_px = 0.5`` (a rig file tuning of
``pixel_noise_px_rtHz = 0.07`` at 50 Hz), slightly above the pixel noise to
cover residual calibration error; the thesis value stays right for a rig with
calibration errors of several pixels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class FilterParams:
    # IMU noise densities (continuous)
    xi_a: float  # m/s^2/sqrt(Hz)
    xi_w: float  # rad/s/sqrt(Hz)
    xi_ab: float  # m/s^3/sqrt(Hz)
    xi_wb: float  # rad/s^2/sqrt(Hz)
    # discrete pixel noise per image coordinate (px, 1 sigma)
    sigma_px: float
    # default initial standard deviations (isotropic), common error convention
    sigma_p0_m: float = 0.01
    sigma_v0_m_s: float = 0.1
    sigma_theta0_rad: float = math.radians(3.0)
    sigma_ba0_m_s2: float = 0.05
    sigma_bw0_rad_s: float = 0.01
    # time handling
    input_hold: str = "linear"  # "linear": interpolate between samples; "zoh": hold the previous one
    max_step_s: float = 0.005  # longer propagation intervals are split into sub-steps
    max_gap_s: float = 0.5  # longer gaps are not integrated (see filter_base.InertialFilter)
    time_tol_s: float = 1e-7  # timestamps closer than this are equal
    # covariance growth over a gap that is not integrated (hand-held motion, 1 sigma)
    gap_sigma_v_m_s: float = 0.3
    gap_sigma_w_rad_s: float = 1.0
    # apply the covariance reset Jacobian after an update (second order) whose attitude correction
    # exceeds reset_min_angle_rad: below, the Jacobian differs from I by less than that (relative),
    # far below the accuracy of P itself, and the 15x15 products are saved (typical tracking
    # corrections are ~2e-4 rad; initial transients are larger)
    covariance_reset: bool = True
    reset_min_angle_rad: float = 1e-3
    # markers closer to a camera than this (along its optical axis) are not used
    min_depth_m: float = 0.05
    # online camera time offset (``--estimate-time-offset``, fusion.filter_base): the residual on top of
    # the rig's cameras[i].time_offset_s as a static error state, one shared by every camera (or one
    # per camera when the rig's offsets differ), with a prior standard deviation (a few ms: what an
    # uncalibrated stamp is typically off by; the rig's offsets carry no uncertainty of their own) and
    # a random walk (a latency that changes slowly, e.g. with the blob count or the firmware's load:
    # 1e-5 s/sqrt(s) lets it move 0.1 ms in 100 s, far below what motion resolves in a few seconds)
    estimate_time_offset: bool = False
    time_offset_prior_std_s: float = 0.003
    time_offset_walk_s_rtHz: float = 1e-5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"FilterParams.{f.name} must be finite, got {v}")
        for name in ("xi_a", "xi_w", "xi_ab", "xi_wb", "reset_min_angle_rad", "sigma_p0_m", "sigma_v0_m_s", "sigma_theta0_rad",
                     "sigma_ba0_m_s2", "sigma_bw0_rad_s", "gap_sigma_v_m_s", "gap_sigma_w_rad_s", "time_offset_walk_s_rtHz"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"FilterParams.{name} must not be negative, got {getattr(self, name)}")
        for name in ("sigma_px", "max_step_s", "max_gap_s", "time_tol_s", "min_depth_m", "time_offset_prior_std_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"FilterParams.{name} must be positive, got {getattr(self, name)}")
        if self.input_hold not in ("linear", "zoh"):
            raise ValueError(f"FilterParams.input_hold must be 'linear' or 'zoh', got {self.input_hold!r}")

    @classmethod
    def from_rig(cls, rig: Any, *, imu_noise_scale: float = 1.0, bias_walk_scale: float = 1.0,
                 sigma_px: float | None = None, **overrides: Any) -> "FilterParams":
        """Parameters of ``rig``: IMU densities from ``rig.imu.noise`` (times ``imu_noise_scale``
        for the white noises and ``bias_walk_scale`` for the bias walks, thesis 4.3.5 suggests
        inflating the latter), ``sigma_px = xi_y * sqrt(camera_rate)`` from ``rig.filter``
        (thesis 4.59) unless ``sigma_px`` is given; any field can be overridden by keyword."""
        n = rig.imu.noise
        if sigma_px is None:
            sigma_px = rig.filter.pixel_noise_px_rtHz * math.sqrt(rig.camera_rate_hz)
        p = cls(xi_a=n.accel_white_m_s2_rtHz * imu_noise_scale,
                xi_w=n.gyro_white_rad_s_rtHz * imu_noise_scale,
                xi_ab=n.accel_bias_walk_m_s3_rtHz * bias_walk_scale,
                xi_wb=n.gyro_bias_walk_rad_s2_rtHz * bias_walk_scale,
                sigma_px=float(sigma_px))
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise TypeError(f"unknown FilterParams field(s): {sorted(unknown)}")
        return replace(p, **overrides) if overrides else p

    def with_(self, **changes: Any) -> "FilterParams":
        return replace(self, **changes)

    @property
    def qc_diag(self) -> np.ndarray:
        """Diagonal of the continuous process-noise density ``Qc`` (15,)."""
        return np.repeat([0.0, self.xi_a ** 2, self.xi_w ** 2, self.xi_ab ** 2, self.xi_wb ** 2], 3)

    def P0_common(self) -> np.ndarray:
        """Default initial covariance (15, 15) in the common convention (see :mod:`fusion.filter_base`)."""
        s = [self.sigma_p0_m, self.sigma_v0_m_s, self.sigma_theta0_rad, self.sigma_ba0_m_s2,
             self.sigma_bw0_rad_s]
        return np.diag(np.repeat(np.square(s), 3))
