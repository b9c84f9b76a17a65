"""Scoring estimates against simulated truth (pure numpy).

Errors use the conventions of :mod:`fusion.types`: position error ``e_p = p_true - p_hat``
in ``C`` (m) and attitude error as a left, ``C``-frame rotation vector
``e_th = Log(R_true R_hat^T)`` (rad), so that ``[e_p, e_th]`` is distributed as the
reported 6x6 pose covariance ``P_pose`` when the filter is consistent.
NEES: ``e^T P^-1 e`` per sample; its time average for a consistent filter has mean
equal to the dimension (3 or 6); bounds from the chi-square distribution.

Lazy imports (deliberate): a benchmark imports what it measures inside the function that measures
it, and the optional packages of the [bench] extra where they are used (start time).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fusion import so3
from sim.truth import read_truth_csv


@dataclass(frozen=True)
class TruthSeries:
    t_s: np.ndarray  # (N,)
    p_C: np.ndarray  # (N, 3)
    q_BC: np.ndarray  # (N, 4) wxyz
    v_C: np.ndarray | None = None
    b_a: np.ndarray | None = None
    b_w: np.ndarray | None = None

    @staticmethod
    def from_csv(path) -> "TruthSeries":
        """A truth CSV (ours or the independent sample's), read by :func:`sim.truth.read_truth_csv`."""
        t = read_truth_csv(path)
        return TruthSeries(t_s=t.t_s, p_C=t.p_C, q_BC=t.q_BC, v_C=t.v_C, b_a=t.b_a, b_w=t.b_w)

    def at(self, t_s: np.ndarray) -> "TruthSeries":
        """Truth at the times ``t_s`` (exact where they coincide with samples; linear/slerp between)."""
        t = np.clip(np.asarray(t_s, float), self.t_s[0], self.t_s[-1])

        def lin(a):
            if a is None:
                return None
            return np.stack([np.interp(t, self.t_s, a[:, k]) for k in range(a.shape[1])], axis=1)

        slerp = Slerp(self.t_s, Rotation.from_quat(so3.to_scipy(self.q_BC)))
        q = so3.from_scipy(slerp(t).as_quat())
        q *= np.sign(np.sum(q * lin(self.q_BC), axis=1, keepdims=True) + 1e-300)
        return TruthSeries(t, lin(self.p_C), q, lin(self.v_C), lin(self.b_a), lin(self.b_w))


def attitude_errors_C(q_true: np.ndarray, q_hat: np.ndarray) -> np.ndarray:
    """``Log(R_true R_hat^T)`` per row (rad), the left C-frame attitude error."""
    r_true = Rotation.from_quat(so3.to_scipy(q_true))
    r_hat = Rotation.from_quat(so3.to_scipy(q_hat))
    return (r_true * r_hat.inv()).as_rotvec()


def rmse(e: np.ndarray) -> float:
    """Root mean square of the error norm, ``sqrt(mean |e|^2)``."""
    e = np.asarray(e, float).reshape(len(e), -1)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))) if len(e) else float("nan")


def nees(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Per-sample ``e^T P^-1 e`` for ``e (N, d)``, ``P (N, d, d)``."""
    return np.einsum("ni,ni->n", e, np.linalg.solve(P, e[:, :, None])[:, :, 0])


def chi2_mean_bounds(dof: int, n: int, p: float = 0.95) -> tuple[float, float]:
    """Two-sided bounds for the mean of ``n`` independent chi-square(dof) NEES values."""
    from scipy.stats import chi2

    a = (1 - p) / 2
    return float(chi2.ppf(a, dof * n) / n), float(chi2.ppf(1 - a, dof * n) / n)
