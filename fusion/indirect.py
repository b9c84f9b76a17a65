"""Indirect right-invariant EKF: the RIEKF with 3D marker positions as measurements (thesis 4.3.2).

Same state, error definition, prediction and retraction as :class:`fusion.riekf.RIEKF`
(see there). The measurement is a triangulated marker position in ``C`` (computed
elsewhere, :mod:`fusion.optical`), with its covariance given per point by the caller::

    h_i(x) = p + R m_B,i = h_i(x_hat) + xi_p - [R_hat m_B,i]x xi_th
    H_i    = [I, 0, -[R_hat m_B,i]x, 0, 0]

The thesis gives only the output model of the indirect approach (4.3.2). The
triangulation error is anisotropic (depth ~3x worse than lateral on the thesis rig), so
the caller's covariance matters: on the shared sample, with the full first-order
covariance of :func:`fusion.stereo.triangulate` the indirect filter equals the direct one
(0.40 mm / 0.079 deg; to first order the two use the same information when every marker
is seen by both cameras), with an isotropic covariance of the same trace it loses 20 %
(0.49 mm / 0.092 deg). A marker seen by one camera only is lost to the indirect filter.
``correct_points`` is this filter's measurement; the inherited
``correct`` on pixels is the direct update (``measurement = "points"`` tells a tracker which
one it is meant to use).
"""
from __future__ import annotations

import numpy as np

from fusion.riekf import RIEKF
from fusion.types import N_ERR, CorrectionReport


class IndirectRIEKF(RIEKF):
    name = "riekf-indirect"
    measurement = "points"

    def _H_points(self, r_C: np.ndarray) -> np.ndarray:
        k = len(r_C)
        Hs = np.zeros((k, 3, 6))
        Hs[:, 0, 0] = Hs[:, 1, 1] = Hs[:, 2, 2] = 1.0
        # -[r]x
        Hs[:, 0, 4], Hs[:, 0, 5] = r_C[:, 2], -r_C[:, 1]
        Hs[:, 1, 3], Hs[:, 1, 5] = -r_C[:, 2], r_C[:, 0]
        Hs[:, 2, 3], Hs[:, 2, 4] = r_C[:, 1], -r_C[:, 0]
        return Hs

    def correct_points(self, t_s: float, m_C: np.ndarray, cov: np.ndarray, marker_idx: np.ndarray,
                       camera: int = -1) -> CorrectionReport:
        """Update with marker positions ``m_C (k, 3)`` (m, in ``C``) of markers ``marker_idx (k,)``
        with covariances ``cov (k, 3, 3)`` (m^2). Time handling as :meth:`correct`; ``camera`` only
        labels the report (-1: stereo). Non-finite points are not used (rejected)."""
        self._require_init()
        X = np.asarray(m_C, dtype=float).reshape(-1, 3)
        idx = self._check_idx(marker_idx, len(X))
        C = np.asarray(cov, dtype=float).reshape(-1, 3, 3)
        if len(C) != len(X):
            raise ValueError(f"{len(X)} points but {len(C)} covariances")
        k = len(X)
        if not self._sync(t_s):
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0)
        ok = np.isfinite(X).all(axis=1) & np.isfinite(C).all(axis=(1, 2))
        X, C, idx = X[ok], C[ok], idx[ok]
        n = len(X)
        if n == 0:
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0)
        _, _, r_C, m_hat = self._markers(idx)
        Hs = self._H_points(r_C).reshape(3 * n, 6)
        Rm = np.zeros((3 * n, 3 * n))
        for i in range(n):
            Rm[3 * i:3 * i + 3, 3 * i:3 * i + 3] = 0.5 * (C[i] + C[i].T)
        nis = self._update(Hs, (X - m_hat).reshape(-1), Rm)
        if nis is None:
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0)
        return CorrectionReport(float(t_s), camera, n, k - n, nis, 3 * n)

    def predict_points(self) -> tuple[np.ndarray, np.ndarray]:
        """``(m_C (n, 3), H (n, 3, 15))`` of every marker at the current state."""
        self._require_init()
        _, _, r_C, m_C = self._markers()
        H = np.zeros((len(m_C), 3, N_ERR))
        H[:, :, [0, 1, 2, 6, 7, 8]] = self._H_points(r_C)
        return m_C, H
