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

One implementation: the scalar kernel ``fusion._kernels._project``, which the filters' pixel rows
use as well (``project``, ``project_Ci`` and ``project_with_jacobian`` loop over the points in
compiled code); the formulas above are its specification, ``cv2.projectPoints`` its independent
check (``tests/fusion/test_camera.py``).
"""
from __future__ import annotations

import numpy as np

from fusion._jit import kernels
from rig.model import Camera

_NO_J = np.empty((0, 2, 3))  # "no Jacobian" for the projection kernel


def camera_row(cam: Camera) -> np.ndarray:
    """The camera as one row of the kernels' ``cams`` array (:mod:`fusion._layout`: ``R_Ci_C``
    row-major, ``t_Ci_C``, ``fx, fy, cx, cy``, ``dist``)."""
    if cam.K[0, 1] != 0.0:
        raise ValueError(f"camera {cam.name!r}: skew is not supported (OpenCV model)")
    K = cam.K
    return np.concatenate((np.asarray(cam.R_Ci_C, dtype=float).ravel(), np.asarray(cam.t_Ci_C_m, dtype=float),
                           [K[0, 0], K[1, 1], K[0, 2], K[1, 2]], np.asarray(cam.dist, dtype=float)))


def to_camera(cam: Camera, X_C: np.ndarray) -> np.ndarray:
    """Points ``(n, 3)`` in ``C`` -> ``(n, 3)`` in this camera's frame ``Ci``."""
    return np.asarray(X_C, dtype=float).reshape(-1, 3) @ cam.R_Ci_C.T + cam.t_Ci_C_m


def _points(X) -> np.ndarray:
    return np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)


def project(cam: Camera, X_C: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``(n, 2)`` of points ``(n, 3)`` given in ``C``."""
    X = _points(X_C)
    uv = np.empty((len(X), 2))
    kernels("camera").project_points(camera_row(cam), X, True, uv, _NO_J, np.empty(len(X)))
    return uv


def project_Ci(cam: Camera, X_Ci: np.ndarray) -> np.ndarray:
    """Pixel coordinates ``(n, 2)`` of points ``(n, 3)`` given in the camera's own frame."""
    X = _points(X_Ci)
    uv = np.empty((len(X), 2))
    kernels("camera").project_points(camera_row(cam), X, False, uv, _NO_J, np.empty(len(X)))
    return uv


def project_with_jacobian(cam: Camera, X_C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(uv (n, 2), J_uv_XC (n, 2, 3), depth (n,))`` for points ``X_C`` in ``C``.

    ``depth`` is ``z`` in the camera frame (a point with ``depth <= 0`` is
    behind the camera and its projection is meaningless).
    """
    X = _points(X_C)
    n = len(X)
    uv, J, z = np.empty((n, 2)), np.empty((n, 2, 3)), np.empty(n)
    kernels("camera").project_points(camera_row(cam), X, True, uv, J, z)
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
