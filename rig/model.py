"""The rig: everything the tracker must know about one physical setup (``oitrack.rig/1``).

Frozen dataclasses, pure numpy, no I/O (loading lives in :mod:`rig.io`).
Frames (see ``shared/rigs/README.md``):

- ``C``: reference camera (``cameras[0]``); poses are expressed in ``C``.
- ``Ci``: camera i, ``x_Ci = R_Ci_C @ x_C + t_Ci_C_m``.
- ``B``: body (IMU) frame; ``M``: marker frame, ``m_B = R(q_MB) @ m_M + d_B_m``.
- Tracked pose: ``p_C`` (origin of B in C), ``q_BC`` (``v_C = R(q_BC) @ v_B``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fusion import so3

RIG_SCHEMA = "oitrack.rig/1"
TARGET_SCHEMA = "oitrack.target/1"


@dataclass(frozen=True)
class Camera:
    """Pinhole camera with OpenCV distortion ``[k1, k2, p1, p2, k3]`` and extrinsics w.r.t. ``C``."""

    name: str
    width: int
    height: int
    K: np.ndarray  # (3, 3) pixels
    dist: np.ndarray  # (5,)
    R_Ci_C: np.ndarray  # (3, 3)
    t_Ci_C_m: np.ndarray  # (3,)
    # Exposure-to-stamp latency (optional rig field, default 0): a frame stamped ``t`` shows the
    # scene at ``t - time_offset_s`` (pipeline.inputs corrects every frame to that instant).
    time_offset_s: float = 0.0

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def center_C_m(self) -> np.ndarray:
        """Optical centre of this camera in ``C``: ``-R_Ci_C^-1 t_Ci_C`` (the inverse, not the
        transpose: rig files round rotations to a few digits, so ``R^T`` is off by ~1e-6)."""
        return -np.linalg.solve(self.R_Ci_C, self.t_Ci_C_m)


@dataclass(frozen=True)
class ImuNoise:
    """Continuous noise densities (thesis 2.2.5, 4.3.5)."""

    accel_white_m_s2_rtHz: float
    accel_bias_walk_m_s3_rtHz: float
    gyro_white_rad_s_rtHz: float
    gyro_bias_walk_rad_s2_rtHz: float


@dataclass(frozen=True)
class Imu:
    """Raw-count scale and calibration: ``a = A @ (lsb_a * counts) + b_a`` (thesis 3.10),
    ``w = lsb_w * counts - b_w - G @ a`` (thesis 5.4.3)."""

    model: str
    rate_hz: float
    gyro_lsb_rad_s: float
    accel_lsb_m_s2: float
    accel_A: np.ndarray  # (3, 3)
    accel_bias_m_s2: np.ndarray  # (3,)
    gyro_bias_rad_s: np.ndarray  # (3,)
    gyro_g_sensitivity_rad_s_per_m_s2: np.ndarray  # (3, 3)
    noise: ImuNoise


@dataclass(frozen=True)
class SensorUnit:
    """Marker model and marker-body transform of one rigid body."""

    name: str
    markers_M_m: np.ndarray  # (n, 3)
    q_MB_wxyz: np.ndarray  # (4,)
    d_B_m: np.ndarray  # (3,)

    @property
    def R_MB(self) -> np.ndarray:
        return so3.quat_to_rot(self.q_MB_wxyz)

    @property
    def markers_B_m(self) -> np.ndarray:
        """Markers in body axes: ``m_B = R(q_MB) m_M + d_B`` (thesis 5.4.4)."""
        return self.markers_M_m @ self.R_MB.T + self.d_B_m

    @property
    def n_markers(self) -> int:
        return int(self.markers_M_m.shape[0])


@dataclass(frozen=True)
class FilterTuning:
    """Filter tuning: pixel noise density ``xi_y`` (``R_d = xi_y^2 / dt``, thesis 4.59)."""

    pixel_noise_px_rtHz: float


@dataclass(frozen=True)
class Rig:
    name: str
    gravity_C_m_s2: np.ndarray  # (3,)
    cameras: tuple[Camera, ...]
    imu: Imu
    camera_rate_hz: float
    sensor_units: tuple[SensorUnit, ...]
    filter: FilterTuning
    # The document as read, so that unknown fields survive an export.
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def unit(self) -> SensorUnit:
        """The first (for now, the tracked) sensor unit."""
        return self.sensor_units[0]


@dataclass(frozen=True)
class Target:
    """Planar calibration target (``oitrack.target/1``): markers in ``T`` with z = 0."""

    name: str
    markers_T_m: np.ndarray  # (n, 3)
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
