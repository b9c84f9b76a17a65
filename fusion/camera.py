"""Camera projection with OpenCV distortion, and its Jacobian (thesis 2.1.1.1, 2.22-2.23).

Model (OpenCV convention: z along the optical axis, x right, y down; the
centre of the top-left pixel is (0, 0))::

    X_Ci = R_Ci_C @ X_C + t_Ci_C                      # extrinsics (thesis 2.12)
    x, y = X_Ci[0] / X_Ci[2], X_Ci[1] / X_Ci[2]         # normalised image plane
    r2   = x^2 + y^2,  rad = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    xd   = x rad + 2 p1 x y + p2 (r2 + 2 x^2)
    yd   = y rad + p1 (r2 + 2 y^2) + 2 p2 x y
    u    = fx xd + s yd + cx,   v = fy yd + cy          # K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]

The thesis writes the pinhole model with x along the optical axis and a single
focal length (2.10); this is the same projection in OpenCV axes with fx != fy
and lens distortion (OpenCV has no skew; the rig reader rejects one), which the thesis left out. ``J_uv_XC`` is the
analytic Jacobian ``d(u, v) / d X_C`` (chain rule through the distortion),
tested against finite differences and ``cv2.projectPoints``.

Pure numpy, vectorised over points.
"""
from __future__ import annotations

import numpy as np

from rig.model import Camera


def to_camera(cam: Camera, X_C: np.ndarray) -> np.ndarray:
    """Points ``(n, 3)`` in ``C`` -> ``(n, 3)`` in this camera's frame ``Ci``."""
    return np.asarray(X_C, dtype=float).reshape(-1, 3) @ cam.R_Ci_C.T + cam.t_Ci_C_m


def project(cam: Camera, X_C: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``(n, 2)`` of points ``(n, 3)`` given in ``C``."""
    return project_Ci(cam, to_camera(cam, X_C))


def project_Ci(cam: Camera, X_Ci: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``(n, 2)`` of points ``(n, 3)`` given in the camera's own frame."""
    X = np.asarray(X_Ci, dtype=float).reshape(-1, 3)
    x = X[:, 0] / X[:, 2]
    y = X[:, 1] / X[:, 2]
    xd, yd = _distort(cam.dist, x, y)
    K = cam.K
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=1)


def _distort(dist: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd


def project_with_jacobian(cam: Camera, X_C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(uv (n, 2), J_uv_XC (n, 2, 3), depth (n,))`` for points ``X_C`` in ``C``.

    ``depth`` is ``z`` in the camera frame (a point with ``depth <= 0`` is
    behind the camera and its projection is meaningless).
    """
    X = to_camera(cam, X_C)
    n = X.shape[0]
    z = X[:, 2]
    iz = 1.0 / z
    x = X[:, 0] * iz
    y = X[:, 1] * iz
    k1, k2, p1, p2, k3 = cam.dist
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    # d(xd, yd) / d(x, y)
    dxd_dx = rad + 2.0 * x * x * drad_dr2 + 2.0 * p1 * y + 6.0 * p2 * x
    dxd_dy = 2.0 * x * y * drad_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dx = 2.0 * x * y * drad_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dy = rad + 2.0 * y * y * drad_dr2 + 6.0 * p1 * y + 2.0 * p2 * x
    K = cam.K
    fx, fy = K[0, 0], K[1, 1]
    uv = np.stack([fx * xd + K[0, 2], fy * yd + K[1, 2]], axis=1)
    # d(u, v) / d(x, y)
    A = np.empty((n, 2, 2))
    A[:, 0, 0] = fx * dxd_dx
    A[:, 0, 1] = fx * dxd_dy
    A[:, 1, 0] = fy * dyd_dx
    A[:, 1, 1] = fy * dyd_dy
    # d(x, y) / d X_Ci = 1/z [[1, 0, -x], [0, 1, -y]]
    B = np.zeros((n, 2, 3))
    B[:, 0, 0] = iz
    B[:, 0, 2] = -x * iz
    B[:, 1, 1] = iz
    B[:, 1, 2] = -y * iz
    J = (A @ B) @ cam.R_Ci_C
    return uv, J, z


def in_image(cam: Camera, uv: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
    """Mask of pixel coordinates that fall on the sensor (OpenCV pixel centres)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= cam.width - 0.5 - margin_px)
            & (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= cam.height - 0.5 - margin_px))


def normalized(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates ``(n, 2)`` of pixels (cv2.undistortPoints)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    if not cam.has_distortion:
        Kinv = np.linalg.inv(cam.K)
        h = np.c_[uv, np.ones(len(uv))] @ Kinv.T
        return h[:, :2] / h[:, 2:3]
    import cv2  # outside hot loops only

    pts = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-15))
    return pts.reshape(-1, 2)


def rays_C(cam: Camera, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Back-projected rays in ``C``: ``(origin_C (3,), unit directions (n, 3))``."""
    xy = normalized(cam, uv)
    d_Ci = np.c_[xy, np.ones(len(xy))]
    d_C = np.linalg.solve(cam.R_Ci_C, d_Ci.T).T  # R_Ci_C^-1 (rig rotations are rounded)
    d_C /= np.linalg.norm(d_C, axis=1, keepdims=True)
    return cam.center_C_m, d_C


def projection_matrix(cam: Camera) -> np.ndarray:
    """3x4 ``P = K [R_Ci_C | t_Ci_C]`` (for cv2.triangulatePoints on undistorted pixels)."""
    return cam.K @ np.c_[cam.R_Ci_C, cam.t_Ci_C_m]
