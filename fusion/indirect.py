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
from fusion.types import CorrectionReport


class IndirectRIEKF(RIEKF):
    name = "riekf-indirect"
    measurement = "points"
    KERNELS = ("filter", "points")

    def correct_points(self, t_s: float, m_C: np.ndarray, cov: np.ndarray, marker_idx: np.ndarray,
                       camera: int = -1) -> CorrectionReport:
        """Update with marker positions ``m_C (k, 3)`` (m, in ``C``) of markers ``marker_idx (k,)``
        with covariances ``cov (k, 3, 3)`` (m^2). Time handling as :meth:`correct`; ``camera`` only
        labels the report (-1: stereo). Non-finite points are not used (rejected)."""
        self._require_init()
        X = np.ascontiguousarray(m_C, dtype=np.float64).reshape(-1, 3)
        idx = self._idx_array(marker_idx, len(X))
        C = np.ascontiguousarray(cov, dtype=np.float64).reshape(-1, 3, 3)
        if len(C) != len(X):
            raise ValueError(f"{len(X)} points but {len(C)} covariances")
        k = len(X)
        if not self._sync(t_s):
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0)
        if 3 * k > self._rows_cap:
            self._ensure_rows(3 * k)
        n = self._k.stack_points(self._spec, self._buf, self.markers_B_m, idx, X, C, self._Hs_ws, self._y_ws,
                                 self._mh_ws, self._rm_ws) if k else 0
        if n == 0:
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0)
        nis = self._apply(3 * n, 0.0, self._rm_ws, True)  # the kernel reads its leading (3n, 3n) block
        if nis is None:
            return CorrectionReport(float(t_s), camera, 0, k, float("nan"), 0)
        return CorrectionReport(float(t_s), camera, n, k - n, nis, 3 * n)

    def predict_points(self) -> tuple[np.ndarray, np.ndarray]:
        """``(m_C (n, 3), H (n, 3, 15))`` of every marker at the current state."""
        self._require_init()
        n = len(self.markers_B_m)
        if 3 * n > self._rows_cap:
            self._ensure_rows(3 * n)
        H = np.zeros((n, 3, self._n))
        self._k.predict_points(self._spec, self._buf, self.markers_B_m, self._idx_all, self._Hs_ws, self._mh_ws, H)
        return self._mh_ws[:n].copy(), H
