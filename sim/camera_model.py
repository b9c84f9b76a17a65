"""Simulated blob cameras (Wiimote-like point sensors, thesis 5.1.1 and 2.1.1.1).

For each exposure (both cameras triggered together) and marker ``m_B``::

    m_C  = p_C + R_BC m_B                                   # marker in the reference frame
    X_Ci = R_Ci_C m_C + t_Ci_C                              # skip when X_Ci.z <= 0 (behind)
    uv   = project(K_i, dist_i, X_Ci) + N(0, sigma_px^2 I)  # fusion.camera.project (OpenCV model)
    uv   = quantum * round(uv / quantum)                    # whole pixels like the Wiimote, or 1/16 px

Blobs outside the image ``[0, w-1] x [0, h-1]`` are dropped (the sensor cannot
report them), occluded markers are removed, spurious blobs are added, and the
list is shuffled (the sensor does not label blobs). Blob size falls with
distance, ``round(k / z)`` clipped to 0..15 (the Wiimote's range; about 6 at
0.93 m, as in the independent sample).
"""
from __future__ import annotations

import numpy as np

from fusion.camera import project_Ci, to_camera
from fusion.so3 import quat_to_rot_batch
from rig.model import Rig
from sim.kinematics import Kinematics
from sim.options import SimOptions

Blobs = list[tuple[float, float, int]]


class CameraModel:
    def __init__(self, rig: Rig, options: SimOptions, rng: np.random.Generator):
        self.rig = rig
        self.opt = options
        self._rng = rng

    def project_markers(self, kin: Kinematics, markers_B_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ``(uv (M, n_cam, n_mk, 2), depth (M, n_cam, n_mk))`` (``uv`` nan behind a camera)."""
        M, nm = len(kin), len(markers_B_m)
        R = quat_to_rot_batch(kin.q_BC)
        m_C = kin.p_C[:, None, :] + np.einsum("nij,mj->nmi", R, markers_B_m)  # (M, nm, 3)
        uv = np.full((M, len(self.rig.cameras), nm, 2), np.nan)
        depth = np.empty((M, len(self.rig.cameras), nm))
        for i, cam in enumerate(self.rig.cameras):
            X = to_camera(cam, m_C.reshape(-1, 3))
            z = X[:, 2]
            depth[:, i, :] = z.reshape(M, nm)
            front = z > 0
            u = np.full((len(X), 2), np.nan)
            if np.any(front):
                u[front] = project_Ci(cam, X[front])
            uv[:, i] = u.reshape(M, nm, 2)
        return uv, depth

    def _occluded(self, t_rel: np.ndarray, n_cam: int, nm: int) -> np.ndarray:
        occ = np.zeros((len(t_rel), n_cam, nm), bool)
        for o in self.opt.occlusions:
            rows = (t_rel >= o.t_start_s) & (t_rel < o.t_end_s)
            if not np.any(rows):
                continue
            cams = [c for c in (range(n_cam) if o.cameras is None else o.cameras) if c < n_cam]
            mks = [m for m in (range(nm) if o.markers is None else o.markers) if m < nm]
            for c in cams:
                occ[np.ix_(rows, [c], mks)] = True
        return occ

    def observe(self, t_rel: np.ndarray, kin: Kinematics, markers_B_m: np.ndarray
                ) -> tuple[list[list[Blobs]], np.ndarray, np.ndarray]:
        """Blob lists ``[frame][camera] -> [(x_px, y_px, size)]`` for exposures at ``t_rel``
        (s since the start) with poses ``kin``, plus the noise-free ``uv`` and the mask of
        markers whose blob was reported."""
        opt, rng = self.opt, self._rng
        cams = self.rig.cameras
        M, nc, nm = len(kin), len(cams), len(markers_B_m)
        uv0, depth = self.project_markers(kin, markers_B_m)
        uv = uv0 + (self._pixel_noise(uv0.shape) if opt.pixel_noise_px > 0 else 0.0)
        q = opt.pixel_quantum_px
        uv = np.round(uv / q) * q
        W = np.array([c.width for c in cams], dtype=float)[None, :, None]
        H = np.array([c.height for c in cams], dtype=float)[None, :, None]
        with np.errstate(invalid="ignore"):
            inside = (depth > 0) & (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
        visible = inside & ~self._occluded(t_rel, nc, nm)
        size = np.clip(np.rint(opt.blob_size_k_m / np.maximum(depth, 1e-3)), 0, 15).astype(int)
        out: list[list[Blobs]] = []
        for j in range(M):
            row = []
            for i, cam in enumerate(cams):
                sel = np.nonzero(visible[j, i])[0]
                blobs = [(float(uv[j, i, k, 0]), float(uv[j, i, k, 1]), int(size[j, i, k])) for k in sel]
                if opt.spurious_prob > 0 and rng.random() < opt.spurious_prob:
                    b = self._spurious(cam, blobs)
                    if b is not None:
                        blobs.append(b)
                if len(blobs) > 1:
                    blobs = [blobs[k] for k in rng.permutation(len(blobs))]
                row.append(blobs[:opt.max_blobs])
            out.append(row)
        return out, uv0, visible

    def _pixel_noise(self, shape) -> np.ndarray:
        """Pixel noise of std ``pixel_noise_px`` drawn from ``pixel_noise_dist``."""
        rng, s, kind = self._rng, self.opt.pixel_noise_px, self.opt.pixel_noise_dist
        if kind == "laplace":
            return rng.laplace(0.0, s / np.sqrt(2.0), shape)
        if kind == "student3":  # variance of t(3) is 3
            return rng.standard_t(3.0, shape) * (s / np.sqrt(3.0))
        if kind == "uniform":
            return rng.uniform(-np.sqrt(3.0) * s, np.sqrt(3.0) * s, shape)
        return rng.standard_normal(shape) * s

    def _spurious(self, cam, blobs: Blobs):
        """One false blob: half the time a reflection 4-20 px from a real blob, else anywhere."""
        rng, q = self._rng, self.opt.pixel_quantum_px
        if blobs and rng.random() < 0.5:
            x, y, _ = blobs[int(rng.integers(len(blobs)))]
            r, a = rng.uniform(4.0, 20.0), rng.uniform(0, 2 * np.pi)
            x, y = x + r * np.cos(a), y + r * np.sin(a)
        else:
            x, y = rng.uniform(0, cam.width - 1), rng.uniform(0, cam.height - 1)
        x, y = round(x / q) * q, round(y / q) * q
        if not (0 <= x <= cam.width - 1 and 0 <= y <= cam.height - 1):
            return None
        return float(x), float(y), int(rng.integers(1, 4))


__all__ = ["CameraModel"]
