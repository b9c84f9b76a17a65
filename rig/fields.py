"""Rig fields by path: the mapping between calibration results and the rig document.

A calibration is stored as a flat dict of rig field paths to JSON values, e.g.
``{"cameras[1].K": [[...]], "cameras[1].dist": [...]}`` or
``{"sensor_units[0].q_MB_wxyz": [...], "sensor_units[0].d_B_m": [...]}``.

Path grammar: dot-separated segments, each ``name`` or ``name[i]``
(``imu.noise.gyro_white_rad_s_rtHz``, ``cameras[1].R_Ci_C``).

:data:`KINDS` says which fields each calibration kind determines. The field
sets of the kinds are disjoint, so active versions of different kinds (and
targets) can be applied to a rig in any order with the same result.

Pure: documents are plain ``dict`` (``oitrack.rig/1``), never mutated; every
function returns new objects. Bad paths, kinds or indices raise
:class:`rig.io.RigError` naming the path; :func:`apply_fields` validates the
resulting document with :func:`rig.io.parse_rig`, so a bad calibration cannot
produce a bad rig.

API:

- :data:`KINDS` ``{name: KindSpec}``; :func:`kind_fields` ``(kind, index) -> [path]``;
  :func:`normalize_index` ``(kind, index) -> int``; :func:`classify` ``(path) -> (kind, index)``
- :func:`get_field` ``(doc, path)``; :func:`set_field` ``(doc, path, value) -> doc``
- :func:`apply_fields` ``(doc, fields) -> doc`` (validated)
- :func:`extract_fields` ``(doc, kind, index) -> {path: value}``
- :func:`targets` ``(doc) -> [(kind, index)]``: every calibration target the doc has
- :func:`diff_fields` ``(a, b) -> [{field, old, new, changed, max_abs_change[, angle_deg]}]``
"""
from __future__ import annotations

import copy
import math
import re
from typing import Any, Mapping

import numpy as np

from rig.io import RigError, parse_rig
from rig.kinds import KINDS, NOISE_FIELDS, PIVOT_KINDS, KindSpec  # noqa: F401 (re-exported)
from rotations import so3

_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")




def kind_spec(kind: str) -> KindSpec:
    """The :class:`KindSpec` of ``kind``; RigError for an unknown kind."""
    try:
        return KINDS[kind]
    except (KeyError, TypeError):
        raise RigError("(kind)", f"unknown calibration kind {kind!r}; known: {', '.join(KINDS)}") from None


def normalize_index(kind: str, index: int | None) -> int:
    """The canonical target index: 0 for single-target kinds (``None`` accepted), else checked."""
    spec = kind_spec(kind)
    if not spec.indexed:
        if index not in (None, 0):
            raise RigError("(index)", f"kind {kind!r} has a single target; index must be 0 or None, got {index!r}")
        return 0
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise RigError("(index)", f"kind {kind!r} needs an integer index into {spec.collection}, got {index!r}")
    if index < spec.min_index:
        raise RigError("(index)", f"kind {kind!r} needs index >= {spec.min_index}, got {index}")
    return int(index)


def kind_fields(kind: str, index: int | None = None) -> list[str]:
    """The concrete field paths that ``kind`` determines for target ``index``."""
    i = normalize_index(kind, index)
    return [t.format(i=i) for t in kind_spec(kind).fields]


def _template_regex(template: str) -> re.Pattern[str]:
    return re.compile("^" + re.escape(template).replace(re.escape("{i}"), r"(\d+)") + "$")


_CLASSIFIERS = [(spec, _template_regex(t)) for spec in KINDS.values() for t in spec.fields]


def classify(path: str) -> tuple[str, int]:
    """``(kind, index)`` of a calibration field path; RigError if it is none."""
    for spec, rx in _CLASSIFIERS:
        m = rx.match(path) if isinstance(path, str) else None
        if m:
            i = int(m.group(1)) if spec.indexed else 0
            if i >= spec.min_index:
                return spec.name, i
    raise RigError(str(path), "is not a calibration field (see rig.fields.KINDS)")


def _parse_path(path: str) -> list[str | int]:
    if not isinstance(path, str) or not path:
        raise RigError(str(path), "a field path must be a non-empty string like 'cameras[1].K'")
    steps: list[str | int] = []
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise RigError(path, f"malformed path segment {seg!r} (expected name or name[index])")
        steps.append(m.group(1))
        if m.group(2) is not None:
            steps.append(int(m.group(2)))
    return steps


def _step(node: Any, step: str | int, path: str) -> Any:
    if isinstance(step, int):
        if not isinstance(node, list):
            raise RigError(path, "no such field (indexing something that is not a list)")
        if step >= len(node):
            raise RigError(path, f"no such field (index {step} out of range, the list has {len(node)})")
        return node[step]
    if isinstance(node, list):
        raise RigError(path, f"no such field (a list comes before {step!r}: index it, like cameras[0].K)")
    if not isinstance(node, dict) or step not in node:
        raise RigError(path, "no such field")
    return node[step]


def get_field(doc: Mapping[str, Any], path: str) -> Any:
    """The value at ``path`` (a deep copy)."""
    node: Any = doc
    for step in _parse_path(path):
        node = _step(node, step, path)
    return copy.deepcopy(node)


def to_json_value(value: Any, path: str = "(value)") -> Any:
    """Plain JSON value: numpy arrays/scalars become lists/numbers, tuples lists; non-finite refused."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise RigError(path, f"contains a non-finite number ({value})")
        return value
    if isinstance(value, (list, tuple)):
        return [to_json_value(v, path) for v in value]
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v, f"{path}.{k}") for k, v in value.items()}
    raise RigError(path, f"is not JSON data (got {type(value).__name__})")


def set_field(doc: Mapping[str, Any], path: str, value: Any) -> dict:
    """A copy of ``doc`` with ``path`` set to ``value`` (as JSON). Every container on the way
    must exist; only the last key of an object may be new."""
    steps = _parse_path(path)
    out = copy.deepcopy(dict(doc))
    node: Any = out
    for step in steps[:-1]:
        node = _step(node, step, path)
    last = steps[-1]
    v = to_json_value(value, path)
    if isinstance(last, int):
        _step(node, last, path)  # must exist
        node[last] = v
    else:
        if not isinstance(node, dict):
            raise RigError(path, "no such field (parent is not an object)")
        node[last] = v
    return out


def _check_target(doc: Mapping[str, Any], kind: str, index: int, path: str) -> None:
    spec = KINDS[kind]
    if spec.indexed:
        coll = doc.get(spec.collection) if isinstance(doc, Mapping) else None
        n = len(coll) if isinstance(coll, list) else 0
        if index >= n:
            raise RigError(path, f"the rig has no {spec.collection}[{index}] (it has {n})")


def apply_fields(doc: Mapping[str, Any], fields: Mapping[str, Any]) -> dict:
    """A copy of ``doc`` with every calibration field of ``fields`` set, validated with ``parse_rig``.

    Raises RigError naming the field for a path that is no calibration field, a target the rig
    lacks (``cameras[5]``), or a value that makes the rig invalid.
    """
    if not isinstance(fields, Mapping):
        raise RigError("(fields)", "must be a mapping of field path to value")
    out = copy.deepcopy(dict(doc))
    for path, value in fields.items():
        kind, index = classify(path)
        _check_target(out, kind, index, path)
        out = set_field(out, path, value)
    parse_rig(out)
    return out


def extract_fields(doc: Mapping[str, Any], kind: str, index: int | None = None) -> dict[str, Any]:
    """``{path: value}`` of the fields ``kind`` determines for target ``index`` in ``doc`` (an
    optional kind's fields only where the document has them)."""
    paths = kind_fields(kind, index)
    _check_target(doc, kind, normalize_index(kind, index), paths[0])
    if KINDS[kind].optional:
        out = {}
        for p in paths:
            try:
                v = get_field(doc, p)
            except RigError:
                continue
            if v is not None:
                out[p] = v
        return out
    return {p: get_field(doc, p) for p in paths}


def targets(doc: Mapping[str, Any]) -> list[tuple[str, int]]:
    """Every ``(kind, index)`` the document has a target for, in :data:`KINDS` order."""
    out = []
    for spec in KINDS.values():
        if spec.indexed:
            coll = doc.get(spec.collection)
            n = len(coll) if isinstance(coll, list) else 0
            out.extend((spec.name, i) for i in range(spec.min_index, n))
        else:
            out.append((spec.name, 0))
    return out


def _numeric(v: Any) -> np.ndarray | None:
    if v is None or isinstance(v, (str, bool)):
        return None
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.dtype.kind == "f" else None


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    # Rig files round rotations to ~6 digits; project onto SO(3) (polar decomposition) so the
    # angle between two rounded matrices is not polluted by the rounding.
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad, [0, pi]) of the relative rotation ``R_a^T R_b``."""
    R = _nearest_rotation(np.asarray(R_a, float)).T @ _nearest_rotation(np.asarray(R_b, float))
    return quat_angle_rad(np.array([1.0, 0.0, 0.0, 0.0]), so3.rot_to_quat(R))


def quat_angle_rad(q_a: np.ndarray, q_b: np.ndarray) -> float:
    """Angle (rad, [0, pi]) of ``q_a^-1 * q_b``; ``atan2`` form, accurate near 0 (unlike ``acos``)."""
    qa = np.asarray(q_a, float) / np.linalg.norm(q_a)
    qb = np.asarray(q_b, float) / np.linalg.norm(q_b)
    d = so3.quat_mul(so3.quat_conj(qa), qb)
    return 2.0 * math.atan2(float(np.linalg.norm(d[1:])), abs(float(d[0])))


def _leaf(path: str) -> str:
    return path.rsplit(".", 1)[-1].split("[", 1)[0]


def diff_fields(a: Mapping[str, Any], b: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Field-by-field comparison of two field dicts (old ``a``, new ``b``).

    One entry per path in either, sorted: ``{field, old, new, changed, max_abs_change}``;
    ``max_abs_change`` is ``max |new - old|`` element-wise for numeric values of equal shape
    (else ``None``). Rotation matrices (``R_...``, 3x3) and quaternions (``..._wxyz``, 4) also get
    ``angle_deg``, the angle of the relative rotation.
    """
    out: list[dict[str, Any]] = []
    for path in sorted(set(a) | set(b)):
        old, new = a.get(path), b.get(path)
        entry: dict[str, Any] = {"field": path, "old": copy.deepcopy(old), "new": copy.deepcopy(new),
                                 "changed": old != new or (path in a) != (path in b), "max_abs_change": None}
        x, y = _numeric(old), _numeric(new)
        if x is not None and y is not None and x.shape == y.shape:
            entry["max_abs_change"] = float(np.max(np.abs(y - x))) if x.size else 0.0
            leaf = _leaf(path)
            if leaf.startswith("R_") and x.shape == (3, 3):
                entry["angle_deg"] = math.degrees(rotation_angle_rad(x, y))
            elif leaf.endswith("_wxyz") and x.shape == (4,):
                entry["angle_deg"] = math.degrees(quat_angle_rad(x, y))
        out.append(entry)
    return out


__all__ = ["KINDS", "KindSpec", "PIVOT_KINDS", "kind_spec", "NOISE_FIELDS", "normalize_index", "kind_fields", "classify", "get_field",
           "set_field", "apply_fields", "extract_fields", "targets", "diff_fields", "to_json_value",
           "rotation_angle_rad", "quat_angle_rad"]
