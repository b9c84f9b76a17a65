"""Read, validate and write rig files (``oitrack.rig/1``) and targets (``oitrack.target/1``).

A bad file raises :class:`RigError` naming the field (``cameras[1].R_Ci_C``) and
what is wrong (missing, shape, orthonormality, unit quaternion, sign). Unknown
extra fields are kept: :func:`rig_to_dict` writes the known fields over the
document that was read.

Several bodies (optional fields, ``shared/rigs/README.md``): ``tools[k]`` (``name``,
``markers_T_m``, optional ``tip_T_m``), ``sensor_units[k].tip_B_m``, ``reference``,
``cameras[i].max_blobs``. Refused: two bodies with one name, a ``reference`` that names
no body, two marker models a frame cannot tell apart (:mod:`rig.separation`, the error
names both), and a camera that reports fewer blobs than the rig has markers
(``max_blobs``: every body may be in view at once, and a capped sensor drops blobs
by its own order, so the tracker could not rely on any body being served).

Lazy imports (deliberate): :mod:`rig.separation` (it projects through :mod:`fusion.camera`; fusion
imports rig: a package cycle at module level).
"""
from __future__ import annotations

import copy
import json
import os
import tempfile
from importlib import resources
from pathlib import Path
from typing import Any
from dataclasses import replace

import numpy as np

from rotations import so3
from rig.model import (
    RIG_SCHEMA,
    TARGET_SCHEMA,
    Camera,
    FilterTuning,
    PROTOCOL_MAX_BLOBS,
    Imu,
    ImuNoise,
    Rig,
    SensorUnit,
    Target,
    Tool,
)

UNIT_QUAT_TOL = 1e-5
ORTHO_TOL = 1e-5
# |cameras[i].time_offset_s| above this is not a latency but a wrong clock (the filter's
# out-of-sequence history reaches back 0.3 s; a frame later than that could never be used)
MAX_TIME_OFFSET_S = 0.25


class RigError(ValueError):
    """A rig or target document is invalid; ``field`` names the offending field."""

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


def _get(d: Any, key: str, path: str) -> Any:
    if not isinstance(d, dict):
        raise RigError(path, "must be an object")
    if key not in d:
        raise RigError(f"{path}.{key}" if path else key, "missing")
    return d[key]


def _array(value: Any, shape: tuple[int, ...], path: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise RigError(path, f"must be a numeric array of shape {list(shape)}") from None
    if a.shape != shape:
        raise RigError(path, f"has shape {list(a.shape)}, expected {list(shape)}")
    if not np.all(np.isfinite(a)):
        raise RigError(path, "contains a non-finite number")
    return a


def _number(value: Any, path: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RigError(path, "must be a number")
    v = float(value)
    if not np.isfinite(v):
        raise RigError(path, "must be finite")
    if positive and v <= 0.0:
        raise RigError(path, f"must be positive, got {v}")
    if nonneg and v < 0.0:
        raise RigError(path, f"must not be negative, got {v}")
    return v


def _rotation(value: Any, path: str) -> np.ndarray:
    R = _array(value, (3, 3), path)
    if not np.allclose(R.T @ R, np.eye(3), atol=ORTHO_TOL):
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        raise RigError(path, f"is not orthonormal (max |R^T R - I| = {err:.2e})")
    if np.linalg.det(R) < 0:
        raise RigError(path, "has determinant -1 (a reflection, not a rotation)")
    return R


def _unit_quat(value: Any, path: str) -> np.ndarray:
    q = _array(value, (4,), path)
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > UNIT_QUAT_TOL:
        raise RigError(path, f"is not a unit quaternion (norm {n:.6f})")
    # renormalise only what is not already unit to rounding, so that export round-trips exactly
    return q if abs(n - 1.0) < 1e-12 else q / n


def _string(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise RigError(path, "must be a string")
    return value


def parse_camera(d: Any, path: str) -> Camera:
    width = _number(_get(d, "width", path), f"{path}.width", positive=True)
    height = _number(_get(d, "height", path), f"{path}.height", positive=True)
    K = _array(_get(d, "K", path), (3, 3), f"{path}.K")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RigError(f"{path}.K", "focal lengths K[0][0] and K[1][1] must be positive")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0.0:
        raise RigError(f"{path}.K", "must be upper triangular with last row [0, 0, 1]")
    if K[0, 1] != 0.0:
        raise RigError(f"{path}.K", "has skew K[0][1] != 0, which the OpenCV camera model does not have")
    dist = _array(_get(d, "dist", path), (5,), f"{path}.dist")
    R = _rotation(_get(d, "R_Ci_C", path), f"{path}.R_Ci_C")
    t = _array(_get(d, "t_Ci_C_m", path), (3,), f"{path}.t_Ci_C_m")
    name = _string(d.get("name", path), f"{path}.name")
    max_blobs = PROTOCOL_MAX_BLOBS
    if "max_blobs" in d:
        mb = d["max_blobs"]
        if isinstance(mb, bool) or not isinstance(mb, (int, float)) or mb != int(mb) or not 1 <= mb <= PROTOCOL_MAX_BLOBS:
            raise RigError(f"{path}.max_blobs", f"must be a whole number 1..{PROTOCOL_MAX_BLOBS} (the wire "
                           f"protocol's limit), got {mb!r}")
        max_blobs = int(mb)
    offset = 0.0
    if "time_offset_s" in d:  # optional (shared/rigs/README.md): stamp minus exposure time
        offset = _number(d["time_offset_s"], f"{path}.time_offset_s")
        if abs(offset) > MAX_TIME_OFFSET_S:
            raise RigError(f"{path}.time_offset_s", f"is {offset:g} s; an exposure-to-stamp latency must be within "
                                                    f"+-{MAX_TIME_OFFSET_S:g} s (a clock error is not a latency)")
    return Camera(name=name, width=int(width), height=int(height), K=K, dist=dist, R_Ci_C=R, t_Ci_C_m=t,
                  max_blobs=max_blobs, time_offset_s=offset)


def _markers(value: Any, path: str) -> np.ndarray:
    """A marker model: at least 3 and at most 16 finite ``[x, y, z]`` points, 1 mm apart or more."""
    try:
        m = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise RigError(path, "must be a list of [x, y, z] points") from None
    if m.ndim != 2 or m.shape[1] != 3:
        raise RigError(path, "must be a list of [x, y, z] points")
    if m.shape[0] < 3:
        raise RigError(path, f"needs at least 3 markers, got {m.shape[0]}")
    if not np.all(np.isfinite(m)):
        raise RigError(path, "contains a non-finite number")
    if m.shape[0] > PROTOCOL_MAX_BLOBS:
        raise RigError(path, f"at most {PROTOCOL_MAX_BLOBS} markers (a camera frame carries at most "
                       f"{PROTOCOL_MAX_BLOBS} blobs)")
    dmin = min(np.linalg.norm(m[i] - m[j]) for i in range(len(m)) for j in range(i + 1, len(m)))
    if dmin < 1e-3:
        raise RigError(path, "two markers are closer than 1 mm")
    return m


def _tip(d: dict, key: str, path: str) -> np.ndarray | None:
    if key not in d or d[key] is None:
        return None
    return _array(d[key], (3,), f"{path}.{key}")


def parse_tool(d: Any, path: str) -> Tool:
    if not isinstance(d, dict):
        raise RigError(path, "must be an object")
    name = _string(_get(d, "name", path), f"{path}.name")
    if not name.strip():
        raise RigError(f"{path}.name", "must not be empty")
    return Tool(name=name, markers_T_m=_markers(_get(d, "markers_T_m", path), f"{path}.markers_T_m"),
                tip_T_m=_tip(d, "tip_T_m", path))


def _check_bodies(rig: Rig) -> None:
    """Names unique, ``reference`` a body, marker models apart, cameras that can report every marker."""
    from rig.separation import body_separations

    seen: dict[str, str] = {}
    for b in rig.bodies:
        if b.name in seen:
            raise RigError(f"{b.path}.name", f"duplicate body name {b.name!r} (also {seen[b.name]}.name): "
                           "every Sensor Unit and tool needs its own name")
        seen[b.name] = b.path
    if rig.reference is not None and rig.reference not in seen:
        raise RigError("reference", f"names no body: {rig.reference!r} (the bodies: {', '.join(seen)})")
    n = rig.n_markers_total
    for i, c in enumerate(rig.cameras):
        if c.max_blobs < n:
            per = ", ".join(f"{b.name} {b.n_markers}" for b in rig.bodies)
            raise RigError(f"cameras[{i}].max_blobs", f"camera {c.name!r} reports at most {c.max_blobs} blobs per "
                           f"frame but the rig has {n} markers that may be in view at once ({per}): it cannot "
                           "serve this rig")
    if len(rig.bodies) < 2:
        return
    paths = {b.name: b.path for b in rig.bodies}
    for s in body_separations(rig.bodies, rig.cameras):
        if s.alike:
            field = "markers_T_m" if paths[s.a].startswith("tools") else "markers_M_m"
            raise RigError(f"{paths[s.a]}.{field}",
                           f"marker models of {s.a!r} and {s.b!r} are too alike: all {len(s.a_markers)} markers "
                           f"of {s.a!r} fit markers {list(s.b_markers)} of {s.b!r} to {s.rms_m * 1e3:.2f} mm RMS, "
                           f"under {s.threshold_m * 1e3:.2f} mm (5 sigma of a triangulated marker at 1 m): a "
                           "frame cannot tell them apart")


def parse_rig(doc: Any) -> Rig:
    """Validate a parsed JSON document and build a :class:`Rig`."""
    if not isinstance(doc, dict):
        raise RigError("(document)", "must be a JSON object")
    schema = _get(doc, "schema", "")
    if schema != RIG_SCHEMA:
        raise RigError("schema", f"must be {RIG_SCHEMA!r}, got {schema!r}")
    name = _string(doc.get("name", ""), "name")
    g = _array(_get(doc, "gravity_C_m_s2", ""), (3,), "gravity_C_m_s2")
    gn = float(np.linalg.norm(g))
    if not 9.0 < gn < 10.5:
        raise RigError("gravity_C_m_s2", f"has magnitude {gn:.3f} m/s^2, expected about 9.81")

    cams_doc = _get(doc, "cameras", "")
    if not isinstance(cams_doc, list) or len(cams_doc) < 1:
        raise RigError("cameras", "must be a non-empty list")
    cameras = tuple(parse_camera(c, f"cameras[{i}]") for i, c in enumerate(cams_doc))
    c0 = cameras[0]
    if not np.allclose(c0.R_Ci_C, np.eye(3), atol=1e-9) or not np.allclose(c0.t_Ci_C_m, 0.0, atol=1e-12):
        raise RigError("cameras[0]", "the reference camera must have R_Ci_C = I and t_Ci_C_m = 0")

    imu_d = _get(doc, "imu", "")
    noise_d = _get(imu_d, "noise", "imu")
    noise = ImuNoise(**{
        k: _number(_get(noise_d, k, "imu.noise"), f"imu.noise.{k}", nonneg=True)
        for k in ("accel_white_m_s2_rtHz", "accel_bias_walk_m_s3_rtHz", "gyro_white_rad_s_rtHz", "gyro_bias_walk_rad_s2_rtHz")
    })
    A = _array(_get(imu_d, "accel_A", "imu"), (3, 3), "imu.accel_A")
    if abs(np.linalg.det(A)) < 1e-6:
        raise RigError("imu.accel_A", "is singular")
    imu = Imu(
        model=str(imu_d.get("model", "")),
        rate_hz=_number(_get(imu_d, "rate_hz", "imu"), "imu.rate_hz", positive=True),
        gyro_lsb_rad_s=_number(_get(imu_d, "gyro_lsb_rad_s", "imu"), "imu.gyro_lsb_rad_s", positive=True),
        accel_lsb_m_s2=_number(_get(imu_d, "accel_lsb_m_s2", "imu"), "imu.accel_lsb_m_s2", positive=True),
        accel_A=A,
        accel_bias_m_s2=_array(_get(imu_d, "accel_bias_m_s2", "imu"), (3,), "imu.accel_bias_m_s2"),
        gyro_bias_rad_s=_array(_get(imu_d, "gyro_bias_rad_s", "imu"), (3,), "imu.gyro_bias_rad_s"),
        gyro_g_sensitivity_rad_s_per_m_s2=_array(
            _get(imu_d, "gyro_g_sensitivity_rad_s_per_m_s2", "imu"), (3, 3), "imu.gyro_g_sensitivity_rad_s_per_m_s2"),
        noise=noise,
    )
    cam_rate = _number(_get(doc, "camera_rate_hz", ""), "camera_rate_hz", positive=True)

    units_d = _get(doc, "sensor_units", "")
    if not isinstance(units_d, list) or len(units_d) < 1:
        raise RigError("sensor_units", "must be a non-empty list")
    units = []
    for k, u in enumerate(units_d):
        p = f"sensor_units[{k}]"
        if not isinstance(u, dict):
            raise RigError(p, "must be an object")
        m = _markers(_get(u, "markers_M_m", p), f"{p}.markers_M_m")
        units.append(SensorUnit(
            name=_string(u.get("name", f"unit{k}"), f"{p}.name"),
            markers_M_m=m,
            q_MB_wxyz=_unit_quat(_get(u, "q_MB_wxyz", p), f"{p}.q_MB_wxyz"),
            d_B_m=_array(_get(u, "d_B_m", p), (3,), f"{p}.d_B_m"),
            tip_B_m=_tip(u, "tip_B_m", p),
        ))
    tools_d = doc.get("tools", [])
    if not isinstance(tools_d, list):
        raise RigError("tools", "must be a list of tools")
    tools = tuple(parse_tool(t, f"tools[{k}]") for k, t in enumerate(tools_d))
    reference = doc.get("reference")
    if reference is not None:
        reference = _string(reference, "reference")
    filt_d = _get(doc, "filter", "")
    filt = FilterTuning(pixel_noise_px_rtHz=_number(
        _get(filt_d, "pixel_noise_px_rtHz", "filter"), "filter.pixel_noise_px_rtHz", positive=True))
    rig = Rig(name=name, gravity_C_m_s2=g, cameras=cameras, imu=imu, camera_rate_hz=cam_rate,
              sensor_units=tuple(units), filter=filt, tools=tools, reference=reference, raw=copy.deepcopy(doc))
    _check_bodies(rig)
    return rig


def _read_json(path: str | Path) -> Any:
    p = Path(path)
    if not p.is_file():
        raise RigError("(file)", f"no such file: {p}")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise RigError("(file)", f"{p} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except UnicodeDecodeError:
        raise RigError("(file)", f"{p} is not UTF-8 text") from None


def load_rig(path: str | Path | None = None) -> Rig:
    """Load and validate a rig file; ``None`` gives the built-in thesis rig."""
    if path is None:
        return default_rig()
    return parse_rig(_read_json(path))


def default_rig() -> Rig:
    """The thesis reference rig (``shared/rigs/thesis-rig.json``), the built-in default."""
    text = resources.files("rig").joinpath("data/thesis-rig.json").read_text(encoding="utf-8")
    return parse_rig(json.loads(text))


def _list(a: np.ndarray) -> Any:
    return np.asarray(a, dtype=float).tolist()


def camera_to_dict(c: Camera, base: dict | None = None) -> dict:
    d = copy.deepcopy(base) if isinstance(base, dict) else {}
    d.update(name=c.name, width=c.width, height=c.height, K=_list(c.K), dist=_list(c.dist),
             R_Ci_C=_list(c.R_Ci_C), t_Ci_C_m=_list(c.t_Ci_C_m))
    _optional(d, "max_blobs", c.max_blobs, c.max_blobs != PROTOCOL_MAX_BLOBS)
    _optional(d, "time_offset_s", float(c.time_offset_s), c.time_offset_s != 0.0)  # a rig without latency stays as it was
    return d


def _optional(d: dict, key: str, value: Any, present: bool) -> None:
    """Write an optional field when it is set (or was in the source document); drop it when unset."""
    if value is None:
        d.pop(key, None)
    elif present or key in d:
        d[key] = value


def _item(raw: Any, k: int) -> dict:
    return copy.deepcopy(raw[k]) if isinstance(raw, list) and k < len(raw) and isinstance(raw[k], dict) else {}


def rig_to_dict(rig: Rig) -> dict:
    """The rig as an ``oitrack.rig/1`` document, unknown fields of the source kept."""
    d = copy.deepcopy(rig.raw) if rig.raw else {}
    d["schema"] = RIG_SCHEMA
    d["name"] = rig.name
    d["gravity_C_m_s2"] = _list(rig.gravity_C_m_s2)
    raw_cams = d.get("cameras") if isinstance(d.get("cameras"), list) else []
    d["cameras"] = [camera_to_dict(c, raw_cams[i] if i < len(raw_cams) else None) for i, c in enumerate(rig.cameras)]
    imu = d.get("imu") if isinstance(d.get("imu"), dict) else {}
    imu.update(model=rig.imu.model, rate_hz=rig.imu.rate_hz, gyro_lsb_rad_s=rig.imu.gyro_lsb_rad_s,
               accel_lsb_m_s2=rig.imu.accel_lsb_m_s2, accel_A=_list(rig.imu.accel_A),
               accel_bias_m_s2=_list(rig.imu.accel_bias_m_s2), gyro_bias_rad_s=_list(rig.imu.gyro_bias_rad_s),
               gyro_g_sensitivity_rad_s_per_m_s2=_list(rig.imu.gyro_g_sensitivity_rad_s_per_m_s2))
    noise = imu.get("noise") if isinstance(imu.get("noise"), dict) else {}
    noise.update(vars(rig.imu.noise))
    imu["noise"] = noise
    d["imu"] = imu
    d["camera_rate_hz"] = rig.camera_rate_hz
    raw_units = d.get("sensor_units") if isinstance(d.get("sensor_units"), list) else []
    units = []
    for k, u in enumerate(rig.sensor_units):
        ud = _item(raw_units, k)
        ud.update(name=u.name, markers_M_m=_list(u.markers_M_m), q_MB_wxyz=_list(u.q_MB_wxyz), d_B_m=_list(u.d_B_m))
        _optional(ud, "tip_B_m", None if u.tip_B_m is None else _list(u.tip_B_m), True)
        units.append(ud)
    d["sensor_units"] = units
    tools = []
    for k, t in enumerate(rig.tools):
        td = _item(d.get("tools"), k)
        td.update(name=t.name, markers_T_m=_list(t.markers_T_m))
        _optional(td, "tip_T_m", None if t.tip_T_m is None else _list(t.tip_T_m), True)
        tools.append(td)
    if tools or "tools" in d:
        d["tools"] = tools
    _optional(d, "reference", rig.reference, True)
    filt = d.get("filter") if isinstance(d.get("filter"), dict) else {}
    filt["pixel_noise_px_rtHz"] = rig.filter.pixel_noise_px_rtHz
    d["filter"] = filt
    return d


def write_rig_doc(doc: dict, path: str | Path) -> None:
    """Write a rig document as JSON atomically: a temporary file in the same folder, flushed to
    disk, then renamed over ``path`` (a crash leaves the old file or the new one, never half)."""
    p = Path(path)
    data = (json.dumps(doc, indent=1, allow_nan=False) + "\n").encode("utf-8")
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def save_rig(rig: Rig, path: str | Path) -> None:
    """Write the rig atomically (:func:`write_rig_doc`)."""
    write_rig_doc(rig_to_dict(rig), path)


def parse_target(doc: Any) -> Target:
    if not isinstance(doc, dict):
        raise RigError("(document)", "must be a JSON object")
    schema = _get(doc, "schema", "")
    if schema != TARGET_SCHEMA:
        raise RigError("schema", f"must be {TARGET_SCHEMA!r}, got {schema!r}")
    m = np.asarray(_get(doc, "markers_T_m", ""), dtype=float)
    if m.ndim != 2 or m.shape[1] != 3:
        raise RigError("markers_T_m", "must be a list of [x, y, 0] points")
    if m.shape[0] < 4:
        raise RigError("markers_T_m", f"needs at least 4 markers, got {m.shape[0]}")
    if not np.all(np.isfinite(m)):
        raise RigError("markers_T_m", "contains a non-finite number")
    if np.any(np.abs(m[:, 2]) > 1e-9):
        raise RigError("markers_T_m", "the target must be planar (z = 0 for every marker)")
    return Target(name=str(doc.get("name", "")), markers_T_m=m, raw=copy.deepcopy(doc))


def load_target(path: str | Path | None = None) -> Target:
    """Load a target file; ``None`` gives the built-in four-LED target."""
    if path is None:
        text = resources.files("rig").joinpath("data/target-4led.json").read_text(encoding="utf-8")
        return parse_target(json.loads(text))
    return parse_target(_read_json(path))


def rig_with(rig: Rig, **changes: Any) -> Rig:
    """A copy of ``rig`` with dataclass fields replaced (raw document kept)."""
    return replace(rig, **changes)


__all__ = ["RigError", "parse_rig", "load_rig", "default_rig", "rig_to_dict", "save_rig",
           "parse_target", "load_target", "rig_with", "write_rig_doc", "so3"]
