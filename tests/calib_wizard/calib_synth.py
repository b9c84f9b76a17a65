"""Synthetic data from first principles for the calibration tests (known truth, seeded).

IMU: the sensor model of thesis 2.2.5 inverted through the rig's raw-count
conversion (``rig.imu.physical_to_raw``), white noise at the rig's densities
(per-sample sigma = density * sqrt(rate)), quantised to whole counts.
Cameras: ``fusion.camera.project`` with 0.3 px Gaussian noise, then rounded to
whole pixels (blob centres of a Wiimote-like sensor).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from fusion import camera as fcam
from fusion import so3
from rig.imu import physical_to_raw, quantise_counts
from rig.model import Imu

G_C = np.array([0.0, 9.81, 0.0])


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    return Rotation.random(n, random_state=rng.integers(2**31)).as_matrix()


def imu_counts(imu: Imu, omega_B: np.ndarray, a_B: np.ndarray, rng: np.random.Generator,
               white_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Quantised raw counts ``(gyro, accel)`` of true rate / specific force ``(N, 3)`` plus white noise."""
    wr, ar = physical_to_raw(imu, omega_B, a_B)
    sg = imu.noise.gyro_white_rad_s_rtHz * np.sqrt(imu.rate_hz) * white_scale / imu.gyro_lsb_rad_s
    sa = imu.noise.accel_white_m_s2_rtHz * np.sqrt(imu.rate_hz) * white_scale / imu.accel_lsb_m_s2
    wr = wr + rng.normal(0.0, sg, wr.shape)
    ar = ar + rng.normal(0.0, sa, ar.shape)
    return quantise_counts(wr), quantise_counts(ar)


def static_orientations(imu: Imu, R_BC: np.ndarray, seconds: float, rng: np.random.Generator,
                        g_C: np.ndarray = G_C, move_s: float = 1.0):
    """Raw IMU samples (gyro rad/s, accel m/s^2 -- lsb * counts) for static holds at ``R_BC[i]``,
    joined by ``move_s`` of smooth rotation (slerp with a bump in rate), and the hold index ranges."""
    fs = imu.rate_hz
    n_hold, n_move = int(seconds * fs), int(move_s * fs)
    om, acc, holds = [], [], []
    k = 0
    for i, R in enumerate(R_BC):
        f = -R.T @ g_C
        om.append(np.zeros((n_hold, 3)))
        acc.append(np.tile(f, (n_hold, 1)))
        holds.append((k, k + n_hold))
        k += n_hold
        if i + 1 < len(R_BC) and n_move > 0:
            rel = so3.log(R.T @ R_BC[i + 1])  # body-frame rotation vector to the next hold
            s = np.arange(n_move) / n_move
            prog = s - np.sin(2 * np.pi * s) / (2 * np.pi)  # smooth 0 -> 1
            rate = (1 - np.cos(2 * np.pi * s)) / (n_move / fs)
            Rs = [R @ so3.exp(rel * p) for p in prog]
            om.append(rate[:, None] * rel[None])
            acc.append(np.array([-Ri.T @ g_C for Ri in Rs]))
            k += n_move
    omega, a = np.vstack(om), np.vstack(acc)
    gc, ac = imu_counts(imu, omega, a, rng)
    return gc * imu.gyro_lsb_rad_s, ac * imu.accel_lsb_m_s2, holds


def imu_with(imu: Imu, **kw) -> Imu:
    return replace(imu, **kw)


def orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def blobs(cam, X_C: np.ndarray, rng: np.random.Generator, sigma_px: float = 0.3) -> np.ndarray:
    """Projected points with Gaussian pixel noise, rounded to whole pixels."""
    uv = fcam.project(cam, X_C)
    return np.rint(uv + rng.normal(0.0, sigma_px, uv.shape))


def target_pose_facing(rng: np.random.Generator, centre_C: np.ndarray, max_tilt_deg: float,
                       target_centre_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R_TC, t)`` with the target centre at ``centre_C``, its z axis pointing away from the
    camera (front facing the camera, OpenCV chessboard convention) tilted up to ``max_tilt_deg``
    and rolled at random."""
    view = centre_C / np.linalg.norm(centre_C)
    # base: target z along the viewing ray, random roll about it
    z = view
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R0 = np.c_[x, y, z] @ so3.exp(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
    tilt = np.radians(max_tilt_deg) * np.sqrt(rng.uniform(0.0, 1.0))
    axis_ang = rng.uniform(0, 2 * np.pi)
    R = so3.exp(tilt * np.array([np.cos(axis_ang), np.sin(axis_ang), 0.0]) @ R0.T) @ R0
    t = centre_C - R @ target_centre_T
    return R, t


def still_frames(uv: np.ndarray, n_frames: int, rng: np.random.Generator, sigma_px: float = 0.3) -> np.ndarray:
    """``(n_frames, n, 2)`` blob frames of a still target: noise, then rounding, in every frame."""
    return np.rint(uv[None] + rng.normal(0.0, sigma_px, (n_frames,) + uv.shape))


def camera_views(cam, target, n: int, rng: np.random.Generator, *, depth=(0.5, 1.2), max_tilt_deg=50.0,
                 sigma_px: float = 0.3, margin_px: float = 20.0, shuffle: bool = True, n_frames: int = 1):
    """``n`` views of ``target`` by camera ``cam`` (its own frame = C for a reference camera):
    centres spread over the image, random depth, tilt and roll, front facing. Returns
    ``(blobs list (shuffled order), true order list, poses [(R_TCi, t)])``. With ``n_frames > 1``
    each view is the mean of that many still frames (what :func:`average_still_views` gives)."""
    from fusion import camera as fc

    obj = np.asarray(target.markers_T_m, dtype=float)
    c_T = obj.mean(axis=0)
    out, truth, poses = [], [], []
    Kinv = np.linalg.inv(cam.K)
    while len(out) < n:
        u = rng.uniform(0, cam.width)
        v = rng.uniform(0, cam.height)
        z = rng.uniform(*depth)
        centre = z * (Kinv @ np.array([u, v, 1.0]))
        R, t = target_pose_facing(rng, centre, max_tilt_deg, c_T)
        X_Ci = obj @ R.T + t
        uv = fc.project_Ci(cam, X_Ci)
        if not np.all(fc.in_image(cam, uv, margin_px)):
            continue
        b = still_frames(uv, n_frames, rng, sigma_px).mean(axis=0)
        perm = rng.permutation(len(b)) if shuffle else np.arange(len(b))
        out.append(b[perm])
        truth.append(perm)
        poses.append((R, t))
    return out, truth, poses


def _right_jacobian(phi: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(phi)
    K = so3.skew(phi)
    if a < 1e-8:
        return np.eye(3) - 0.5 * K
    return np.eye(3) - (1 - np.cos(a)) / a**2 * K + (a - np.sin(a)) / a**3 * (K @ K)


def freehand(rng: np.random.Generator, seconds: float, *, rot_amp=0.6, pos_amp=0.05, t0_s: float = 1000.0,
             imu_rate=250.0, cam_rate=50.0, cam_offset_s=0.0013, R0=None, p0=None, g_C=G_C):
    """Analytic free-hand motion of the body: ``p(t) = p0 + sum A sin``, ``R_BC = R0 Exp(phi(t))`` with
    ``phi = sum B sin`` (0.4-1.6 Hz). Returns the exact ``omega_B = J_r(phi) phi'`` and
    ``f_B = R^T (p'' - g)`` at IMU times, and the body pose at camera times."""
    R0 = so3.exp(np.array([0.0, np.pi, 0.0])) if R0 is None else R0  # facing the camera
    p0 = np.array([-0.1, 0.0, 0.9]) if p0 is None else p0
    nf = 3
    fr = rng.uniform(0.4, 1.6, (nf, 3))
    ph = rng.uniform(0, 2 * np.pi, (nf, 3))
    B = rot_amp / nf * rng.uniform(0.6, 1.0, (nf, 3))
    fp = rng.uniform(0.3, 1.2, (nf, 3))
    pp = rng.uniform(0, 2 * np.pi, (nf, 3))
    A = pos_amp / nf * rng.uniform(0.5, 1.0, (nf, 3))

    def phi(t, der=0):
        w = 2 * np.pi * fr
        arg = w[None] * t[:, None, None] + ph[None]
        if der == 0:
            return np.sum(B * np.sin(arg), axis=1)
        return np.sum(B * w * np.cos(arg), axis=1)

    def pos(t, der=0):
        w = 2 * np.pi * fp
        arg = w[None] * t[:, None, None] + pp[None]
        if der == 0:
            return p0 + np.sum(A * np.sin(arg), axis=1)
        return np.sum(-A * w * w * np.sin(arg), axis=1)

    ti = np.arange(0.0, seconds, 1.0 / imu_rate)
    tc = np.arange(0.2, seconds - 0.2, 1.0 / cam_rate) + cam_offset_s
    P, dP = phi(ti), phi(ti, 1)
    R_i = np.array([R0 @ so3.exp(x) for x in P])
    omega = np.array([_right_jacobian(x) @ dx for x, dx in zip(P, dP)])
    f = np.einsum("nji,nj->ni", R_i, pos(ti, 2) - g_C)
    R_c = np.array([R0 @ so3.exp(x) for x in phi(tc)])
    return ti + t0_s, omega, f, tc + t0_s, pos(tc), R_c


def optical_marker_poses(p_C, R_BC, R_MB, d_B, rng, sigma_pos_m=5e-4, sigma_rot_rad=8e-3):
    """The optical tracker's marker-frame pose ``(r_C, q_MC)`` with noise (defaults: what
    ``fusion.optical.OpticalTracker`` achieves on the simulator at 0.93 m: ~0.4 mm, ~0.4 deg)."""
    r = p_C + np.einsum("nij,j->ni", R_BC, d_B) + rng.normal(0, sigma_pos_m, p_C.shape)
    R_MC = np.einsum("nij,jk->nik", R_BC, R_MB)
    q = np.array([so3.rot_to_quat(R @ so3.exp(rng.normal(0, sigma_rot_rad, 3))) for R in R_MC])
    return r, q


def check_result(res, kind: str) -> dict:
    """``to_fields()`` names rig calibration fields of ``kind`` (``rig.fields.classify``), and both
    it and ``quality()`` are JSON-ready (what storage and the wizard pages need)."""
    import json

    from rig.fields import classify

    fields = res.to_fields()
    assert fields, "a result determines at least one field"
    for path in fields:
        assert classify(path)[0] == kind, path
    json.dumps(fields)
    json.dumps(res.quality(), allow_nan=False)
    return fields
