"""Residuals "so far" for the live view: how well the ACTIVE calibration explains the data collected.

Cheap numbers the wizard page shows while collecting, before any fit (the fit's
own residual is in the review):

- camera / stereo: the RMS reprojection error of the accepted target views, each
  with its own rigid pose and the active intrinsics (what the view selector
  already computed when it labelled the view);
- accel: RMS of ``|A y + b| - |g|`` over the quasi-static 0.1 s blocks with the
  active ``A``, ``b`` (thesis 3.10: the norm of the calibrated specific force at
  rest is ``|g|``);
- gyro: the norm of the calibrated rate ``w_raw - b_w - G a`` averaged over every
  sample at rest (zero at rest with a right bias; the white noise averages down as
  ``sigma / sqrt(N)``, while the RMS of per-period means would stay at the noise of
  a 3 s period, about 1.5e-3 rad/s for the thesis IMU, i.e. hide a bias that size).

Other kinds have no cheap residual (the marker-body and gravity residuals need
the optical poses of every exposure; the noise densities need the Allan
deviation): ``None``.
"""
from __future__ import annotations

import numpy as np

from calib_wizard import calibrate as cal
from calib_wizard.algorithms import CalibrationError


def live_residual(wizard) -> dict | None:
    """``{"name", "value", "unit", "n", "description"}`` or None (not available for this kind / yet)."""
    kind = wizard.kind
    rig = wizard.rig
    if kind in ("camera", "stereo"):
        views = wizard.selector.views
        if not views:
            return None
        rms = float(np.sqrt(np.mean([v.rms_px ** 2 for v in views])))
        cam = wizard.camera if kind == "camera" else 0
        return {"name": "reprojection RMS", "value": rms, "unit": "px", "n": len(views),
                "description": f"target views in camera {cam}, each with its own pose and the active intrinsics"}
    if kind == "accel":
        d = wizard.data()
        if d.n_imu < rig.imu.rate_hz:
            return None
        try:
            y = cal.accel_blocks(d, rig)
        except CalibrationError:
            return None
        if len(y) == 0:
            return None
        imu = rig.imu
        g = float(np.linalg.norm(rig.gravity_C_m_s2))
        r = np.linalg.norm(y @ imu.accel_A.T + imu.accel_bias_m_s2, axis=1) - g
        return {"name": "|a| - g RMS", "value": float(np.sqrt(np.mean(r * r))), "unit": "m/s^2", "n": int(len(y)),
                "description": "quasi-static blocks with the active accelerometer calibration"}
    if kind == "gyro":
        iv = wizard.intervals()
        if not iv:
            return None
        imu = rig.imu
        w, n = [], []
        for s in iv:
            a = imu.accel_A @ s.accel_mean_m_s2 + imu.accel_bias_m_s2
            w.append(s.gyro_mean_rad_s - imu.gyro_bias_rad_s - imu.gyro_g_sensitivity_rad_s_per_m_s2 @ a)
            n.append(s.n)
        mean = np.average(np.asarray(w), axis=0, weights=np.asarray(n, dtype=float))
        return {"name": "uncorrected bias", "value": float(np.linalg.norm(mean)), "unit": "rad/s", "n": len(iv),
                "vector": mean.tolist(),
                "description": "norm of the mean calibrated rate over every sample at rest, with the active bias "
                               "and g-sensitivity (white noise averages down as 1/sqrt(samples))"}
    return None


__all__ = ["live_residual"]
