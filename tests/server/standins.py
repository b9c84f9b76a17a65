"""TEMPORARY stand-in for fusion.tracker.Tracker until it lands (tests only)."""
from __future__ import annotations

import numpy as np

from fusion import so3
from fusion.types import CorrectionReport, Estimate, TrackStatus


class StandinTracker:
    FILTERS = ("riekf", "liekf", "mekf", "riekf-indirect", "optical")

    def __init__(self, rig, filter_name="riekf", params=None):
        self.rig = rig
        self.filter_name = filter_name
        self.reset()

    def reset(self):
        self.status = TrackStatus.INITIALISING
        self.q = np.array([1.0, 0, 0, 0])
        self.t = None
        self.nis = float("nan")
        self.used = ()
        self.n = 0

    def on_imu(self, imu):
        if self.status is TrackStatus.INITIALISING:
            return None
        if self.t is not None:
            self.q = so3.quat_mul(self.q, so3.quat_exp(imu.omega_B_rad_s * (imu.t_s - self.t)))
        self.t = imu.t_s
        self.n += 1
        P = np.diag([1e-6] * 3 + [1e-5] * 3)
        return Estimate(t_s=imu.t_s, p_C=np.array([0.0, 0.0, 0.5]) + 1e-3 * np.sin(imu.t_s), q_BC=self.q,
                        v_C=np.zeros(3), a_b_B_m_s2=np.zeros(3), w_b_B_rad_s=np.zeros(3), P_pose=P,
                        status=self.status, nis=self.nis, markers_used=self.used)

    def on_camera(self, obs):
        n = len(obs.uv_px)
        if n >= 3:
            self.status = TrackStatus.TRACKING
        self.nis = 2.0 * n
        self.used = (n,)
        return CorrectionReport(t_s=obs.t_s, camera=obs.camera, n_used=n, n_rejected=0, nis=self.nis, dof=2 * n)

    def health(self):
        return {"status": self.status.value, "nis": self.nis, "n": self.n}
