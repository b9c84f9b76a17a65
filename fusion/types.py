"""Data types shared by the filters, the tracker and their callers.

Error-state (tangent) order, used by every filter and every covariance that
leaves ``fusion/``: ``[dp (0:3), dv (3:6), dtheta (6:9), dba (9:12), dbw (12:15)]``.
The pose covariance handed to callers is the 6x6 block ``[dp, dtheta]`` with
``dp`` in metres in ``C`` and ``dtheta`` in radians as a left (``C``-frame)
perturbation ``R_true = Exp(dtheta) R_hat``, whatever the filter's own error
definition (each filter converts).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

ERROR_STATE = ("dp", "dv", "dtheta", "dba", "dbw")
IDX_P = slice(0, 3)
IDX_V = slice(3, 6)
IDX_TH = slice(6, 9)
IDX_BA = slice(9, 12)
IDX_BW = slice(12, 15)
N_ERR = 15


class TrackStatus(str, Enum):
    INITIALISING = "initialising"
    TRACKING = "tracking"
    COASTING = "coasting"  # no camera sees markers: IMU-only prediction
    LOST = "lost"


class LossReason(str, Enum):
    """Why a track was declared lost (the tracker decides from this, never from a message text)."""

    NONE = ""
    NO_MARKERS = "no marker used"  # coasting (IMU only) for longer than the lost timeout
    UNCERTAINTY = "position uncertainty"  # the position covariance exceeded its limit
    UNASSOCIATED = "blobs seen but none associated"  # frames with blobs, none fitting the prediction
    DIVERGENCE = "divergence"  # the NIS over the last corrections is implausible

    @property
    def keeps_biases(self) -> bool:
        """Whether the IMU bias estimates survive the loss: a diverged filter's biases are suspect;
        after a timeout or an occlusion they are still the best knowledge there is."""
        return self is not LossReason.DIVERGENCE


@dataclass(frozen=True)
class ImuSample:
    """One calibrated IMU sample at device time ``t_s`` (rig calibration applied)."""

    t_s: float
    omega_B_rad_s: np.ndarray  # (3,)
    a_B_m_s2: np.ndarray  # (3,) specific force


@dataclass(frozen=True)
class CameraObservation:
    """Unlabelled blob centres of one camera at device time ``t_s`` (mid-exposure)."""

    t_s: float
    camera: int
    uv_px: np.ndarray  # (n, 2), n may be 0


@dataclass
class NavState:
    """``x = [p_C, v_C, q_BC, a_b (B), w_b (B)]`` (thesis 2.2.6)."""

    p_C: np.ndarray
    v_C: np.ndarray
    q_BC: np.ndarray  # wxyz
    a_b_B_m_s2: np.ndarray
    w_b_B_rad_s: np.ndarray

    def copy(self) -> "NavState":
        return NavState(self.p_C.copy(), self.v_C.copy(), self.q_BC.copy(),
                        self.a_b_B_m_s2.copy(), self.w_b_B_rad_s.copy())


@dataclass(frozen=True)
class CorrectionReport:
    """What one camera correction did (health numbers)."""

    t_s: float
    camera: int
    n_used: int  # associated blobs used in the update
    n_rejected: int  # blobs not associated (outliers / spurious)
    nis: float  # normalised innovation squared of the update (nan when n_used == 0)
    dof: int  # 2 * n_used


@dataclass(frozen=True)
class Estimate:
    """One output of a tracker (per IMU sample, or per frame for the optical tracker)."""

    t_s: float
    p_C: np.ndarray
    q_BC: np.ndarray
    v_C: np.ndarray
    a_b_B_m_s2: np.ndarray
    w_b_B_rad_s: np.ndarray
    P_pose: np.ndarray  # (6, 6) [dp_C, dtheta_C]
    status: TrackStatus
    nis: float = float("nan")  # NIS of the last correction
    markers_used: tuple[int, ...] = ()  # per camera, at the last correction
    extra: dict = field(default_factory=dict)
    nis_dof: int = 0  # degrees of freedom of ``nis`` (2 per marker used; 0: no correction yet)
    loss_reason: LossReason = LossReason.NONE  # why the track was last lost (kept after a recovery)
    filter: str = ""  # filter name (:data:`fusion.filters.FILTERS`)
    body: str = ""  # tracked body (sensor unit name)

    @property
    def sigma_p_m(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P_pose)[:3], 0.0, None))

    @property
    def sigma_theta_rad(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P_pose)[3:], 0.0, None))
