"""What the console knows about each calibration wizard: titles, targets, simulator scenarios, options.

The wizard state machines are :mod:`calib_wizard.steps` (pure); this table adds what a
console needs around them:

- ``scenarios``: the built-in simulator scenario for each step (``sim.trajectories``):
  the LED target for the cameras, tumbling for the accelerometer, static
  orientations for the gyroscope, gravity and the marker-body rotation, the brisk
  ``calibration_motion`` for the marker-body translation and the camera time offset
  ("wave the tool"), rest for the noise, ``navigation`` (its stylus pivots about its tip) for the
  pivot calibrations (the Sensor Unit does not pivot there: its tip is refused on the simulator,
  honestly).
- After a switch of the simulator, every wizard skips the frames stamped before the
  new scenario plays (the switch's ``t_new_s``, device time, from the simulator): the
  switch brings the running motion to rest (0.6 s) and moves the new object to its start
  pose, and until then the blobs may still be the Sensor Unit's markers (which a camera
  wizard must not take for a target view) and the IMU still moves (which a static step
  must not get: the noise wizard's motion scan lets the tail of that move through, and its
  computation then refuses it). This replaced a fixed ``settle_s`` window counted from the
  first frame the session read, which a loaded machine could fill with frames made before
  the switch.
- ``tracking_filter``: the console's filter while the wizard collects. The camera
  wizards show the cameras the LED target, not the Sensor Unit: the inertial
  filters then try (and fail) to initialise on every exposure, which costs more
  than real time (measured: the riekf tracker took 187 of 250 IMU frames/s of the
  ``calibration_target`` scenario, so the frame queue, the console and the wizard
  fall further and further behind). The optical tracker keeps up (1000 frames/s at
  4x speed), so these wizards switch to it and switch back when they end.
- ``options``: the wizard options the API accepts, with bounds. The lower bounds
  are what the algorithms can still determine (e.g. 6 target views of 4 LEDs for
  4 intrinsics + 2 distortion terms + 6 pose parameters per view), so a test can
  use small data sets without the console accepting nonsense.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rig.fields import KINDS


@dataclass(frozen=True)
class OptionSpec:
    name: str
    type: type  # int, float or str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    description: str = ""

    def check(self, value: Any) -> Any:
        """The value converted to ``type``; ValueError (one sentence) when out of bounds."""
        if self.choices is not None:
            if not isinstance(value, str) or value not in self.choices:
                raise ValueError(f"must be one of {', '.join(self.choices)}, got {value!r}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"must be a number, got {_shown(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"must be a finite number, got {value!r}")
        # compare before converting: a huge integer overflows float() and int(1e300) is exact but huge
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            raise ValueError(f"must be in [{lo}, {hi}], got {_shown(value)}")
        if self.type is int and isinstance(value, float) and not value.is_integer():
            raise ValueError(f"must be a whole number, got {value!r}")
        return self.type(value)

    def to_dict(self, default: Any) -> dict:
        return {"name": self.name, "type": self.type.__name__, "min": self.lo, "max": self.hi,
                "choices": list(self.choices) if self.choices else None, "default": default,
                "description": self.description}


def _shown(value, limit: int = 40) -> str:
    """``repr`` of a client's value, cut (an error never echoes large input)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10 ** 30:
        return f"an integer of {len(str(abs(value)))} digits"
    r = repr(value)
    return r if len(r) <= limit else r[:limit] + "..."


@dataclass(frozen=True)
class WizardInfo:
    kind: str
    title: str
    scenarios: tuple[str, ...]  # per step
    index_name: str | None  # "camera", "unit", "tool" or None (single target)
    options: tuple[OptionSpec, ...] = ()
    defaults: dict[str, Any] = field(default_factory=dict)
    tracking_filter: str | None = None  # the console's filter while this wizard collects (None: unchanged)

    @property
    def description(self) -> str:
        return KINDS[self.kind].description

    @property
    def fields(self) -> tuple[str, ...]:
        return KINDS[self.kind].fields

    @property
    def min_index(self) -> int:
        return KINDS[self.kind].min_index

    def option(self, name: str) -> OptionSpec | None:
        return next((o for o in self.options if o.name == name), None)


def _i(name, lo, hi, d):
    return OptionSpec(name, int, lo, hi, description=d)


def _f(name, lo, hi, d):
    return OptionSpec(name, float, lo, hi, description=d)


_PIVOT_OPTIONS = (
    OptionSpec("method", str, choices=("ransac", "lsq"),
               description="RANSAC with a least-median threshold, or plain least squares"),
    _i("min_poses", 10, 100000, "optical poses (of every 'every'-th exposure) needed before it may compute"),
    _i("target_poses", 10, 100000, "poses for a full progress bar"),
    _f("min_spread_deg", 2.0, 45.0, "least rotation spread (RMS about the least-turned axis, deg) accepted"),
    _f("target_spread_deg", 2.0, 60.0, "spread for a full progress bar, deg"),
    _i("every", 1, 50, "compute: optical pose of every n-th exposure"),
)
_PIVOT_DEFAULTS = {"method": "ransac", "min_poses": 50, "target_poses": 300, "min_spread_deg": 5.0,
                   "target_spread_deg": 10.0, "every": 2}

WIZARD_INFO: dict[str, WizardInfo] = {w.kind: w for w in (
    WizardInfo("camera", "Camera intrinsics", ("calibration_target",), "camera", (
        _i("min_views", 6, 500, "views needed before it may compute"),
        _i("target_views", 6, 1000, "views for a good calibration (progress bar)"),
        OptionSpec("distortion", str, choices=("none", "radial", "full"),
                   description="distortion model: none, radial (k1, k2) or full (k1, k2, p1, p2)"),
    ), {"min_views": 15, "target_views": 100, "distortion": "radial"}, tracking_filter="optical"),
    WizardInfo("stereo", "Stereo extrinsics", ("calibration_target",), "camera", (
        _i("min_views", 4, 500, "poses seen by both cameras needed before it may compute"),
        _i("target_pairs", 4, 1000, "poses for a good calibration (progress bar)"),
    ), {"min_views": 10, "target_pairs": 40}, tracking_filter="optical"),
    WizardInfo("accel", "Accelerometer", ("tumbling",), None, (
        _i("min_orientations", 9, 200, "distinct orientations (10 deg apart) needed"),
        _f("target_coverage", 0.1, 1.0, "share of the sphere of gravity directions for a full progress bar"),
    ), {"min_orientations": 9, "target_coverage": 0.7}),
    WizardInfo("gyro", "Gyroscope bias and g-sensitivity", ("static_orientations",), None, (
        _i("min_orientations", 1, 50, "distinct rest orientations (20 deg apart) for the progress bar"),
        _f("target_static_s", 5.0, 7200.0, "seconds at rest for a full progress bar"),
    ), {"min_orientations": 6, "target_static_s": 120.0}),
    WizardInfo("noise", "IMU noise densities", ("static",), None, (
        _f("min_duration_s", 10.0, 36000.0, "seconds at rest needed (white noise)"),
    ), {"min_duration_s": 60.0}),
    WizardInfo("marker_body", "Marker-body transform", ("static_orientations", "calibration_motion"), "unit", (
        _i("min_orientations", 3, 50, "static orientations for the progress bar"),
        _f("target_motion_s", 10.0, 600.0, "seconds of brisk motion for a full progress bar"),
        _f("min_rate_rad_s", 0.1, 5.0, "RMS rate about each body axis that counts as brisk, rad/s"),
    ), {"min_orientations": 6, "target_motion_s": 45.0, "min_rate_rad_s": 0.6}),
    WizardInfo("gravity", "Gravity direction", ("static_orientations",), "unit", (
        _i("min_orientations", 2, 50, "static orientations for the progress bar"),
    ), {"min_orientations": 4}),
    *(WizardInfo(kind, title, ("navigation",), index, _PIVOT_OPTIONS, dict(_PIVOT_DEFAULTS))
      for kind, title, index in (("pivot", "Tool tip (pivot)", "tool"),
                                 ("pivot_unit", "Sensor Unit tool tip (pivot)", "unit"))),
    WizardInfo("time_offset", "Camera time offset (latency)", ("calibration_motion",), None, (
        OptionSpec("mode", str, choices=("common", "per_camera"),
                   description="one offset for all cameras (triggered together) or one per camera"),
        _f("target_motion_s", 5.0, 600.0, "seconds of waving in view for a full progress bar"),
        _f("min_motion_s", 3.0, 600.0, "seconds of waving in view needed before it may compute"),
        _f("max_sigma_ms", 0.01, 5.0, "refuse a result less precise than this standard deviation, ms"),
        _f("max_lag_ms", 5.0, 250.0, "search the offset within +- this of the rig's, ms"),
    ), {"mode": "common", "target_motion_s": 20.0, "min_motion_s": 6.0, "max_sigma_ms": 0.5, "max_lag_ms": 100.0}),
)}


def check_options(info: WizardInfo, options: dict[str, Any] | None) -> dict[str, Any]:
    """Validated options (defaults filled in); ValueError ``(name, message)`` for the first bad one."""
    out = dict(info.defaults)
    for name, value in (options or {}).items():
        spec = info.option(name)
        if spec is None:
            known = ", ".join(o.name for o in info.options) or "none"
            raise ValueError(name, f"unknown option for the {info.kind} wizard (its options: {known})")
        try:
            out[name] = spec.check(value)
        except ValueError as e:
            raise ValueError(name, str(e)) from None
    for lo_name, hi_name in (("min_views", "target_views"), ("min_views", "target_pairs"),
                             ("min_motion_s", "target_motion_s")):
        if lo_name in out and hi_name in out and out[hi_name] < out[lo_name]:
            if hi_name in (options or {}):
                raise ValueError(hi_name, f"must be at least {lo_name} ({out[lo_name]}), got {out[hi_name]}")
            out[hi_name] = out[lo_name]
    return out


__all__ = ["WIZARD_INFO", "WizardInfo", "OptionSpec", "check_options"]
