"""Test helper: an analytic hand-held trajectory and a minimal sensor simulation.

Motion: ``p(t) = p0 + sum_k A_k sin(2 pi f_k t + phase_k)`` per axis and
``R(t) = R0 Exp(phi(t))`` with ``phi(t)`` a sum of sines, so that everything is
known in closed form: ``v = p'``, ``a_C = p''``, ``omega_B = J_r(phi) phi'``
(``d/dt Exp(phi) = Exp(phi) [J_r(phi) phi']x``), specific force
``a_B = R^T (a_C - g_C)``. The IMU measures ``omega_B + b_w + n_w`` and
``a_B + b_a + n_a`` (white noise with density ``xi`` sampled at ``dt``: standard
deviation ``xi / sqrt(dt)``; biases drift by a random walk), the cameras the
projection of every marker plus Gaussian pixel noise (optionally rounded). The
truth helper is itself checked against finite differences in
``test_filter_common.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion import camera as fcam
from fusion import so3
from fusion.types import ImuSample, NavState

# start pose of the shared sample (markers visible in both cameras of the thesis rig)
P0 = np.array([-0.0066, -0.0125, 0.926])
Q0 = so3.quat_normalize(np.array([0.0, 0.9868, -0.0465, 0.1551]))


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    a2 = float(phi @ phi)
    K = so3.skew(phi)
    if a2 < 1e-12:
        return np.eye(3) - 0.5 * K + (K @ K) / 6.0
    a = np.sqrt(a2)
    return np.eye(3) - ((1 - np.cos(a)) / a2) * K + ((a - np.sin(a)) / (a2 * a)) * (K @ K)


@dataclass
class Trajectory:
    p0: np.ndarray = field(default_factory=lambda: P0.copy())
    q0: np.ndarray = field(default_factory=lambda: Q0.copy())
    amp_p: np.ndarray = None  # (k, 3) m
    f_p: np.ndarray = None  # (k,) Hz
    ph_p: np.ndarray = None  # (k, 3)
    amp_r: np.ndarray = None  # (k, 3) rad
    f_r: np.ndarray = None
    ph_r: np.ndarray = None

    @staticmethod
    def random(rng: np.random.Generator, scale: float = 1.0, tremor: bool = True) -> "Trajectory":
        f_p = np.array([0.3, 0.7, 1.3] + ([9.0] if tremor else []))
        f_r = np.array([0.25, 0.6, 1.1] + ([10.0] if tremor else []))
        amp_p = np.array([0.03, 0.02, 0.01] + ([0.0003] if tremor else []))[:, None] * rng.uniform(0.5, 1.0, (len(f_p), 3))
        amp_r = np.array([0.15, 0.1, 0.05] + ([0.002] if tremor else []))[:, None] * rng.uniform(0.5, 1.0, (len(f_r), 3))
        return Trajectory(amp_p=scale * amp_p, f_p=f_p, ph_p=rng.uniform(0, 2 * np.pi, (len(f_p), 3)),
                          amp_r=scale * amp_r, f_r=f_r, ph_r=rng.uniform(0, 2 * np.pi, (len(f_r), 3)))

    def _sines(self, t, amp, f, ph, d):
        w = 2 * np.pi * f[:, None]
        arg = w * t + ph
        if d == 0:
            return np.sum(amp * np.sin(arg), axis=0)
        if d == 1:
            return np.sum(amp * w * np.cos(arg), axis=0)
        return -np.sum(amp * w * w * np.sin(arg), axis=0)

    def p(self, t):
        return self.p0 + self._sines(t, self.amp_p, self.f_p, self.ph_p, 0)

    def v(self, t):
        return self._sines(t, self.amp_p, self.f_p, self.ph_p, 1)

    def acc(self, t):
        return self._sines(t, self.amp_p, self.f_p, self.ph_p, 2)

    def phi(self, t):
        return self._sines(t, self.amp_r, self.f_r, self.ph_r, 0)

    def q(self, t):
        return so3.quat_mul(self.q0, so3.quat_exp(self.phi(t)))

    def omega_B(self, t):
        return right_jacobian(self.phi(t)) @ self._sines(t, self.amp_r, self.f_r, self.ph_r, 1)

    def specific_force_B(self, t, g_C):
        R = so3.quat_to_rot(self.q(t))
        return R.T @ (self.acc(t) - g_C)

    def nav(self, t, b_a=np.zeros(3), b_w=np.zeros(3)) -> NavState:
        return NavState(self.p(t), self.v(t), self.q(t), np.array(b_a, float), np.array(b_w, float))


@dataclass
class SimData:
    events: list  # ImuSample | ("cam", t_s, camera, uv (k, 2), idx (k,))
    t_imu: np.ndarray
    truth: list  # NavState per IMU sample (biases = true in-run biases)

    def truth_at(self, t: float) -> NavState:
        i = int(np.argmin(np.abs(self.t_imu - t)))
        assert abs(self.t_imu[i] - t) < 1e-9
        return self.truth[i]


def simulate(rig, traj: Trajectory, duration_s: float, *, t0: float = 1.0, rng=None, imu_noise: bool = False,
             bias_walk: bool = False, b_a0=(0.02, -0.015, 0.03), b_w0=(0.004, -0.003, 0.002),
             sigma_px: float = 0.0, round_px: bool = False, imu_rate: float | None = None,
             cam_rate: float | None = None, occlusion: tuple[float, float] | None = None,
             markers_B_m: np.ndarray | None = None) -> SimData:
    rng = rng if rng is not None else np.random.default_rng(0)
    imu_rate = imu_rate or rig.imu.rate_hz
    cam_rate = cam_rate or rig.camera_rate_hz
    dt = 1.0 / imu_rate
    n = int(round(duration_s * imu_rate)) + 1
    ratio = int(round(imu_rate / cam_rate))
    g = rig.gravity_C_m_s2
    nz = rig.imu.noise
    m_B = rig.unit.markers_B_m if markers_B_m is None else markers_B_m
    b_a, b_w = np.array(b_a0, float), np.array(b_w0, float)
    events, truth, ts = [], [], []
    for k in range(n):
        t = t0 + k * dt
        w = traj.omega_B(t) + b_w
        a = traj.specific_force_B(t, g) + b_a
        if imu_noise:
            w = w + rng.normal(0, nz.gyro_white_rad_s_rtHz / np.sqrt(dt), 3)
            a = a + rng.normal(0, nz.accel_white_m_s2_rtHz / np.sqrt(dt), 3)
        x = traj.nav(t, b_a, b_w)
        truth.append(x)
        ts.append(t)
        events.append(ImuSample(t, w, a))
        if k % ratio == 0 and not (occlusion and occlusion[0] <= t < occlusion[1]):
            R = so3.quat_to_rot(x.q_BC)
            m_C = x.p_C + m_B @ R.T
            for c, cam in enumerate(rig.cameras):
                uv = fcam.project(cam, m_C)
                if sigma_px > 0:
                    uv = uv + rng.normal(0, sigma_px, uv.shape)
                if round_px:
                    uv = np.round(uv)
                events.append(("cam", t, c, uv, np.arange(len(m_B))))
        if bias_walk:
            b_a = b_a + rng.normal(0, nz.accel_bias_walk_m_s3_rtHz * np.sqrt(dt), 3)
            b_w = b_w + rng.normal(0, nz.gyro_bias_walk_rad_s2_rtHz * np.sqrt(dt), 3)
    return SimData(events, np.array(ts), truth)


def run(filt, data: SimData, *, record=None):
    """Feed ``data`` to an initialised filter; ``record(filt, t)`` after every IMU sample."""
    for ev in data.events:
        if isinstance(ev, ImuSample):
            filt.propagate(ev)
            if record is not None:
                record(filt, ev.t_s)
        else:
            _, t, c, uv, idx = ev
            filt.correct(t, c, uv, idx)


def offset_state(x: NavState, dp=(0.02, -0.01, 0.005), dth_deg=(3.0, -1.0, 2.0)) -> NavState:
    """``x`` moved by ``dp`` (m) and turned by ``dth_deg`` (left, in C), biases zeroed."""
    y = x.copy()
    y.p_C = y.p_C + np.array(dp)
    y.q_BC = so3.quat_mul(so3.quat_exp(np.radians(dth_deg)), y.q_BC)
    y.a_b_B_m_s2 = np.zeros(3)
    y.w_b_B_rad_s = np.zeros(3)
    return y
