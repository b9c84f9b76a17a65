"""Calibration wizard steps: pure state machines the browser wizard drives (see :mod:`calib_wizard.steps._base`).

>>> w = make_wizard("accel", rig)          # doctest: +SKIP
>>> w.feed(frames); w.progress()           # doctest: +SKIP
>>> ok, why = w.can_compute()              # doctest: +SKIP
>>> w.review(store.active_rig_doc(name))   # doctest: +SKIP

:data:`WIZARDS` maps the calibration kinds of :data:`rig.fields.KINDS` to their classes.
"""
from calib_wizard.steps._base import Step, Wizard
from calib_wizard.steps.camera import CameraWizard, StereoWizard
from calib_wizard.steps.imu import AccelWizard, GyroWizard, NoiseWizard
from calib_wizard.steps.pivot import PivotUnitWizard, PivotWizard
from calib_wizard.steps.pose import GravityWizard, MarkerBodyWizard
from calib_wizard.steps.time_offset import TimeOffsetWizard

WIZARDS: dict[str, type[Wizard]] = {
    "camera": CameraWizard, "stereo": StereoWizard, "accel": AccelWizard, "gyro": GyroWizard,
    "marker_body": MarkerBodyWizard, "noise": NoiseWizard, "gravity": GravityWizard,
    "pivot": PivotWizard, "pivot_unit": PivotUnitWizard,
    "time_offset": TimeOffsetWizard,
}


def make_wizard(kind: str, rig, target=None, **options) -> Wizard:
    """The wizard of ``kind`` (``marker-body`` or ``marker_body``, ``time-offset``); ValueError for an unknown kind."""
    k = kind.replace("-", "_")
    if k not in WIZARDS:
        raise ValueError(f"unknown calibration kind {kind!r}; known: {', '.join(WIZARDS)}")
    return WIZARDS[k](rig, target, **options)


__all__ = ["WIZARDS", "make_wizard", "Wizard", "Step", "CameraWizard", "StereoWizard", "AccelWizard", "GyroWizard",
           "NoiseWizard", "MarkerBodyWizard", "GravityWizard", "PivotWizard", "PivotUnitWizard", "TimeOffsetWizard"]
