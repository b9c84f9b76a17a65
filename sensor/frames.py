"""Typed frames of wire protocol v1 (``shared/protocol/README.md``).

Times: ``t_us`` is the raw 32-bit device counter as sent; ``t_s`` is device time
in seconds after unwrapping (filled by :class:`sensor.clock.DeviceClock`),
never re-based to zero and never host time.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TYPE_IMU = 0x01
TYPE_CAMERA = 0x02
TYPE_STATUS = 0x03
TYPE_HELLO = 0x04

PACKET_LEN = {TYPE_IMU: 18, TYPE_STATUS: 10, TYPE_HELLO: 14}  # camera: 8 + 5 n
MAX_BLOBS = 16
MAX_PACKET = 255
BLOB_SCALE = 16.0  # wire units per pixel (1/16 px)


@dataclass(frozen=True)
class ImuFrame:
    seq: int
    t_us: int
    gyro: tuple[int, int, int]  # raw counts, body axes
    accel: tuple[int, int, int]
    t_s: float = float("nan")
    type: int = field(default=TYPE_IMU, init=False)


@dataclass(frozen=True)
class Blob:
    x: float  # image column, px (OpenCV: centre of top-left pixel is 0, 0)
    y: float  # image row, px
    size: int = 0


@dataclass(frozen=True)
class CameraFrame:
    seq: int
    t_us: int
    camera: int
    blobs: tuple[Blob, ...]
    t_s: float = float("nan")
    type: int = field(default=TYPE_CAMERA, init=False)

    def xy(self) -> np.ndarray:
        """Blob centres as an ``(n, 2)`` array of pixels."""
        return np.array([[b.x, b.y] for b in self.blobs], dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class StatusFrame:
    seq: int
    t_us: int
    flags: int
    dropped: int
    t_s: float = float("nan")
    type: int = field(default=TYPE_STATUS, init=False)

    @property
    def imu_overrun(self) -> bool:
        return bool(self.flags & 1)

    @property
    def camera_bus_error(self) -> bool:
        return bool(self.flags & 2)

    @property
    def tx_overflow(self) -> bool:
        return bool(self.flags & 4)


@dataclass(frozen=True)
class HelloFrame:
    seq: int
    t_us: int
    protocol: int
    n_cameras: int
    imu_rate_hz: int
    camera_rate_hz: int
    firmware: int
    t_s: float = float("nan")
    type: int = field(default=TYPE_HELLO, init=False)


Frame = ImuFrame | CameraFrame | StatusFrame | HelloFrame
