"""The shared interface of the calibration wizards (pure: no I/O, no threads, no clock).

A wizard is a small state machine that a browser wizard drives from the live
frame stream::

    w = CameraWizard(rig, target, camera=0)
    w.steps                 # [{"id", "title", "instructions"}], the technician's steps
    w.feed(items)           # wire frames, pipeline inputs (ImuSample, CameraObservation), Estimates
    w.progress()            # JSON-ready: step, instructions, fraction 0..1, ready, reason, warnings, feedback
    w.advance()             # (ok, reason): on to the next step (multi-step wizards)
    w.can_compute()         # (ok, reason): refuses data that cannot determine the parameters
    w.compute()             # the algorithm's result (to_fields(), quality()); CalibrationError if refused
    w.review(active_doc)    # JSON-ready result, quality and difference from the active rig document
    w.reset()

Data fed goes to the CURRENT step (each step has its own
:class:`~calib_wizard.recording_io.SensorBuffer`). ``compute()`` runs the same
functions as ``oitrack calibrate`` (:mod:`calib_wizard.calibrate`) on the
accumulated arrays. Analyses for :meth:`progress` are cached until new data
arrives, so polling it a few times a second is cheap; :meth:`compute` can take
seconds (marker-body: the optical poses of every exposure) -- run it off the
event loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from calib_wizard import recording_io as rio
from calib_wizard.algorithms import CalibrationError
from calib_wizard.calibrate import review_document
from rig.model import Rig, Target


@dataclass(frozen=True)
class Step:
    id: str
    title: str
    instructions: str

    def to_dict(self) -> dict:
        return {"id": self.id, "title": self.title, "instructions": self.instructions}


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    return np.c_[r * np.cos(phi), r * np.sin(phi), z]


_SPHERE = fibonacci_sphere(100)


def sphere_coverage(directions: np.ndarray, radius_deg: float = 25.0) -> float:
    """Fraction of the sphere (100 Fibonacci points) within ``radius_deg`` of a direction held."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    if len(d) == 0:
        return 0.0
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    return float(np.mean((_SPHERE @ d.T).max(axis=1) >= np.cos(np.radians(radius_deg))))


def thin_directions(directions: np.ndarray, min_angle_deg: float = 5.0, limit: int = 300) -> list:
    """Unit directions at least ``min_angle_deg`` apart (for a sphere plot), as lists."""
    d = np.asarray(directions, dtype=float).reshape(-1, 3)
    out: list[np.ndarray] = []
    c = np.cos(np.radians(min_angle_deg))
    for u in d:
        u = u / np.linalg.norm(u)
        if all(float(u @ v) < c for v in out):
            out.append(u)
            if len(out) >= limit:
                break
    return [v.tolist() for v in out]


def _as_items(items: Any) -> Iterable:
    if items is None:
        return ()
    if isinstance(items, (list, tuple)):
        return items
    if hasattr(items, "__iter__") and not hasattr(items, "t_s"):
        return items
    return (items,)


class Wizard:
    """Base class; subclasses set ``kind``, ``STEPS`` and implement ``_analyse``, ``_check``, ``_compute``."""

    kind: str = ""
    STEPS: tuple[Step, ...] = ()

    def __init__(self, rig: Rig, target: Target | None = None, **options: Any):
        self.rig = rig
        self.target = target
        self.options = dict(options)
        self.reset()

    # -- state ----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget all data and results; back to the first step."""
        self._step = 0
        self._buffers = [rio.SensorBuffer(self.rig) for _ in self.STEPS]
        self._blobs_seen: dict[int, int] = {}
        self._result = None
        self._analysis: dict | None = None
        self._warnings: list[str] = []
        self._reset_extra()

    def _reset_extra(self) -> None:
        pass

    @property
    def steps(self) -> list[dict]:
        return [s.to_dict() for s in self.STEPS]

    @property
    def step(self) -> str:
        return self.STEPS[self._step].id

    @property
    def index(self) -> int:
        """The rig target this wizard calibrates (camera / unit index; 0 for single-target kinds)."""
        return 0

    def buffer(self, step: int | None = None) -> rio.SensorBuffer:
        return self._buffers[self._step if step is None else step]

    def data(self, step: int | None = None) -> rio.SensorData:
        return self.buffer(step).data()

    def advance(self, force: bool = False) -> tuple[bool, str]:
        """Go on to the next step; refused (with the reason) while the current step lacks data,
        unless ``force``."""
        if self._step + 1 >= len(self.STEPS):
            return False, "this is the last step: compute the calibration"
        ok, why = self._step_done()
        if not ok and not force:
            return False, why
        self._step += 1
        self._analysis = None
        return True, f"step {self.step!r}"

    def _step_done(self) -> tuple[bool, str]:
        return self.can_compute()

    # -- data -----------------------------------------------------------------------------------
    def feed(self, items: Any) -> int:
        """Add frames / inputs / estimates (one, or an iterable) to the current step; returns how many
        were used. Each new item invalidates the result of an earlier :meth:`compute`."""
        buf = self.buffer()
        n = 0
        for it in _as_items(items):
            kind = buf.add(it)
            if kind is None:
                continue
            n += 1
            if kind == "camera":
                obs = buf.observations[-1]
                self._blobs_seen[int(obs.camera)] = int(len(obs.uv_px))
                self._on_camera(obs)
        if n:
            self._analysis = None
            self._result = None
        return n

    def _on_camera(self, obs) -> None:
        pass

    # -- live feedback ----------------------------------------------------------------------------
    def _analyse(self) -> dict:
        """Kind-specific analysis of the data so far: ``{"fraction", "feedback", "warnings"}``."""
        return {"fraction": 0.0, "feedback": {}, "warnings": []}

    def analysis(self) -> dict:
        if self._analysis is None:
            self._analysis = self._analyse()
        return self._analysis

    def progress(self) -> dict:
        a = self.analysis()
        ok, why = self.can_compute()
        d = self.data()
        st = self.STEPS[self._step]
        return {
            "kind": self.kind, "index": self.index, "step": st.id, "step_index": self._step,
            "n_steps": len(self.STEPS), "title": st.title, "instructions": st.instructions,
            "hint": a.get("hint", ""), "fraction": float(np.clip(a.get("fraction", 0.0), 0.0, 1.0)),
            "ready": bool(ok), "reason": why, "warnings": list(self._warnings) + list(a.get("warnings", [])),
            "blobs_seen": {str(k): v for k, v in sorted(self._blobs_seen.items())},
            "imu_samples": d.n_imu, "camera_frames": len(d.observations), "duration_s": d.duration_s,
            "feedback": a.get("feedback", {}),
        }

    # -- result ---------------------------------------------------------------------------------
    def can_compute(self) -> tuple[bool, str]:
        try:
            self._check()
        except CalibrationError as e:
            return False, e.reason
        return True, "enough data"

    def _check(self) -> None:
        """Raise :class:`CalibrationError` when the data cannot determine the parameters (cheap)."""
        raise NotImplementedError

    def compute(self):
        """The calibration (cached until more data arrives); :class:`CalibrationError` if refused."""
        if self._result is None:
            self._check()
            self._result = self._compute()
        return self._result

    def _compute(self):
        raise NotImplementedError

    def review(self, active_rig_doc: dict) -> dict:
        """Result, quality and the difference from ``active_rig_doc`` (the store's active rig document,
        :func:`rig.fields.diff_fields`), JSON-ready; computes if needed."""
        return review_document(self.kind, self.compute(), active_rig_doc)


__all__ = ["Wizard", "Step", "fibonacci_sphere", "sphere_coverage", "thin_directions"]
