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
0.93 m, as in the independent sample). Several bodies share the frames
(:meth:`CameraModel.observe_bodies`): their blobs are mixed, blobs that fall on
each other merge, and a camera that reports at most ``max_blobs`` keeps the
largest (brightest) ones.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.camera import project_Ci, to_camera
from fusion.so3 import quat_to_rot_batch
from rig.model import Rig
from sim.kinematics import Kinematics
from sim.options import SimOptions

Blobs = list[tuple[float, float, int]]


@dataclass
class BodyView:
    """One body in a batch of exposures: its name for the occlusion windows (``None``: the
    Sensor Unit), markers in its own frame, poses, and where it is in the scene at all."""

    occlusion_name: str | None
    markers_X_m: np.ndarray  # (n, 3)
    kin: Kinematics  # (M,) poses of the body frame in C
    present: np.ndarray | None = None  # (M,) bool; None: always


def _merge(cand: list) -> list:
    """Merge marker blobs closer than the mean of their sizes (px) into one (see observe_bodies)."""
    out = list(cand)
    merged = True
    while merged:
        merged = False
        for a in range(len(out)):
            for b in range(a + 1, len(out)):
                xa, ya, sa, za = out[a][:4]
                xb, yb, sb, zb = out[b][:4]
                if (xa - xb) ** 2 + (ya - yb) ** 2 < (0.5 * (sa + sb)) ** 2:
                    wa, wb = max(sa, 1) ** 2, max(sb, 1) ** 2
                    x = (wa * xa + wb * xb) / (wa + wb)
                    y = (wa * ya + wb * yb) / (wa + wb)
                    s = int(min(15, round(np.hypot(sa, sb))))
                    out[a] = (x, y, s, min(za, zb), -2, -1)  # -2: a merged blob, neither marker's
                    del out[b]
                    merged = True
                    break
            if merged:
                break
    return out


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

    def _occluded(self, t_rel: np.ndarray, n_cam: int, nm: int, body: str | None = None) -> np.ndarray:
        """Markers hidden by the occlusion windows of ``body`` (``None``: the Sensor Unit)."""
        occ = np.zeros((len(t_rel), n_cam, nm), bool)
        for o in self.opt.occlusions:
            if getattr(o, "body", None) != body:
                continue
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
        markers whose blob was reported (one body: :meth:`observe_bodies`)."""
        blobs, uv0, vis = self.observe_bodies(t_rel, [BodyView(None, markers_B_m, kin)])
        return blobs, uv0[0], vis[0]

    def observe_bodies(self, t_rel: np.ndarray, views: "list[BodyView]"
                       ) -> tuple[list[list[Blobs]], list[np.ndarray], list[np.ndarray]]:
        """Every body's markers in the same unlabelled frames.

        Per body (in order, the Sensor Unit first): projection, noise, rounding, image bounds,
        its occlusion windows, blob size ``k / depth``. Per frame and camera: the blobs of
        all bodies together; two marker blobs whose centres are closer than the mean of their
        sizes (px) merge into one at their size^2-weighted centroid (a point sensor cannot
        separate them; it is neither marker, so neither counts as reported); a spurious blob
        (``spurious_prob``); the cap ``min(options.max_blobs, camera.max_blobs)``: the sensor
        keeps the largest blobs (brightest: the Wiimote's size is its brightness measure), ties
        broken by the nearer marker (brighter by ``1/z^2``), spurious ones last; then shuffled.

        Returns ``(blobs[frame][camera], uv0 per body (M, n_cam, n_k, 2), visible per body
        (M, n_cam, n_k))``; ``visible`` is True for markers whose own blob was sent.
        """
        opt, rng = self.opt, self._rng
        cams = self.rig.cameras
        M, nc = len(t_rel), len(cams)
        W = np.array([c.width for c in cams], dtype=float)[None, :, None]
        H = np.array([c.height for c in cams], dtype=float)[None, :, None]
        q = opt.pixel_quantum_px
        per = []  # (uv, visible, size, depth) per body
        uv0s = []
        for v in views:
            uv0, depth = self.project_markers(v.kin, v.markers_X_m)
            uv = uv0 + (self._pixel_noise(uv0.shape) if opt.pixel_noise_px > 0 else 0.0)
            uv = np.round(uv / q) * q
            with np.errstate(invalid="ignore"):
                inside = (depth > 0) & (uv[..., 0] >= 0) & (uv[..., 0] <= W - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= H - 1)
            visible = inside & ~self._occluded(t_rel, nc, len(v.markers_X_m), v.occlusion_name)
            if v.present is not None:
                visible &= np.asarray(v.present, bool)[:, None, None]
            size = np.clip(np.rint(opt.blob_size_k_m / np.maximum(depth, 1e-3)), 0, 15).astype(int)
            per.append((uv, visible, size, depth))
            uv0s.append(uv0)
        sent = [np.zeros_like(p[1]) for p in per]
        out: list[list[Blobs]] = []
        for j in range(M):
            row = []
            for i, cam in enumerate(cams):
                # (x, y, size, depth, body, marker); body -1 = spurious
                cand = [(float(p[0][j, i, k, 0]), float(p[0][j, i, k, 1]), int(p[2][j, i, k]), float(p[3][j, i, k]),
                         b, int(k)) for b, p in enumerate(per) for k in np.nonzero(p[1][j, i])[0]]
                if len(per) > 1:
                    cand = _merge(cand)
                blobs = [(c[0], c[1], c[2]) for c in cand]
                if opt.spurious_prob > 0 and rng.random() < opt.spurious_prob:
                    sb = self._spurious(cam, blobs)
                    if sb is not None:
                        cand.append((sb[0], sb[1], sb[2], np.inf, -1, -1))
                cap = min(opt.max_blobs, getattr(cam, "max_blobs", opt.max_blobs))
                if len(cand) > cap:
                    order = sorted(range(len(cand)), key=lambda n: (-cand[n][2], cand[n][3], n))
                    cand = [cand[n] for n in sorted(order[:cap])]
                if len(cand) > 1:
                    cand = [cand[k] for k in rng.permutation(len(cand))]
                for c in cand:
                    if c[4] >= 0:
                        sent[c[4]][j, i, c[5]] = True
                row.append([(c[0], c[1], c[2]) for c in cand])
            out.append(row)
        return out, uv0s, sent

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
