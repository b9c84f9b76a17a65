"""Data types shared by the filters, the tracker and their callers.

Error-state (tangent) order, used by every filter and every covariance that
leaves ``fusion/``: ``[dp (0:3), dv (3:6), dtheta (6:9), dba (9:12), dbw (12:15)]``.
The pose covariance handed to callers is the 6x6 block ``[dp, dtheta]`` with
``dp`` in metres in ``C`` and ``dtheta`` in radians as a left (``C``-frame)
perturbation ``R_true = Exp(dtheta) R_hat``, whatever the filter's own error
definition (each filter converts).

Several bodies (navigation): an :class:`Estimate` carries every tracked body of the rig at its
instant (:class:`BodyState`: the Sensor Unit first, then the optical-only tools, each with its pose
in ``C``, status, quality and tip) and, when the rig names a ``reference`` body, every other body's
pose in the reference's frame ``R`` (:class:`RelativeState`, ``XToReference``). A relative pose is
only as current as both poses: it is ``tracking`` only while the body and the reference are.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import NamedTuple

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


#: how far from tracking a status is (a relative pose takes the worse of its two bodies)
STATUS_RANK = {TrackStatus.TRACKING: 0, TrackStatus.COASTING: 1, TrackStatus.INITIALISING: 2, TrackStatus.LOST: 2}
NAN3 = np.full(3, np.nan)
NAN4 = np.full(4, np.nan)
NAN66 = np.full((6, 6), np.nan)
for _a in (NAN3, NAN4, NAN66):
    _a.flags.writeable = False


class Tip(NamedTuple):
    """A tool tip in some frame ``F`` (``C``, or the reference body's ``R``) with its covariance and
    95 % radius (``fusion.relative``: the largest semi-axis of the 95 % ellipsoid)."""

    p_F: np.ndarray  # (3,) m
    P: np.ndarray  # (3, 3) m^2
    r95_m: float

    @property
    def r95_mm(self) -> float:
        return 1e3 * self.r95_m


class BodyState(NamedTuple):
    """One tracked body at one instant: pose of its frame ``X`` in ``C`` (``B`` of the Sensor Unit,
    ``T`` of a tool), status and quality. A body that is not tracked (``lost`` / ``initialising``)
    of a tool has a NaN pose; the Sensor Unit keeps its filter's (IMU-only) pose, as its estimate.

    Quality at the body's last correction of each camera: ``markers_used`` per camera,
    ``rms_px`` the RMS post-fit pixel residual of the blobs used (all cameras' latest frames),
    ``rms_mm`` the same scaled by each marker's depth over the focal length (the residual as a
    lateral distance at the body), ``nis`` / ``nis_dof`` of its last correction. ``age_s``: device
    time since a marker of the body was last used.

    Immutable (a ``NamedTuple``: built at every IMU sample for every body, it must cost next to
    nothing; a frozen dataclass costs five times more to build)."""

    name: str
    kind: str  # "sensor_unit" | "tool"
    t_s: float
    p_C: np.ndarray  # (3,) m
    q_XC: np.ndarray  # (4,) wxyz: v_C = R(q_XC) v_X
    P_pose: np.ndarray  # (6, 6) [dp_C, dtheta_C]
    status: TrackStatus
    n_markers: int = 0
    markers_used: tuple[int, ...] = ()
    rms_px: float = float("nan")
    rms_mm: float = float("nan")
    nis: float = float("nan")
    nis_dof: int = 0
    age_s: float = float("nan")
    loss_reason: LossReason = LossReason.NONE
    tip_C: Tip | None = None  # the tool tip in C, when the rig gives one and the body has a pose

    @property
    def partly_hidden(self) -> bool:
        """Tracked, but some camera's last frame used fewer than all of its markers."""
        return self.status == TrackStatus.TRACKING and any(n < self.n_markers for n in self.markers_used)

    @property
    def state(self) -> str:
        """For people: ``tracking``, ``partly hidden`` (some markers out of view), ``coasting`` (none
        seen: predicted) or ``missing`` (not tracked)."""
        if self.status == TrackStatus.TRACKING:
            return "partly hidden" if self.partly_hidden else "tracking"
        return "coasting" if self.status == TrackStatus.COASTING else "missing"


class RelativeState(NamedTuple):
    """Pose of ``body`` in the ``reference`` body's frame ``R`` (``<body>ToReference``), first-order
    covariance from both (``fusion.relative``); ``status`` the worse of the two (``STATUS_RANK``),
    ``reason`` why it is not tracking. NaN pose when either body has none."""

    body: str
    reference: str
    t_s: float
    p_R: np.ndarray  # (3,) origin of the body in R, m
    q_XR: np.ndarray  # (4,) wxyz: v_R = R(q_XR) v_X
    P_pose: np.ndarray  # (6, 6) [dp_R, dtheta_R]
    status: TrackStatus
    reason: str = ""
    tip_R: Tip | None = None

    @property
    def name(self) -> str:
        return f"{self.body}ToReference"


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
    bodies: tuple[BodyState, ...] = ()  # every body of the rig at t_s (the Sensor Unit first)
    relative: tuple[RelativeState, ...] = ()  # every other body in the reference's frame
    reference: str | None = None  # the rig's reference body
    # the estimated camera time offsets (s; the rig's offset plus the filter's residual), one shared
    # by every camera or one per camera, and their standard deviations; empty when not estimated
    # (``FilterParams.estimate_time_offset``), NaN before the filter starts
    time_offset_s: tuple[float, ...] = ()
    time_offset_std_s: tuple[float, ...] = ()

    def body_state(self, name: str) -> BodyState:
        """The body called ``name``; KeyError naming the bodies there are."""
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(f"no body {name!r} in this estimate (bodies: {', '.join(b.name for b in self.bodies)})")

    def relative_state(self, name: str) -> RelativeState | None:
        """``name`` in the reference's frame (``None``: no reference, or ``name`` is the reference)."""
        for r in self.relative:
            if r.body == name:
                return r
        return None

    @property
    def sigma_p_m(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P_pose)[:3], 0.0, None))

    @property
    def sigma_theta_rad(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.P_pose)[3:], 0.0, None))


_ESTIMATE_FIELDS = ("t_s", "p_C", "q_BC", "v_C", "a_b_B_m_s2", "w_b_B_rad_s", "P_pose", "status", "nis",
                    "markers_used", "extra", "nis_dof", "loss_reason", "filter", "body", "bodies", "relative",
                    "reference", "time_offset_s", "time_offset_std_s")
_new = object.__new__


def make_estimate(t_s, p_C, q_BC, v_C, a_b_B_m_s2, w_b_B_rad_s, P_pose, status, nis, markers_used, nis_dof,
                  loss_reason, filter, body, bodies=(), relative=(), reference=None, time_offset_s=(),
                  time_offset_std_s=()) -> Estimate:
    """The :class:`Estimate` of these fields (every one given but ``extra``, an empty dict), built
    without the frozen dataclass's ``__init__`` (one ``object.__setattr__`` per field: 9.6 ->
    1.5 us; the tracker builds one per IMU sample). The same object: equal, frozen, same fields
    (a field added to :class:`Estimate` fails the check below at import)."""
    e = _new(Estimate)
    e.__dict__.update(t_s=t_s, p_C=p_C, q_BC=q_BC, v_C=v_C, a_b_B_m_s2=a_b_B_m_s2, w_b_B_rad_s=w_b_B_rad_s,
                      P_pose=P_pose, status=status, nis=nis, markers_used=markers_used, extra={}, nis_dof=nis_dof,
                      loss_reason=loss_reason, filter=filter, body=body, bodies=bodies, relative=relative,
                      reference=reference, time_offset_s=time_offset_s, time_offset_std_s=time_offset_std_s)
    return e


assert tuple(f for f in Estimate.__dataclass_fields__) == _ESTIMATE_FIELDS, \
    "fusion.types.make_estimate: Estimate's fields changed (update make_estimate)"
