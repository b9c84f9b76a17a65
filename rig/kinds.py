"""The calibration kinds and the rig fields each determines (no numpy: the CLI's ``--help`` lists them).

:data:`KINDS` ``{name: KindSpec}``, in the order the store, the wizards and the CLI list them; the
field sets of the kinds are disjoint (:mod:`rig.fields` maps results onto a rig document by these
templates). :data:`PIVOT_KINDS`: a body kind (:class:`rig.model.Body`) -> its pivot calibration.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KindSpec:
    """One calibration kind: the field templates it determines (``{i}`` = target index).

    ``collection`` is the list the index refers to (``cameras``, ``sensor_units``, ``tools``) or
    ``None`` for a kind with a single target (its index is always 0). ``optional``: the rig may
    lack the fields (a tool tip before its pivot calibration); :func:`rig.fields.extract_fields` then
    leaves them out.
    """

    name: str
    fields: tuple[str, ...]
    collection: str | None
    min_index: int
    description: str
    optional: bool = False

    @property
    def indexed(self) -> bool:
        return self.collection is not None


NOISE_FIELDS = ("accel_white_m_s2_rtHz", "accel_bias_walk_m_s3_rtHz",
                "gyro_white_rad_s_rtHz", "gyro_bias_walk_rad_s2_rtHz")

KINDS: dict[str, KindSpec] = {k.name: k for k in (
    KindSpec("camera", ("cameras[{i}].K", "cameras[{i}].dist"), "cameras", 0,
             "intrinsics of camera i (thesis 5.4.1.1)"),
    KindSpec("stereo", ("cameras[{i}].R_Ci_C", "cameras[{i}].t_Ci_C_m"), "cameras", 1,
             "extrinsics of camera i >= 1 w.r.t. the reference camera 0 (thesis 5.4.1.2)"),
    KindSpec("accel", ("imu.accel_A", "imu.accel_bias_m_s2"), None, 0,
             "accelerometer misalignment/scale and bias (thesis 3.10, 5.4.2)"),
    KindSpec("gyro", ("imu.gyro_bias_rad_s", "imu.gyro_g_sensitivity_rad_s_per_m_s2"), None, 0,
             "gyroscope bias and g-sensitivity (thesis 5.4.3)"),
    KindSpec("marker_body", ("sensor_units[{i}].q_MB_wxyz", "sensor_units[{i}].d_B_m"), "sensor_units", 0,
             "marker-body transform of sensor unit i (thesis 5.4.4)"),
    KindSpec("noise", tuple(f"imu.noise.{n}" for n in NOISE_FIELDS), None, 0,
             "IMU white-noise and bias random-walk densities (thesis 2.2.5, 5.1.5.3)"),
    KindSpec("gravity", ("gravity_C_m_s2",), None, 0, "gravity in the reference camera frame C"),
    KindSpec("pivot", ("tools[{i}].tip_T_m",), "tools", 0,
             "tip of tool i in its frame T (pivot calibration)", optional=True),
    KindSpec("pivot_unit", ("sensor_units[{i}].tip_B_m",), "sensor_units", 0,
             "tip of the tool of sensor unit i in its body frame B (pivot calibration)", optional=True),
    KindSpec("time_offset", ("cameras[{i}].time_offset_s",), "cameras", 0,
             "exposure-to-stamp latency of camera i: a frame stamped t shows the scene at t - offset",
             optional=True),
)}
PIVOT_KINDS = {"tool": "pivot", "sensor_unit": "pivot_unit"}  # rig.model.Body.kind -> calibration kind
