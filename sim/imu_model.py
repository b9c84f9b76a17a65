"""Simulated IMU: point samples of specific force and angular rate, to raw counts (thesis 2.2.5).

At each sample time ``t_k`` (the IMU samples, it does not average, unless
``SimOptions.imu_sampling="average"``: then ``f_B`` and ``omega_B`` are their means over
``(t_{k-1}, t_k]``)::

    f_B = R_BC^T (a_C - g_C)                     # specific force, body axes
    a_m = f_B + b_a(t_k) + n_a,   n_a ~ N(0, (sigma_a^2 * rate) I)   # density -> discrete std
    w_m = omega_B + b_w(t_k) + n_w,
    b(t_{k+1}) = b(t_k) + N(0, (sigma_b^2 * dt) I)                   # bias random walk

then to counts through the inverse of the rig calibration
(:func:`rig.imu.physical_to_raw`: ``A^-1``, calibration biases and the gyro
g-sensitivity ``G @ a_m``) and rounding/saturation (:func:`rig.imu.quantise_counts`).
The in-run biases ``b_a, b_w`` are on top of the rig calibration (the truth CSV
gives them).
"""
from __future__ import annotations

import numpy as np

from rig.imu import physical_to_raw, quantise_counts
from rig.model import Rig
from sim.kinematics import Kinematics, rotate_inv_batch
from sim.options import ACCEL_BIAS0_SCALE_M_S2, GYRO_BIAS0_SCALE_RAD_S, SimOptions


class ImuModel:
    """Bias state plus the measurement of a block of samples (call blocks in time order)."""

    def __init__(self, rig: Rig, options: SimOptions, bias0_rng: np.random.Generator,
                 walk_rng: np.random.Generator, noise_rng: np.random.Generator):
        self.rig = rig
        self.imu = rig.imu
        self.opt = options
        self.dt = 1.0 / float(rig.imu.rate_hz)
        self._walk_rng = walk_rng
        self._noise_rng = noise_rng
        n = rig.imu.noise
        self.white_a = n.accel_white_m_s2_rtHz * np.sqrt(rig.imu.rate_hz)
        self.white_w = n.gyro_white_rad_s_rtHz * np.sqrt(rig.imu.rate_hz)
        self.walk_a = n.accel_bias_walk_m_s3_rtHz * np.sqrt(self.dt) * options.bias_walk_scale
        self.walk_w = n.gyro_bias_walk_rad_s2_rtHz * np.sqrt(self.dt) * options.bias_walk_scale
        # the initial in-run bias: always drawn (so that switching it off changes nothing else)
        ba0 = bias0_rng.normal(0.0, ACCEL_BIAS0_SCALE_M_S2 / np.sqrt(3), 3)
        bw0 = bias0_rng.normal(0.0, GYRO_BIAS0_SCALE_RAD_S / np.sqrt(3), 3)
        if options.accel_bias0_m_s2 is not None:
            ba0 = np.asarray(options.accel_bias0_m_s2, dtype=float)
        if options.gyro_bias0_rad_s is not None:
            bw0 = np.asarray(options.gyro_bias0_rad_s, dtype=float)
        if not options.bias:
            ba0, bw0 = np.zeros(3), np.zeros(3)
        self.b_a = ba0  # bias at the next sample
        self.b_w = bw0

    def _biases(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        if n == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        if not (self.opt.bias and self.opt.bias_walk):
            return np.tile(self.b_a, (n, 1)), np.tile(self.b_w, (n, 1))
        inc = self._walk_rng.standard_normal((n, 6))
        inc_a, inc_w = inc[:, :3] * self.walk_a, inc[:, 3:] * self.walk_w
        ba = self.b_a + np.vstack([np.zeros((1, 3)), np.cumsum(inc_a[:-1], axis=0)])
        bw = self.b_w + np.vstack([np.zeros((1, 3)), np.cumsum(inc_w[:-1], axis=0)])
        self.b_a = ba[-1] + inc_a[-1]
        self.b_w = bw[-1] + inc_w[-1]
        return ba, bw

    def measure(self, kin: Kinematics, ideal: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Measure the samples of ``kin``: arrays ``f_B, b_a, b_w, a_m, w_m, gyro_counts,
        accel_counts`` (unrounded) and ``gyro_q, accel_q`` (int16, what the wire carries).
        ``ideal = (f_B, omega_B)`` replaces the point values at the sample instants as what the
        sensor senses (``imu_sampling="average"``); ``f_B`` in the result stays the point value."""
        n = len(kin)
        f_B = rotate_inv_batch(kin.q_BC, kin.a_C - self.rig.gravity_C_m_s2)
        f_sense, w_sense = (f_B, kin.omega_B) if ideal is None else ideal
        ba, bw = self._biases(n)
        a_m = f_sense + ba
        w_m = w_sense + bw
        if self.opt.imu_noise:
            z = self._noise_rng.standard_normal((n, 6))
            a_m = a_m + self.white_a * z[:, :3]
            w_m = w_m + self.white_w * z[:, 3:]
        g_raw, a_raw = physical_to_raw(self.imu, w_m, a_m)
        return dict(f_B=f_B, b_a=ba, b_w=bw, a_m=a_m, w_m=w_m, gyro_counts=g_raw, accel_counts=a_raw,
                    gyro_q=quantise_counts(g_raw), accel_q=quantise_counts(a_raw))


__all__ = ["ImuModel"]
