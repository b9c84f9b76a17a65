"""Scenarios of the simulated Sensor Unit (analytic trajectories, :mod:`sim.kinematics`).

Each scenario factory takes ``(rig, rng)`` and returns a :class:`~sim.kinematics.Trajectory`
whose time starts at 0 when the scenario starts. ``SCENARIOS`` maps names to
factories (the console lists and switches them; :class:`Schedule` makes a
switch physically smooth: the running motion is brought to rest, the unit is
moved to the new scenario's start pose, and the new motion is started from
rest, all with continuous acceleration).

Working volume: the unit about 0.93 m in front of the reference camera, facing
the cameras (``q_BC`` near ``[0, 0.987, -0.047, 0.155]``, as in the independent
sample ``shared/samples/freehand-20s``), shifted a little towards the second
camera so that both see every marker in every scenario, including the tumble.

The experiments are those of thesis 5.2:

- ``static`` (5.2.1): at rest at the nominal pose.
- ``slow_linear`` (5.2.2): 0 -> 10 cm along a line and back, 4 m/s^2 peak
  acceleration, 0.3 m/s peak velocity, with ``sin^2`` acceleration ramps (the
  thesis's rail profile has steps in acceleration; ours is continuous so that
  the analytic IMU has no sample-phase artefacts), 1 s rests in between.
- ``fast_oscillation`` (5.2.3): 0 -> 1 cm oscillation along the same line,
  10 m/s^2 peak acceleration (a 7.1 Hz sinusoid, 0.22 m/s peak), after 1 s rest
  and a 1 s amplitude ramp.
- ``freehand``: a few cm and about +-15-20 deg of smooth multi-sine motion with
  an 8-12 Hz tremor (drawn from the seed).
- ``static_orientations`` (5.2.4): twelve orientations held ``HOLD_S`` each with
  smooth moves between them (gravity visits all six body half-axes), cycling.
- ``tumbling``: slow endless rotation about two body axes at incommensurate
  rates, so that gravity in ``B`` sweeps the whole sphere (accelerometer
  calibration, thesis 3.3 / 5.4.2); markers are points, always in both images.
- ``calibration_target``: not the Sensor Unit but the planar LED target
  (``rig.io.load_target``) in many well-spread tilted poses, each held
  ``TARGET_HOLD_S``, for camera intrinsics and stereo calibration (thesis
  5.4.1). Its trajectory carries ``markers_B_m`` (the LEDs in ``T``) and
  ``holds`` (the held poses); the simulator blobs those LEDs instead of the
  unit's markers.
- ``calibration_motion``: brisk free-hand rotation about all three axes (about
  +-35 deg, 3-4 rad/s peak) with a few cm of translation, after 1 s at rest: the
  excitation the marker-body translation needs (thesis 5.4.4.2).
- ``navigation``: several bodies at once (:func:`navigation`): the Sensor Unit
  free-hand (as ``freehand``), the rig's ``reference`` tool breathing with the
  patient, every other tool with a tip pivoting about it (pivot calibration), tools
  without a tip held still. A trajectory may carry ``tools`` (tool name ->
  trajectory of its frame ``T`` in ``C``, on the scenario's own clock); the simulator
  blobs those tools while the scenario runs.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from fusion import so3
from fusion.camera import project, rays_C, to_camera
from rig.io import load_target
from rig.model import Rig
from sim.kinematics import (
    Kinematics,
    PoseSequence,
    Trajectory,
    TrajectoryFn,
    accel_bumps,
    constant_factor,
    constant_position,
    move_duration,
    multisine,
    rest_to_rest,
    sign_flipped,
    smoothstep5,
    smoothstep5_integral,
    start_warp,
    stop_warp,
    time_warped,
)

NOMINAL_P_C_M = np.array([0.04, -0.005, 0.93])
NOMINAL_Q_BC = so3.quat_normalize(np.array([0.0, 0.987, -0.047, 0.155]))
RAIL_DIR_C = np.array([0.98, 0.0, 0.2]) / np.linalg.norm([0.98, 0.0, 0.2])

HOLD_S = 3.0  # static_orientations: time held in each orientation
MOVE_S = 1.5  # static_orientations: time of each move


def _nominal(name: str, position, factors=(), description: str = "") -> Trajectory:
    return Trajectory(name, position, NOMINAL_Q_BC, factors, description)


def static(rig: Rig, rng: np.random.Generator) -> Trajectory:
    return _nominal("static", constant_position(NOMINAL_P_C_M), description="at rest at the nominal pose")


def slow_linear(rig: Rig, rng: np.random.Generator, *, length_m: float = 0.10, a_max_m_s2: float = 4.0,
                v_max_m_s: float = 0.30, rest_s: float = 1.0) -> Trajectory:
    T_a = 2.0 * v_max_m_s / a_max_m_s2  # a sin^2 bump of peak A has mean A/2
    d_ramp = a_max_m_s2 * T_a ** 2 / 4.0
    T_c = max(0.0, (length_m - 2.0 * d_ramp) / v_max_m_s)
    move = 2 * T_a + T_c
    period = 2 * (rest_s + move)
    starts, durs, peaks = [], [], []
    for t0, sgn in ((rest_s, 1.0), (2 * rest_s + move, -1.0)):
        starts += [t0, t0 + T_a + T_c]
        durs += [T_a, T_a]
        peaks += [sgn * a_max_m_s2, -sgn * a_max_m_s2]
    starts, durs, peaks = map(np.asarray, (starts, durs, peaks))
    p0 = NOMINAL_P_C_M - 0.5 * length_m * RAIL_DIR_C

    def position(t):
        s, ds, dds = accel_bumps(np.mod(t, period), starts, durs, peaks)
        return p0 + s[:, None] * RAIL_DIR_C, ds[:, None] * RAIL_DIR_C, dds[:, None] * RAIL_DIR_C

    return _nominal("slow_linear", position,
                    description=f"0 -> {length_m * 100:g} cm and back along a line, {a_max_m_s2:g} m/s^2, "
                                f"{v_max_m_s:g} m/s (thesis 5.2.2)")


def fast_oscillation(rig: Rig, rng: np.random.Generator, *, peak_to_peak_m: float = 0.01,
                     a_max_m_s2: float = 10.0, rest_s: float = 1.0, ramp_s: float = 1.0) -> Trajectory:
    A = 0.5 * peak_to_peak_m
    w = float(np.sqrt(a_max_m_s2 / A))
    p0 = NOMINAL_P_C_M - A * RAIL_DIR_C

    def position(t):
        e, de, dde = smoothstep5((t - rest_s) / ramp_s)
        de, dde = de / ramp_s, dde / ramp_s ** 2
        c, s = np.cos(w * t), np.sin(w * t)
        x = A * e * (1.0 - c)
        dx = A * (de * (1.0 - c) + e * w * s)
        ddx = A * (dde * (1.0 - c) + 2.0 * de * w * s + e * w * w * c)
        return p0 + x[:, None] * RAIL_DIR_C, dx[:, None] * RAIL_DIR_C, ddx[:, None] * RAIL_DIR_C

    return _nominal("fast_oscillation", position,
                    description=f"{peak_to_peak_m * 100:g} cm oscillation at {w / (2 * np.pi):.1f} Hz, "
                                f"{a_max_m_s2:g} m/s^2 peak (thesis 5.2.3)")


def freehand(rig: Rig, rng: np.random.Generator) -> Trajectory:
    bands = [(0.08, 0.25), (0.25, 0.6), (0.6, 1.2)]
    f_p = np.array([rng.uniform(*b) for b in bands] + [rng.uniform(8.0, 12.0)])
    amp_p = np.array([0.025, 0.012, 0.005, 0.00015])[:, None] * rng.uniform(0.7, 1.0, (4, 3))
    ph_p = rng.uniform(0, 2 * np.pi, (4, 3))
    bands_q = [(0.05, 0.2), (0.2, 0.5), (0.5, 1.0)]
    f_q = np.array([rng.uniform(*b) for b in bands_q] + [rng.uniform(8.0, 12.0)])
    amp_q = np.array([0.12, 0.06, 0.02, 0.0015])[:, None] * rng.uniform(0.7, 1.0, (4, 3))
    ph_q = rng.uniform(0, 2 * np.pi, (4, 3))

    def position(t):
        x, dx, ddx = multisine(t, amp_p, f_p, ph_p)
        return NOMINAL_P_C_M + x, dx, ddx

    def attitude(t):
        phi, dphi, _ = multisine(t, amp_q, f_q, ph_q)
        return phi, dphi

    return _nominal("freehand", position, [attitude],
                    description="free-hand motion: a few cm, +-15-20 deg, 8-12 Hz tremor")


def orientation_set() -> np.ndarray:
    """Rotation vectors (body side, about the nominal attitude) of ``static_orientations``.

    At the nominal attitude gravity is along about ``-y_B``; rolls about ``z_B`` (towards
    the cameras) bring it to ``+-x_B`` and ``+y_B``, tilts about ``x_B`` towards ``+-z_B``.
    """
    d = np.deg2rad
    return np.array([
        [0, 0, 0], [d(80), 0, 0], [-d(80), 0, 0], [0, 0, d(90)], [0, 0, -d(90)], [0, 0, d(175)],
        [0, d(60), 0], [0, -d(60), 0], [d(45), d(35), d(60)], [-d(45), d(35), -d(120)],
        [d(40), -d(40), d(135)], [-d(50), -d(30), -d(45)],
    ], dtype=float)


def static_orientations(rig: Rig, rng: np.random.Generator, *, hold_s: float = HOLD_S,
                        move_s: float = MOVE_S, max_rate_rad_s: float = 0.8) -> Trajectory:
    """Hold each of :func:`orientation_set` for ``hold_s``, then move to the next in at least
    ``move_s`` (longer for large moves, so that the rate stays under ``max_rate_rad_s``: a
    quintic step peaks at 15/8 of its mean rate and ``|J_r| <= 1``)."""
    phis = orientation_set()
    n = len(phis)
    nxt = np.roll(phis, -1, axis=0)
    moves = np.maximum(move_s, 1.875 * np.linalg.norm(nxt - phis, axis=1) / max_rate_rad_s)
    seg_start = np.concatenate([[0.0], np.cumsum(hold_s + moves)])  # segment k: hold, then move
    period = float(seg_start[-1])

    def attitude(t):
        tc = np.mod(t, period)
        k = np.clip(np.searchsorted(seg_start, tc, side="right") - 1, 0, n - 1)
        T = moves[k]
        s, ds, _ = smoothstep5((tc - seg_start[k] - hold_s) / T)
        a, b = phis[k], nxt[k]
        return a + s[:, None] * (b - a), (ds / T)[:, None] * (b - a)

    return _nominal("static_orientations", constant_position(NOMINAL_P_C_M), [attitude],
                    description=f"{n} static orientations held {hold_s:g} s each (thesis 5.2.4)")


def tumbling(rig: Rig, rng: np.random.Generator, *, rate1_rad_s: float = 0.45, rate2_rad_s: float = 0.45 / 1.618,
             ramp_s: float = 2.0, rest_s: float = 1.0) -> Trajectory:
    # Roll about z_B (towards the cameras) and tilt about x_B: gravity (about -y_B at the nominal
    # attitude) sweeps great circles whose plane turns with the second angle: the whole sphere.
    def angle(rate):
        def f(t):
            x = (t - rest_s) / ramp_s
            th = rate * ramp_s * smoothstep5_integral(x)
            s, _, _ = smoothstep5(x)
            return th, rate * s
        return f

    a1, a2 = angle(rate1_rad_s), angle(rate2_rad_s)
    ez, ex = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])

    def roll(t):
        th, dth = a1(t)
        return th[:, None] * ez, dth[:, None] * ez

    def tilt(t):
        th, dth = a2(t)
        return th[:, None] * ex, dth[:, None] * ex

    return _nominal("tumbling", constant_position(NOMINAL_P_C_M), [roll, tilt],
                    description="slow endless rotation covering all orientations (accelerometer calibration)")


def calibration_motion(rig: Rig, rng: np.random.Generator, *, rest_s: float = 1.0,
                       ramp_s: float = 2.0) -> Trajectory:
    """Brisk free-hand rotation about all three body axes for the marker-body translation (thesis 5.4.4.2).

    The lever arm ``d_B`` shows in the optical marker position only through
    ``[w]x^2 d + [w']x d``: it needs angular rates of several rad/s about every
    axis (``freehand``'s +-15-20 deg at < 1 rad/s leaves it undetermined). Three
    sines per axis (0.3-0.6, 0.8-1.3, 1.8-2.6 Hz, drawn from the seed for each axis) of
    0.26, 0.13 and 0.06 rad: up to about +-35 deg from the nominal attitude and
    3-4 rad/s peak rate, with a few cm of hand motion (0.15-0.7 Hz), after
    ``rest_s`` at rest and a smooth ``ramp_s`` amplitude ramp (an initialising
    tracker sees a still unit first). Every marker stays inside both images.
    """
    # own frequencies per axis (shared ones would correlate the axes: rotation about some
    # combination of them would be weak); component k of axis j is row 3 j + k
    f_q = np.concatenate([[rng.uniform(0.3, 0.6), rng.uniform(0.8, 1.3), rng.uniform(1.8, 2.6)] for _ in range(3)])
    amp_q = np.zeros((9, 3))
    for j in range(3):
        amp_q[3 * j:3 * j + 3, j] = np.array([0.26, 0.13, 0.06]) * rng.uniform(0.85, 1.0, 3)
    ph_q = rng.uniform(0, 2 * np.pi, (9, 3))
    f_p = np.array([rng.uniform(0.15, 0.3), rng.uniform(0.3, 0.7)])
    amp_p = np.array([0.02, 0.008])[:, None] * rng.uniform(0.7, 1.0, (2, 3))
    ph_p = rng.uniform(0, 2 * np.pi, (2, 3))

    def envelope(t):
        e, de, dde = smoothstep5((t - rest_s) / ramp_s)
        return e, de / ramp_s, dde / ramp_s ** 2

    def position(t):
        e, de, dde = envelope(t)
        x, dx, ddx = multisine(t, amp_p, f_p, ph_p)
        x0, _, _ = multisine(np.zeros(1), amp_p, f_p, ph_p)  # start (and rest) at the nominal position
        x = x - x0
        return (NOMINAL_P_C_M + e[:, None] * x, de[:, None] * x + e[:, None] * dx,
                dde[:, None] * x + 2 * de[:, None] * dx + e[:, None] * ddx)

    def attitude(t):
        e, de, _ = envelope(t)
        phi, dphi, _ = multisine(t, amp_q, f_q, ph_q)
        return e[:, None] * phi, de[:, None] * phi + e[:, None] * dphi

    return _nominal("calibration_motion", position, [attitude],
                    description="brisk free-hand rotation about all axes (+-35 deg, 3-4 rad/s) for the "
                                "marker-body calibration")


TARGET_HOLD_S = 1.0  # calibration_target: time each pose is held
TARGET_N_POSES = 24


def target_poses(rig: Rig, markers_T_m: np.ndarray, rng: np.random.Generator, n: int = TARGET_N_POSES,
                 depth_m: tuple[float, float] = (0.6, 1.3), max_tilt_deg: float = 40.0,
                 max_turn_deg: float = 60.0, margin_px: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """Well-spread, tilted poses ``(p_C (n, 3), q_TC (n, 4))`` of a planar target facing the cameras.

    Pose ``k`` is aimed at a random point of camera ``k mod 2``'s image (uniform over the
    central 80 %) at a random depth, tilted 10 deg to ``max_tilt_deg`` out of plane and turned
    up to ``max_turn_deg`` in plane. Two thirds of the poses must show every LED inside both images (for
    stereo calibration); the others inside the image they were aimed at (image corners
    for intrinsics and distortion). Rejection sampling from ``rng``.
    """
    c_T = markers_T_m.mean(axis=0)
    max_turn = np.deg2rad(max_turn_deg)
    R0 = np.diag([1.0, -1.0, -1.0])  # target normal z_T towards the cameras, x_T along x_C
    P, Q = [], []
    for k in range(n):
        aim = k % 2
        need_both = k % 3 != 2
        for _ in range(2000):
            cam = rig.cameras[aim]
            uv = np.array([[rng.uniform(0.1, 0.9) * cam.width, rng.uniform(0.1, 0.9) * cam.height]])
            o, d = rays_C(cam, uv)
            z = rng.uniform(*depth_m)
            # point on the ray at depth z in that camera: X_Ci.z = z
            d_ci = cam.R_Ci_C @ d[0]
            centre = o + d[0] * (z / d_ci[2])
            tilt = rng.normal(size=2)
            tilt *= np.deg2rad(rng.uniform(10.0, max_tilt_deg)) / np.linalg.norm(tilt)
            R = so3.exp(np.r_[tilt, 0.0]) @ R0 @ so3.exp(np.r_[0.0, 0.0, rng.uniform(-max_turn, max_turn)])
            p = centre - R @ c_T
            m_C = p + markers_T_m @ R.T
            ok = []
            for c in rig.cameras:
                X = to_camera(c, m_C)
                uvm = project(c, m_C)
                ok.append(bool(np.all(X[:, 2] > 0.2) and np.all(
                    (uvm >= margin_px) & (uvm <= [c.width - 1 - margin_px, c.height - 1 - margin_px]))))
            if (all(ok) if need_both else ok[aim]):
                P.append(p)
                Q.append(so3.rot_to_quat(R))
                break
        else:
            raise ValueError("could not place the calibration target in view; check the rig's cameras")
    return np.array(P), np.array(Q)


def calibration_target(rig: Rig, rng: np.random.Generator, *, target=None, n_poses: int = TARGET_N_POSES,
                       hold_s: float = TARGET_HOLD_S) -> PoseSequence:
    """The planar LED target (``rig.io.load_target()`` by default) held still in many poses.

    The tracked "body" of this scenario is the target frame ``T``: truth ``p_C``/``q_BC`` are
    the target's pose (``q_TC``), the blobs are its LEDs, and the IMU (irrelevant here)
    measures the target's own motion, as if it were fixed to it.
    """
    if target is None:
        target = load_target()
    P, Q = target_poses(rig, target.markers_T_m, rng, n_poses)
    order = [0]  # visit the poses nearest-first, so that the moves stay short
    left = list(range(1, len(P)))
    while left:
        k = order[-1]
        j = min(left, key=lambda i: move_duration(P[k], Q[k], P[i], Q[i], 0.4, 1.2))
        order.append(j)
        left.remove(j)
    P, Q = P[order], Q[order]
    seq = PoseSequence("calibration_target", P, Q, hold_s, v_max_m_s=0.4, w_max_rad_s=1.2,
                       description=f"planar {len(target.markers_T_m)}-LED target in {n_poses} poses held "
                                   f"{hold_s:g} s (camera and stereo calibration)")
    seq.markers_B_m = np.asarray(target.markers_T_m, dtype=float)
    seq.target = target
    return seq


# ---------------------------------------------------------------- several bodies (navigation)

R_FACING = np.diag([1.0, -1.0, -1.0])  # a tool frame whose z_T points at the cameras, y_T up
NAV_REFERENCE_P_C_M = np.array([-0.20, 0.17, 1.0])  # patient reference array: below-left of the unit
NAV_PIVOT_SLOTS_C_M = (np.array([0.30, 0.22, 0.93]), np.array([-0.30, -0.20, 1.0]))  # pivot points (tips)
NAV_PIVOT_LEAN_RAD = (-0.5, 0.5)  # each pivoting tool leans towards the image centre (about z_C)
NAV_STATIC_SLOTS_C_M = (np.array([-0.20, 0.02, 1.05]), np.array([0.20, -0.16, 1.05]))
BREATH_AMP_M = 0.0025  # half peak-to-peak along the breathing direction (5 mm peak to peak)
BREATH_DIR_C = np.array([0.1, -0.6, -0.8]) / np.linalg.norm([0.1, -0.6, -0.8])  # up and towards the cameras


def breathing(p0_C, R0, rng: np.random.Generator, *, amp_m: float = BREATH_AMP_M, tilt_rad: float = 0.004,
              name: str = "breathing") -> Trajectory:
    """A patient reference array moving with respiration: 0.2-0.3 Hz (drawn), ``amp_m`` along
    ``BREATH_DIR_C`` with a second harmonic (inhale and exhale differ), and a small tilt about
    ``x_T`` (``tilt_rad``, the chest wall turning), both closed form."""
    f = rng.uniform(0.2, 0.3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    amp = np.array([[amp_m], [0.25 * amp_m]]) * BREATH_DIR_C[None, :]  # (2, 3)
    freq = np.array([f, 2 * f])
    phase = np.array([[ph[0]] * 3, [ph[1]] * 3])

    def position(t):
        x, dx, ddx = multisine(t, amp, freq, phase)
        return p0_C + x, dx, ddx

    def attitude(t):
        phi, dphi, _ = multisine(t, np.array([[tilt_rad, 0.0, 0.0]]), np.array([f]), np.array([[ph[2]] * 3]))
        return phi, dphi

    return Trajectory(name, position, so3.rot_to_quat(R0), [attitude],
                      description=f"breathing: {2 * amp_m * 1e3:.0f} mm at {f:.2f} Hz")


class PivotTrajectory:
    """A tool turning about its tip held fixed at ``pivot_C`` (pivot calibration).

    Attitude ``R(t) = R0 Exp(phi(t))`` (body side, multi-sines about the three ``T`` axes, ``amp_rad``
    each, 0.12-0.45 Hz, drawn), origin ``p(t) = pivot_C - R(t) tip_T``, so the tip never moves;
    ``v = -R (omega_T x tip_T)``. The acceleration (measured by nothing: a tool has no IMU) is
    the central difference of ``v`` over 1 ms.
    """

    def __init__(self, name: str, pivot_C, tip_T, R0, rng: np.random.Generator, amp_rad=(0.28, 0.12, 0.28)):
        self.name = name
        self.pivot_C = np.asarray(pivot_C, dtype=float)
        self.tip_T = np.asarray(tip_T, dtype=float)
        f = np.array([[rng.uniform(0.12, 0.2), rng.uniform(0.25, 0.45)] for _ in range(3)])  # (axis, 2)
        a = np.asarray(amp_rad, dtype=float)
        self._amp = np.zeros((6, 3))
        self._freq = f.reshape(-1)
        for j in range(3):
            self._amp[2 * j:2 * j + 2, j] = [0.7 * a[j], 0.4 * a[j]]
        self._phase = rng.uniform(0, 2 * np.pi, (6, 3))
        self._att = Trajectory(name, constant_position(np.zeros(3)), so3.rot_to_quat(R0), [self._phi])
        self.description = f"pivoting about its tip at {np.round(self.pivot_C, 3).tolist()} m"

    def _phi(self, t):
        phi, dphi, _ = multisine(t, self._amp, self._freq, self._phase)
        return phi, dphi

    def _pv(self, t):
        k = self._att(t)
        R = so3.quat_to_rot_batch(k.q_BC)
        p = self.pivot_C - R @ self.tip_T
        v = -np.einsum("nij,nj->ni", R, np.cross(k.omega_B, self.tip_T))
        return k, p, v

    def __call__(self, t) -> Kinematics:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        k, p, v = self._pv(t)
        h = 5e-4
        a = (self._pv(t + h)[2] - self._pv(t - h)[2]) / (2 * h)
        return Kinematics(p, v, a, k.q_BC, k.omega_B)


def still(name: str, p_C, R0) -> Trajectory:
    return Trajectory(name, constant_position(p_C), so3.rot_to_quat(R0), description="held still")


def navigation(rig: Rig, rng: np.random.Generator) -> Trajectory:
    """Navigated surgery: the Sensor Unit free-hand (``freehand``, drawn first from ``rng``), the
    rig's reference tool breathing at ``NAV_REFERENCE_P_C_M`` (:func:`breathing`), each other tool
    with a tip pivoting about a fixed point (:class:`PivotTrajectory`, the slots
    ``NAV_PIVOT_SLOTS_C_M``; the shaft leans 20 deg back and ``NAV_PIVOT_LEAN_RAD`` sideways, up to
    about +-25 deg of pivoting), each tool without a tip still
    (``NAV_STATIC_SLOTS_C_M``). Every tool faces the cameras (``R_FACING``). On a rig without
    tools this is ``freehand``. With the example ``rig/data/navigation-rig.json`` every marker
    of every body stays in both images and no two bodies' blobs meet (tested)."""
    unit = freehand(rig, rng)
    unit.name = "navigation"
    tools: dict[str, object] = {}
    pivots, statics = list(NAV_PIVOT_SLOTS_C_M), list(NAV_STATIC_SLOTS_C_M)
    for t in getattr(rig, "tools", ()):
        if t.name == rig.reference:
            tools[t.name] = breathing(NAV_REFERENCE_P_C_M, R_FACING, rng, name=t.name)
        elif t.tip_T_m is not None and pivots:
            lean = NAV_PIVOT_LEAN_RAD[len(NAV_PIVOT_SLOTS_C_M) - len(pivots)]
            tools[t.name] = PivotTrajectory(t.name, pivots.pop(0), t.tip_T_m,
                                            so3.exp([0.0, 0.0, lean]) @ R_FACING @ so3.exp([-0.35, 0.0, 0.0]), rng)
        elif statics:
            tools[t.name] = still(t.name, statics.pop(0), R_FACING)
        else:
            raise ValueError(f"the navigation scenario places at most {len(NAV_STATIC_SLOTS_C_M)} tools without "
                             f"a tip and {len(NAV_PIVOT_SLOTS_C_M)} with one besides the reference")
    unit.tools = tools
    names = ", ".join(f"{n} {getattr(tr, 'description', '')}" for n, tr in tools.items())
    unit.description = "navigation: the Sensor Unit free-hand" + (f"; {names}" if names else "")
    return unit


ScenarioFactory = Callable[[Rig, np.random.Generator], Trajectory]

SCENARIOS: dict[str, ScenarioFactory] = {
    "static": static,
    "slow_linear": slow_linear,
    "fast_oscillation": fast_oscillation,
    "freehand": freehand,
    "static_orientations": static_orientations,
    "tumbling": tumbling,
    "calibration_target": calibration_target,
    "calibration_motion": calibration_motion,
    "navigation": navigation,
}


def make_scenario(name: str, rig: Rig, rng: np.random.Generator) -> Trajectory:
    """The trajectory of scenario ``name``; ``ValueError`` listing the valid names otherwise."""
    try:
        factory = SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}") from None
    return factory(rig, rng)


class Schedule:
    """Piecewise trajectory over elapsed simulation time ``t`` (s since the first sample).

    Starts with one scenario at ``t = 0``; :meth:`switch` appends a smooth transition
    (stop the running motion in ``stop_s``, move rest-to-rest to the new scenario's start
    pose, start the new motion from rest in ``start_s``). Acceleration and angular rate
    stay continuous through a switch, so the IMU stays consistent with the cameras.
    """

    def __init__(self, traj: Trajectory):
        self._starts = [0.0]
        self._fns: list[TrajectoryFn] = [traj]
        self._owners = [traj]  # the scenario whose object moves in each segment
        self.current = traj
        self.switches: list[tuple[float, str]] = []
        # (scenario, t_begin, t_end, offset): from t_begin to t_end the scenario runs on its own
        # clock, elapsed time t = tau + offset
        self.runs: list[list] = [[traj, 0.0, np.inf, 0.0]]

    @property
    def name(self) -> str:
        return self.current.name

    def __call__(self, t) -> Kinematics:
        return _dispatch(self._starts, self._fns, t)

    def owners(self, t) -> list:
        """The scenario whose object is moving at each time ``t`` (for its markers)."""
        idx = np.maximum(np.searchsorted(np.asarray(self._starts), np.atleast_1d(t), side="right") - 1, 0)
        return [self._owners[int(i)] for i in idx]

    def tools(self, t, names) -> dict[str, tuple[Kinematics, np.ndarray]]:
        """Poses of the tools ``names`` at times ``t``: ``{name: (Kinematics (N,), present (N,))}``.
        A tool is present while a scenario that moves it (``traj.tools``) owns the scene, on that
        scenario's clock (time since its first segment began); elsewhere its rows are nan."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        starts = np.asarray(self._starts)
        idx = np.maximum(np.searchsorted(starts, t, side="right") - 1, 0)
        first = list(range(len(self._owners)))  # first segment of each owner's unbroken stretch
        for i in range(1, len(first)):
            if self._owners[i] is self._owners[i - 1]:
                first[i] = first[i - 1]
        out = {}
        for name in names:
            n = len(t)
            p, v, a, w = (np.full((n, 3), np.nan) for _ in range(4))
            q = np.full((n, 4), np.nan)
            present = np.zeros(n, bool)
            for i in np.unique(idx):
                fn = getattr(self._owners[int(i)], "tools", {}).get(name)
                if fn is None:
                    continue
                sel = np.nonzero(idx == i)[0]
                k = fn(t[sel] - starts[first[int(i)]])
                p[sel], v[sel], a[sel], q[sel], w[sel] = k.p_C, k.v_C, k.a_C, k.q_BC, k.omega_B
                present[sel] = True
            out[name] = (Kinematics(p, v, a, q, w), present)
        return out

    def switch(self, t_s: float, new: Trajectory, *, stop_s: float = 0.6, start_s: float = 0.6) -> float:
        """Switch to ``new`` from elapsed time ``t_s`` on; returns when the new motion starts."""
        starts, fns = list(self._starts), list(self._fns)
        cut = int(np.searchsorted(np.asarray(starts), t_s, side="right"))
        frozen = _Frozen(starts[:cut], fns[:cut])  # the motion up to now (never changes again)
        stop = time_warped(frozen, stop_warp(t_s, t_s, stop_s))
        t1 = t_s + stop_s
        a = frozen(t_s + 0.5 * stop_s)
        b = new(0.0)
        T = move_duration(a.p_C[0], a.q_BC[0], b.p_C[0], b.q_BC[0])
        move = rest_to_rest(a.p_C[0], a.q_BC[0], b.p_C[0], b.q_BC[0], t1, T)
        t2 = t1 + T
        go = time_warped(new, start_warp(t2, start_s))
        if float(np.dot(move(np.array([t2])).q_BC[0], b.q_BC[0])) < 0:  # same rotation, keep the sign
            go = sign_flipped(go)
        old_owner = self._owners[max(cut - 1, 0)]
        self._starts = starts[:cut] + [t_s, t1, t2]
        self._fns = fns[:cut] + [stop, move, go]
        self._owners = self._owners[:cut] + [old_owner, new, new]
        self.runs[-1][2] = min(self.runs[-1][2], t_s)
        self.runs.append([new, t2, np.inf, t2 + 0.5 * start_s])  # start_warp: tau = t - t2 - start_s/2
        self.current = new
        self.switches.append((t_s, new.name))
        return t2


class _Frozen:
    """A snapshot of a schedule's segments (a plain function of elapsed time)."""

    def __init__(self, starts, fns):
        self._starts = list(starts)
        self._fns = list(fns)

    def __call__(self, t) -> Kinematics:
        return _dispatch(self._starts, self._fns, t)


def _dispatch(starts, fns, t) -> Kinematics:
    """Evaluate piecewise segments (segment i from ``starts[i]`` on) at times ``t``, order kept."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if len(t) == 0:
        return Kinematics.empty()
    idx = np.maximum(np.searchsorted(np.asarray(starts), t, side="right") - 1, 0)
    if np.all(idx == idx[0]):
        return fns[int(idx[0])](t)
    parts, order = [], []
    for i in np.unique(idx):
        sel = np.nonzero(idx == i)[0]
        parts.append(fns[int(i)](t[sel]))
        order.append(sel)
    k = Kinematics.concat(parts)
    inv = np.empty(len(t), dtype=int)
    inv[np.concatenate(order)] = np.arange(len(t))
    return k.take(inv)


__all__ = ["SCENARIOS", "make_scenario", "Schedule", "NOMINAL_P_C_M", "NOMINAL_Q_BC", "RAIL_DIR_C",
           "orientation_set", "static", "slow_linear", "fast_oscillation", "freehand", "static_orientations",
           "tumbling", "calibration_target", "calibration_motion", "target_poses", "constant_factor", "navigation",
           "breathing", "PivotTrajectory", "still", "R_FACING", "NAV_REFERENCE_P_C_M", "NAV_PIVOT_SLOTS_C_M"]
