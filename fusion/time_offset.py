"""Is there motion to see a camera time offset by? (pure numpy; the online estimate's gate)

A camera time offset ``td`` shows only through motion: its pixel Jacobian is minus the markers'
image velocity (:func:`fusion._kernels._pixel_rows`). That velocity is an estimate (the filter's
velocity, the gyro's rate less its bias); at rest it is all noise, and an update that takes the noise
for a Jacobian learns from nothing (measured: the offset's sigma fell from 3 to 1 ms in 10 s at rest,
and it drifted by 2 ms). This test decides from the IMU and the filter's own uncertainty, over the
last samples, whether the Sensor Unit moves; while it does not, the tracker tells the filter
(:meth:`fusion.filter_base.InertialFilter.set_time_offset_observable`) and the offset's column is
zero: its variance stays at the prior (plus its random walk) and the estimate does not move.

Motion is any of (each a one-sided test far out in its noise distribution, ``z`` sigmas):

- the mean rate ``|mean(w_m) - w_b|^2`` beyond the noise of the mean (``s_w^2 / N`` per axis) and the
  bias's uncertainty (``tr P_bw``): a turn;
- the rate's or the specific force's scatter about their means beyond their white noise (``N s^2 /
  sigma^2`` is chi-square with ``3 (N - 1)`` degrees of freedom at rest): a tremor, a wave;
- the velocity ``|v|^2`` beyond ``z^2 tr P_vv``: a translation at a steady speed, which the IMU alone
  does not see.

``s_w = xi_w sqrt(rate)`` and ``s_a = xi_a sqrt(rate)`` are the per-sample white noises of the
filter's parameters (:class:`fusion.params.FilterParams`): a device noisier than its rig says is
taken as moving (then the estimate learns from noise as before: say so in the rig).
"""
from __future__ import annotations

import math

import numpy as np


def motion_significant(w_m: np.ndarray, a_m: np.ndarray, w_b: np.ndarray, tr_P_bw: float, v_C: np.ndarray,
                       tr_P_vv: float, sigma_w: float, sigma_a: float, z: float = 4.0) -> bool:
    """Whether the samples ``w_m (N, 3)`` (rad/s) and ``a_m (N, 3)`` (m/s^2), the bias estimate ``w_b``
    and the velocity ``v_C`` show motion (module doc); ``sigma_*`` per-sample white noise (1 sigma
    per axis). Fewer than 3 samples: motion (nothing to decide on: the column stays)."""
    w = np.asarray(w_m, dtype=float)
    a = np.asarray(a_m, dtype=float)
    n = len(w)
    if n < 3 or len(a) != n:
        return True
    v = np.asarray(v_C, dtype=float)
    if float(v @ v) > z * z * max(tr_P_vv, 0.0):
        return True
    wm = w.mean(axis=0)
    r = wm - np.asarray(w_b, dtype=float)
    if float(r @ r) > z * z * (3.0 * sigma_w ** 2 / n + max(tr_P_bw, 0.0)):
        return True
    dof = 3 * (n - 1)
    limit = dof + z * math.sqrt(2.0 * dof)  # chi-square(dof): mean dof, variance 2 dof
    if sigma_w > 0 and float(np.sum((w - wm) ** 2)) / sigma_w ** 2 > limit:
        return True
    if sigma_a > 0 and float(np.sum((a - a.mean(axis=0)) ** 2)) / sigma_a ** 2 > limit:
        return True
    return False
