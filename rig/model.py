"""The rig: everything the tracker must know about one physical setup (``oitrack.rig/1``).

Frozen dataclasses, pure numpy, no I/O (loading lives in :mod:`rig.io`).
Frames (see ``shared/rigs/README.md``):

- ``C``: reference camera (``cameras[0]``); poses are expressed in ``C``.
- ``Ci``: camera i, ``x_Ci = R_Ci_C @ x_C + t_Ci_C_m``.
- ``B``: body (IMU) frame; ``M``: marker frame, ``m_B = R(q_MB) @ m_M + d_B_m``.
- Tracked pose: ``p_C`` (origin of B in C), ``q_BC`` (``v_C = R(q_BC) @ v_B``).
- ``T``: frame of an optical-only tool (``tools[k]``), where its marker model is given; its pose
  is ``p_C`` (origin of T in C) and ``q_TC``.
- Bodies: every Sensor Unit and every tool, by unique name (:attr:`Rig.bodies`, :meth:`Rig.body`);
  ``Rig.reference`` names the body that relative poses refer to (``XToReference``).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rotations import so3

RIG_SCHEMA = "oitrack.rig/1"
PROTOCOL_MAX_BLOBS = 16  # wire protocol v1: a camera frame carries at most 16 blobs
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
    max_blobs: int = PROTOCOL_MAX_BLOBS  # most blobs the sensor reports in one frame (Wiimote: 4)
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
    tip_B_m: np.ndarray | None = None  # (3,) tool tip in B (pivot calibration), if known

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
class Tool:
    """An optical-only rigid body (``tools[k]``): marker model in its own frame ``T``."""

    name: str
    markers_T_m: np.ndarray  # (n, 3)
    tip_T_m: np.ndarray | None = None  # (3,) tool tip in T (pivot calibration), if known

    @property
    def n_markers(self) -> int:
        return int(self.markers_T_m.shape[0])


@dataclass(frozen=True)
class Body:
    """One tracked rigid body of a rig, Sensor Unit or tool, seen the same way.

    ``markers_X_m`` are the markers in the body's own frame ``X`` (``B`` of a Sensor Unit,
    through its marker-body transform; ``T`` of a tool); ``tip_X_m`` the tip in ``X``.
    ``tip_field`` is the rig field path of the tip (``sensor_units[k].tip_B_m`` /
    ``tools[k].tip_T_m``), ``frame`` the frame letter.
    """

    name: str
    kind: str  # "sensor_unit" | "tool"
    index: int  # into rig.sensor_units or rig.tools
    markers_X_m: np.ndarray  # (n, 3)
    tip_X_m: np.ndarray | None

    @property
    def inertial(self) -> bool:
        return self.kind == "sensor_unit"

    @property
    def frame(self) -> str:
        return "B" if self.inertial else "T"

    @property
    def n_markers(self) -> int:
        return int(self.markers_X_m.shape[0])

    @property
    def path(self) -> str:
        return f"{'sensor_units' if self.inertial else 'tools'}[{self.index}]"

    @property
    def tip_field(self) -> str:
        return f"{self.path}.tip_{self.frame}_m"

    def as_unit(self) -> SensorUnit:
        """The body as a :class:`SensorUnit` whose marker frame is the body frame (identity
        marker-body transform): what the optical pose code (:class:`fusion.optical.OpticalTracker`)
        takes, so that its "body pose" is the pose of ``X``."""
        return SensorUnit(name=self.name, markers_M_m=np.asarray(self.markers_X_m, dtype=float),
                          q_MB_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), d_B_m=np.zeros(3), tip_B_m=self.tip_X_m)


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
    tools: tuple[Tool, ...] = ()  # optical-only bodies
    reference: str | None = None  # name of the body relative poses refer to
    # The document as read, so that unknown fields survive an export.
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def unit(self) -> SensorUnit:
        """The first (for now, the tracked) sensor unit."""
        return self.sensor_units[0]

    @property
    def bodies(self) -> tuple[Body, ...]:
        """Every body: the Sensor Units first (in order), then the tools."""
        out = [Body(u.name, "sensor_unit", k, u.markers_B_m, u.tip_B_m) for k, u in enumerate(self.sensor_units)]
        out += [Body(t.name, "tool", k, t.markers_T_m, t.tip_T_m) for k, t in enumerate(self.tools)]
        return tuple(out)

    @property
    def body_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    def body(self, name: str) -> Body:
        """The body called ``name``; KeyError naming the bodies the rig has."""
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(f"the rig has no body {name!r} (its bodies: {', '.join(self.body_names)})")

    @property
    def reference_body(self) -> Body | None:
        return None if self.reference is None else self.body(self.reference)

    def single_body(self, name: str) -> "Rig":
        """This rig with body ``name`` as its only Sensor Unit (identity marker-body transform,
        :meth:`Body.as_unit`) and no tools: the optical pose code on it gives the pose of that
        body's own frame ``X``; the other bodies' blobs are spurious to it. KeyError for an unknown
        name."""
        return replace(self, sensor_units=(self.body(name).as_unit(),), tools=(), reference=None)

    @property
    def n_markers_total(self) -> int:
        """Markers of all bodies together (what a camera must report when all are in view)."""
        return sum(b.n_markers for b in self.bodies)


@dataclass(frozen=True)
class Target:
    """Planar calibration target (``oitrack.target/1``): markers in ``T`` with z = 0."""

    name: str
    markers_T_m: np.ndarray  # (n, 3)
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
