"""Raw IMU counts <-> calibrated physical values, in one place.

Forward (host, thesis 3.10 and 5.4.3)::

    a_raw = accel_lsb_m_s2 * accel_counts
    a_B   = A @ a_raw + b_a                       # specific force, m/s^2
    w_raw = gyro_lsb_rad_s * gyro_counts
    w_B   = w_raw - b_w - G @ a_B                 # angular rate, rad/s

The inverse is what a physical sensor does to the truth; the simulator uses it.
"""
from __future__ import annotations

import numpy as np

from rig.model import Imu

I16_MIN, I16_MAX = -32768, 32767


def counts_to_physical(imu: Imu, gyro_counts: np.ndarray, accel_counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(omega_B_rad_s, a_B_m_s2)`` from raw counts; accepts ``(3,)`` or ``(N, 3)``.

    The same numbers for a sample alone or among many (the runtime converts each frame as it
    arrives, a replay a whole file at once): the 3x3 products are written out as elementwise sums
    in a fixed order, not ``@`` (BLAS orders a batch's sums differently from one vector's: the
    estimates of a replay and of the runtime differed in the last bit)."""
    g = np.asarray(gyro_counts, dtype=float) * imu.gyro_lsb_rad_s
    a_raw = np.asarray(accel_counts, dtype=float) * imu.accel_lsb_m_s2
    a = _mat3_vec(imu.accel_A, a_raw) + imu.accel_bias_m_s2
    w = g - imu.gyro_bias_rad_s - _mat3_vec(imu.gyro_g_sensitivity_rad_s_per_m_s2, a)
    return w, a


def _mat3_vec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v @ M.T`` for ``v (3,)`` or ``(N, 3)``, each row ``(M00 v0 + M01 v1) + M02 v2`` (elementwise)."""
    M = np.asarray(M, dtype=float)
    return v[..., 0:1] * M[:, 0] + v[..., 1:2] * M[:, 1] + v[..., 2:3] * M[:, 2]


def physical_to_raw(imu: Imu, omega_B_rad_s: np.ndarray, a_B_m_s2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`counts_to_physical` before quantisation: raw (unquantised) counts."""
    a = np.asarray(a_B_m_s2, dtype=float)
    w = np.asarray(omega_B_rad_s, dtype=float)
    a_raw = (a - imu.accel_bias_m_s2) @ np.linalg.inv(imu.accel_A).T
    w_raw = w + imu.gyro_bias_rad_s + a @ imu.gyro_g_sensitivity_rad_s_per_m_s2.T
    return w_raw / imu.gyro_lsb_rad_s, a_raw / imu.accel_lsb_m_s2


def quantise_counts(raw_counts: np.ndarray) -> np.ndarray:
    """Round to the nearest count and saturate to int16 (what the firmware sends)."""
    return np.clip(np.rint(raw_counts), I16_MIN, I16_MAX).astype(np.int16)
