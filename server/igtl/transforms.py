"""The transform layer: tracked bodies -> named OpenIGTLink transforms (PLUS naming, mm).

Input, per estimate, a list of :class:`BodyEstimate` ``(name, pose in C, covariance, status,
tip?)``; output the :class:`NamedTransform` list a client receives:

- ``<Body>ToTracker`` for every body: the pose in the tracker frame, which is the reference
  camera frame ``C`` (``v_C = M v_Body``);
- with a reference body named by the rig (``reference``), ``<Body>ToReference`` for every
  other body and ``<Body>TipToReference`` for those with a tip (the tip frame has the
  body's axes and its origin at the tip, PLUS's ``StylusTip``); without a reference,
  ``<Body>TipToTracker`` for bodies with a tip.

Body names become PLUS frame names: CamelCase letters and digits (``"tool"`` -> ``Tool``,
``"patient reference"`` -> ``PatientReference``), so that ``XToY`` parses in PLUS and Slicer.
Translations are in **millimetres** (Slicer's unit); the 6x6 covariance that goes with a
transform is ``[dp (mm), dtheta (rad)]`` in the transform's "To" frame with the attitude error
as a left perturbation ``R_true = Exp(dtheta) R`` (``fusion/types.py``, ``fusion/relative.py``).

Validity (OpenIGTLink ``TransformStatus`` ``OK`` / ``INVALID``, as PLUS): a body's pose is valid
while it is ``tracking``, and while ``coasting`` (no marker seen, IMU only) as long as its own
position uncertainty ``sqrt(trace P_pp)`` stays within ``coast_max_sigma_m``; never when lost,
initialising or not finite. The tracker itself calls a body coasting after 0.1 s without a
marker and lost after 1 s of coasting; a second of IMU-only dead reckoning is centimetres, which
PLUS would never call ``OK``, so the bound here is on the covariance, not on a time. The default,
2 mm (the usual accuracy asked of surgical navigation), keeps an occlusion of about 0.15 s valid
with the thesis rig's accelerometer (its position bound passes 5 mm after 0.26 s without markers,
``bench/README.md``). While tracking, the tracker's word is taken: its covariance right after
initialisation is large but the optical tracker's is 25x too large throughout (same README), so
a bound on it would reject good poses. A relative transform is valid when both bodies are.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from fusion import so3
from fusion.relative import relative_pose, tip_pose

M_TO_MM = 1000.0
_SCALE = np.array([M_TO_MM] * 3 + [1.0] * 3)
TRACKER = "Tracker"
REFERENCE = "Reference"


@dataclass(frozen=True)
class BodyEstimate:
    """One tracked body at one instant (the input of the transform layer)."""

    name: str  # body name as in the rig (free text)
    p_C_m: np.ndarray  # origin of the body in C
    R_XC: np.ndarray  # (3, 3) maps body vectors to C
    P_pose: np.ndarray | None  # (6, 6) [dp_C, dtheta_C] (m, rad), None if unknown
    status: str  # "tracking", "coasting", "lost", "initialising", ... (TrackStatus values)
    tip_X_m: np.ndarray | None = None  # tool tip in the body frame


@dataclass(frozen=True)
class NamedTransform:
    """One OpenIGTLink transform: ``name`` (PLUS style), 4x4 matrix in mm, covariance, validity."""

    name: str
    M_mm: np.ndarray  # (4, 4), translation in mm
    P_mm_rad: np.ndarray | None  # (6, 6) [dp (mm), dtheta (rad)] in the "To" frame
    valid: bool
    status: str  # why (the body's status, or "reference <status>")
    body: str  # the frame name of the body it belongs to


def frame_name(body_name: str) -> str:
    """PLUS frame name of a body: CamelCase letters and digits; ``Body`` if nothing is left."""
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", str(body_name)) if p]
    name = "".join(p[0].upper() + p[1:] for p in parts)
    if not name or not name[0].isalpha():
        name = "Body" + name
    return name


def position_sigma_m(P_pose) -> float:
    """``sqrt(trace P_pp)``: the RMS 3-D position uncertainty (inf when unknown or not finite)."""
    if P_pose is None:
        return math.inf
    tr = float(np.trace(np.asarray(P_pose)[:3, :3]))
    return math.sqrt(tr) if math.isfinite(tr) and tr >= 0 else math.inf


def body_valid(b: BodyEstimate, coast_max_sigma_m: float) -> bool:
    """The validity rule of the module doc."""
    if not (np.all(np.isfinite(b.p_C_m)) and np.all(np.isfinite(b.R_XC))):
        return False
    if b.status == "tracking":
        return True
    if b.status == "coasting":
        return position_sigma_m(b.P_pose) <= coast_max_sigma_m
    return False


def _matrix_mm(p_m, R) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = np.asarray(p_m, dtype=float) * M_TO_MM
    return M


def _cov_mm(P) -> np.ndarray | None:
    if P is None:
        return None
    P = np.asarray(P, dtype=float)
    if P.shape != (6, 6) or not np.all(np.isfinite(P)):
        return None
    return P * np.outer(_SCALE, _SCALE)


def _finite_P(P):
    return P if P is not None and np.all(np.isfinite(P)) else None


def _relative(b: BodyEstimate, ref: BodyEstimate, P_b, P_ref):
    """``(p_X_R, R_XR, P or None)`` by :func:`fusion.relative.relative_pose` (which wants finite covariances)."""
    if not (np.all(np.isfinite(b.p_C_m)) and np.all(np.isfinite(b.R_XC)) and np.all(np.isfinite(ref.p_C_m))
            and np.all(np.isfinite(ref.R_XC))):
        return np.full(3, np.nan), np.full((3, 3), np.nan), None
    have_P = P_b is not None and P_ref is not None
    rel = relative_pose(b.p_C_m, so3.rot_to_quat(b.R_XC), P_b if have_P else np.zeros((6, 6)),
                        ref.p_C_m, so3.rot_to_quat(ref.R_XC), P_ref if have_P else np.zeros((6, 6)))
    return rel.p_R, rel.R_XR, rel.P_pose if have_P else None


def named_transforms(bodies: list[BodyEstimate], reference: str | None = None,
                     coast_max_sigma_m: float = 2e-3) -> list[NamedTransform]:
    """The transforms of one estimate (module doc); ``reference``: the rig's reference body name."""
    out: list[NamedTransform] = []
    valid = {b.name: body_valid(b, coast_max_sigma_m) for b in bodies}
    ref = next((b for b in bodies if reference is not None and b.name == reference), None)
    for b in bodies:
        fn = frame_name(b.name)
        P = _finite_P(b.P_pose)
        out.append(NamedTransform(f"{fn}To{TRACKER}", _matrix_mm(b.p_C_m, b.R_XC), _cov_mm(P), valid[b.name],
                                  b.status, fn))
        if ref is not None and b is not ref:
            ok = valid[b.name] and valid[ref.name]
            why = b.status if valid[ref.name] else f"reference {ref.status}"
            p_R, R_R, P_R = _relative(b, ref, P, _finite_P(ref.P_pose))
            out.append(NamedTransform(f"{fn}To{REFERENCE}", _matrix_mm(p_R, R_R), _cov_mm(P_R), ok, why, fn))
            if b.tip_X_m is not None:
                p_t, P_t = tip_pose(p_R, R_R, b.tip_X_m, P_R)
                out.append(NamedTransform(f"{fn}TipTo{REFERENCE}", _matrix_mm(p_t, R_R), _cov_mm(P_t), ok, why, fn))
        elif ref is None and b.tip_X_m is not None:
            p_t, P_t = tip_pose(b.p_C_m, b.R_XC, b.tip_X_m, P)
            out.append(NamedTransform(f"{fn}TipTo{TRACKER}", _matrix_mm(p_t, b.R_XC), _cov_mm(P_t), valid[b.name],
                                      b.status, fn))
    return out


def transform_names(body_names: list[str], reference: str | None, with_tip: set[str] | None = None) -> list[str]:
    """The names :func:`named_transforms` gives for these bodies (for status pages and GET_TRANS)."""
    with_tip = with_tip or set()
    ref_ok = reference is not None and reference in body_names
    names = []
    for n in body_names:
        fn = frame_name(n)
        names.append(f"{fn}To{TRACKER}")
        if ref_ok and n != reference:
            names.append(f"{fn}To{REFERENCE}")
            if n in with_tip:
                names.append(f"{fn}TipTo{REFERENCE}")
        elif not ref_ok and n in with_tip:
            names.append(f"{fn}TipTo{TRACKER}")
    return names


# ------------------------------------------------------------------------------ from the runtime


def _status_value(s) -> str:
    return str(getattr(s, "value", s))


def bodies_of(est, rig) -> list[BodyEstimate]:
    """The bodies of one published estimate.

    Today an :class:`fusion.types.Estimate` is the pose of one Sensor Unit (``est.body``, else the
    rig's first). An
    estimate that carries ``bodies`` (a sequence of objects with ``name``, ``p_C``, ``q_XC``
    (wxyz) or ``R_XC``, ``P_pose``, ``status``), as the navigation work adds for optical tools,
    gives one body each; tips come from the rig (``sensor_units[k].tip_B_m``, ``tools[k].tip_T_m``).
    """
    tips = _rig_tips(rig)
    many = getattr(est, "bodies", None)
    if many:
        out = []
        for b in many:
            R = getattr(b, "R_XC", None)
            if R is None:
                R = so3.quat_to_rot(np.asarray(getattr(b, "q_XC"), dtype=float))
            out.append(BodyEstimate(str(b.name), np.asarray(b.p_C, dtype=float), np.asarray(R, dtype=float),
                                    getattr(b, "P_pose", None), _status_value(b.status), tips.get(str(b.name))))
        return out
    name = getattr(est, "body", "") or rig.unit.name
    return [BodyEstimate(name, np.asarray(est.p_C, dtype=float), so3.quat_to_rot(np.asarray(est.q_BC, float)),
                         est.P_pose, _status_value(est.status), tips.get(name))]


def _rig_tips(rig) -> dict[str, np.ndarray]:
    tips: dict[str, np.ndarray] = {}
    for u in getattr(rig, "sensor_units", ()):
        t = getattr(u, "tip_B_m", None)
        if t is not None:
            tips[u.name] = np.asarray(t, dtype=float)
    for t in getattr(rig, "tools", ()) or ():
        tip = getattr(t, "tip_T_m", None)
        if tip is not None:
            tips[t.name] = np.asarray(tip, dtype=float)
    return tips


def rig_bodies(rig) -> tuple[list[str], str | None, set[str]]:
    """``(body names, reference name or None, names with a tip)`` of a rig."""
    names = [u.name for u in getattr(rig, "sensor_units", ())] + [t.name for t in getattr(rig, "tools", ()) or ()]
    return names, getattr(rig, "reference", None), set(_rig_tips(rig))


__all__ = ["BodyEstimate", "NamedTransform", "frame_name", "named_transforms", "transform_names", "bodies_of",
           "rig_bodies", "body_valid", "position_sigma_m", "TRACKER", "REFERENCE"]
