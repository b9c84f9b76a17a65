"""Options of the simulated Sensor Unit (all defaults realistic; switches for first-principles tests)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from sensor.frames import BLOB_SCALE, MAX_BLOBS

DEFAULT_START_T_US = 1_000_000
NEAR_WRAP_START_T_US = (1 << 32) - 3_000_000  # first stamp 3 s before the u32 wrap
ACCEL_BIAS0_SCALE_M_S2 = 0.03  # |b_a| of a drawn initial in-run bias (about)
GYRO_BIAS0_SCALE_RAD_S = 0.004  # |b_w|
IMU_SAMPLINGS = ("point", "average")
PIXEL_NOISE_DISTS = ("gauss", "laplace", "student3", "uniform")
IMU_AVERAGE_SUBSAMPLES = 8  # "average": the mean of this many sub-interval midpoints


@dataclass(frozen=True)
class Occlusion:
    """Hide ``markers`` (indices; ``None`` = all) of ``body`` (a tool's name; ``None`` = the
    Sensor Unit) from ``cameras`` (``None`` = all) while ``t_start_s <= t < t_end_s``, in
    seconds since the start of the simulation."""

    t_start_s: float
    t_end_s: float
    markers: tuple[int, ...] | None = None
    cameras: tuple[int, ...] | None = None
    body: str | None = None

    def __post_init__(self):
        if not (math.isfinite(self.t_start_s) and math.isfinite(self.t_end_s)) or self.t_end_s <= self.t_start_s:
            raise ValueError(f"occlusion window needs t_start < t_end, got {self.t_start_s}..{self.t_end_s}")
        for name in ("markers", "cameras"):
            v = getattr(self, name)
            if v is not None:
                v = tuple(int(i) for i in v)
                if any(i < 0 for i in v):
                    raise ValueError(f"occlusion {name} must be non-negative indices, got {v}")
                object.__setattr__(self, name, v)


def parse_occlusion(text: str) -> Occlusion:
    """``T0:T1:MARKERS[:CAMERAS[:BODY]]`` with ``MARKERS``/``CAMERAS`` like ``0,2`` or ``all`` and
    ``BODY`` a tool's name (default: the Sensor Unit), e.g. ``2:3.5:all``, ``4:5:1,3:0`` or
    ``6:7:all:all:Reference``."""
    parts = text.split(":")
    if len(parts) not in (3, 4, 5):
        raise ValueError(f"occlusion {text!r} must be T0:T1:MARKERS[:CAMERAS[:BODY]] (e.g. 2:3.5:0,1, 4:5:all:1 "
                         "or 6:7:all:all:Reference)")

    def idx(s: str, what: str):
        s = s.strip()
        if s in ("all", "*", ""):
            return None
        try:
            return tuple(int(x) for x in s.split(","))
        except ValueError:
            raise ValueError(f"occlusion {text!r}: {what} must be 'all' or indices like 0,2") from None

    try:
        t0, t1 = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"occlusion {text!r}: T0 and T1 must be numbers (seconds since the start)") from None
    body = parts[4].strip() if len(parts) == 5 and parts[4].strip() else None
    return Occlusion(t0, t1, idx(parts[2], "MARKERS"), idx(parts[3], "CAMERAS") if len(parts) >= 4 else None, body)


@dataclass(frozen=True)
class SimOptions:
    """What the virtual Sensor Unit does besides the ideal measurement.

    IMU: ``imu_noise`` (white noise, std = density * sqrt(rate)); ``bias`` (in-run biases at
    all); ``accel_bias0_m_s2`` / ``gyro_bias0_rad_s`` (initial in-run bias; ``None`` draws one
    from the seed at the scale above); ``bias_walk`` (random walk with the rig's densities).
    Counts are always rounded on the wire (int16); :class:`sim.truth.Truth` keeps the
    unrounded counts for tests that need the IMU without quantisation.

    Cameras: ``cam_rate_hz`` (``None``: the rig's); ``pixel_noise_px`` (Gaussian std);
    ``pixel_quantum_px`` (1.0 = whole pixels like the Wiimote sensor, 1/16 = the wire
    resolution); ``occlusions``; ``spurious_prob`` (per camera frame, one extra blob:
    uniformly placed or a reflection near a real marker); ``max_blobs`` (a sensor that
    reports at most n blobs keeps the n largest; each camera's ``max_blobs`` in the rig caps
    it too, :mod:`sim.camera_model`); ``cam_time_offset_s`` (exposure-to-stamp latency, the rig
    field's convention ``shared/rigs/README.md``: a frame stamped ``t`` shows the scene at
    ``t - offset``; one number for every camera or one per camera; the cameras are still stamped
    together, so different offsets mean exposures at different instants).

    Variations that another simulator honouring the same contracts may plausibly make (for the
    accuracy benchmark's ``--variations``): ``imu_sampling`` (``"point"``: the value at the
    sample instant; ``"average"``: the mean over the sample interval ending at the stamp, as an
    integrating IMU reports); ``bias_walk_scale`` (bias random walk times this, against the rig's
    densities); ``pixel_noise_dist`` (``"gauss"``, ``"laplace"``, ``"student3"``, ``"uniform"``,
    all with the std ``pixel_noise_px``); ``cam_before_imu`` (at one instant the camera frames go
    out before the IMU frame); ``cam_phase_s`` (exposures, and their stamps, shifted off the IMU
    sample grid); ``cam_drop_prob`` (camera frames only lost in transmission).

    Link: ``drop_prob`` (IMU and camera frames lost in transmission; the seq counter still
    advances so the receiver sees the gap; the firmware does not know, status ``dropped``
    stays 0); ``start_t_us`` (first stamp; :data:`NEAR_WRAP_START_T_US` tests the wrap);
    ``status_period_s``, ``hello_period_s``; ``block_s`` (generation granularity: a
    scenario switch takes effect at the next block).
    """

    imu_noise: bool = True
    bias: bool = True
    bias_walk: bool = True
    accel_bias0_m_s2: tuple[float, float, float] | None = None
    gyro_bias0_rad_s: tuple[float, float, float] | None = None
    cam_rate_hz: float | None = None
    pixel_noise_px: float = 0.3
    pixel_quantum_px: float = 1.0
    occlusions: tuple[Occlusion, ...] = ()
    spurious_prob: float = 0.0
    max_blobs: int = MAX_BLOBS
    cam_time_offset_s: float | tuple[float, ...] = 0.0
    blob_size_k_m: float = 5.5  # blob size = k / depth (m), clipped to 0..15 (Wiimote: about 6 at 0.93 m)
    drop_prob: float = 0.0
    imu_sampling: str = "point"
    bias_walk_scale: float = 1.0
    pixel_noise_dist: str = "gauss"
    cam_before_imu: bool = False
    cam_phase_s: float = 0.0
    cam_drop_prob: float = 0.0
    start_t_us: int = DEFAULT_START_T_US
    status_period_s: float = 1.0
    hello_period_s: float = 5.0
    block_s: float = 0.25

    def __post_init__(self):
        def fin(name, lo=None, hi=None, lo_open=False):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
            if lo is not None and (v < lo or (lo_open and v == lo)):
                raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {v}")
            if hi is not None and v > hi:
                raise ValueError(f"{name} must be <= {hi}, got {v}")

        fin("pixel_noise_px", 0.0)
        fin("pixel_quantum_px", 1.0 / BLOB_SCALE)
        fin("spurious_prob", 0.0, 1.0)
        fin("drop_prob", 0.0, 1.0)
        fin("cam_drop_prob", 0.0, 1.0)
        fin("bias_walk_scale", 0.0)
        fin("cam_phase_s", 0.0, 0.1)
        if self.imu_sampling not in IMU_SAMPLINGS:
            raise ValueError(f"imu_sampling must be one of {', '.join(IMU_SAMPLINGS)}, got {self.imu_sampling!r}")
        if self.pixel_noise_dist not in PIXEL_NOISE_DISTS:
            raise ValueError(f"pixel_noise_dist must be one of {', '.join(PIXEL_NOISE_DISTS)}, "
                             f"got {self.pixel_noise_dist!r}")
        td = self.cam_time_offset_s
        if isinstance(td, (list, tuple)):
            if not td:
                raise ValueError("cam_time_offset_s: give one offset, or one per camera")
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                       and -1.0 <= x <= 1.0 for x in td):
                raise ValueError(f"cam_time_offset_s must be finite numbers in [-1, 1] s, got {td!r}")
            object.__setattr__(self, "cam_time_offset_s", tuple(float(x) for x in td))
        else:
            fin("cam_time_offset_s", -1.0, 1.0)
        fin("blob_size_k_m", 0.0)
        fin("status_period_s", 0.0, lo_open=True)
        fin("hello_period_s", 0.0, lo_open=True)
        fin("block_s", 0.0, 10.0, lo_open=True)
        if self.cam_rate_hz is not None:
            fin("cam_rate_hz", 0.0, 1000.0, lo_open=True)
        if not isinstance(self.max_blobs, int) or not 1 <= self.max_blobs <= MAX_BLOBS:
            raise ValueError(f"max_blobs must be 1..{MAX_BLOBS}, got {self.max_blobs!r}")
        if not isinstance(self.start_t_us, int) or not 0 <= self.start_t_us < (1 << 32):
            raise ValueError(f"start_t_us must be a u32 counter value, got {self.start_t_us!r}")
        for name in ("accel_bias0_m_s2", "gyro_bias0_rad_s"):
            v = getattr(self, name)
            if v is not None:
                v = tuple(float(x) for x in v)
                if len(v) != 3 or not all(math.isfinite(x) for x in v):
                    raise ValueError(f"{name} must be three finite numbers, got {v!r}")
                object.__setattr__(self, name, v)
        occ = tuple(self.occlusions)
        if not all(isinstance(o, Occlusion) for o in occ):
            raise ValueError("occlusions must be Occlusion windows")
        object.__setattr__(self, "occlusions", occ)

    def camera_offsets_s(self, n_cameras: int) -> tuple[float, ...]:
        """The time offset of each of ``n_cameras`` cameras (ValueError if a per-camera list has
        another length)."""
        td = self.cam_time_offset_s
        if isinstance(td, tuple):
            if len(td) != n_cameras:
                raise ValueError(f"cam_time_offset_s has {len(td)} offsets for {n_cameras} cameras")
            return td
        return (float(td),) * n_cameras

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly (for the recording sidecar)."""
        d = asdict(self)
        d["occlusions"] = [{k: v for k, v in asdict(o).items() if k != "body" or v is not None}
                           for o in self.occlusions]  # the Sensor Unit's windows as before (no "body")
        return d

    @staticmethod
    def ideal(**changes: Any) -> "SimOptions":
        """No IMU noise, no biases, no pixel noise, 1/16-px blobs: the first-principles setting."""
        base = dict(imu_noise=False, bias=False, pixel_noise_px=0.0, pixel_quantum_px=1.0 / BLOB_SCALE)
        base.update(changes)
        return SimOptions(**base)


def occlusion_list(items: Sequence[str]) -> tuple[Occlusion, ...]:
    return tuple(parse_occlusion(s) for s in items)


__all__ = ["IMU_SAMPLINGS", "PIXEL_NOISE_DISTS", "IMU_AVERAGE_SUBSAMPLES", "SimOptions", "Occlusion", "parse_occlusion", "occlusion_list", "DEFAULT_START_T_US",
           "NEAR_WRAP_START_T_US", "ACCEL_BIAS0_SCALE_M_S2", "GYRO_BIAS0_SCALE_RAD_S"]
