"""Calibration algorithms: pure functions of numpy arrays (no I/O, no filter objects).

Modules (each cites its source): ``static_detect`` (static intervals), ``accel``
(Dorveaux et al. 2009, thesis 3.10-3.15), ``gyro`` (thesis 5.4.3), ``allan``
(IEEE 952 Allan deviation, thesis 2.1.2.1), ``gravity`` (thesis 5.4.1.1),
``camera`` (Zhang / OpenCV, thesis 3.3.1, 5.4.1.1), ``stereo`` (thesis 3.3.1.1,
5.4.1.2), ``marker_body`` (thesis 4.4.2 and 5.4.4.2). Each returns a frozen
dataclass with ``to_fields()`` and ``quality()``, or raises
:class:`CalibrationError` saying why the data cannot determine its parameters.
"""
from calib_wizard.algorithms._common import CalibrationError

__all__ = ["CalibrationError"]
