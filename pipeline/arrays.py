"""A replay's inputs and outputs as arrays (the column form of the replay's fast path).

:class:`InputArrays` holds every filter input of a recording in wire order (what
:func:`pipeline.inputs.to_inputs` gives as objects); :class:`EstimateColumns` holds the
per-sample estimates' columns that :func:`pipeline.replay.estimates_to_csv` writes (what a list of
:class:`fusion.types.Estimate` gives as objects). The object forms stay the reference: each class
converts both ways, and the array form of a recording must equal the object form value for value
(the same IEEE doubles, not only close ones).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fusion.types import CameraObservation, Estimate, ImuSample, TrackStatus

KIND_IMU = 0
KIND_CAMERA = 1

#: status code -> :class:`fusion.types.TrackStatus` (the code is the index)
STATUS_BY_CODE: tuple[TrackStatus, ...] = tuple(TrackStatus)
STATUS_CODE = {s: i for i, s in enumerate(STATUS_BY_CODE)}


@dataclass(frozen=True)
class InputArrays:
    """Every filter input of a recording in wire order.

    ``kind[i]`` is :data:`KIND_IMU` or :data:`KIND_CAMERA`; ``t_s[i]`` the input's time (an
    :class:`ImuSample`'s ``t_s``, a :class:`CameraObservation`'s exposure time); ``index[i]`` its row
    in the IMU arrays or in the frame arrays. IMU sample ``j``: ``omega_B_rad_s[j]``, ``a_B_m_s2[j]``
    (calibrated, :func:`rig.imu.counts_to_physical`). Camera frame ``j``: ``camera[j]`` and the blobs
    ``uv_px[blob_start[j]:blob_start[j + 1]]`` (pixels, OpenCV convention)."""

    kind: np.ndarray  # (n,) int8
    t_s: np.ndarray  # (n,) float64
    index: np.ndarray  # (n,) int64
    omega_B_rad_s: np.ndarray  # (n_imu, 3) float64
    a_B_m_s2: np.ndarray  # (n_imu, 3) float64
    camera: np.ndarray  # (n_frames,) int64
    blob_start: np.ndarray  # (n_frames + 1,) int64
    uv_px: np.ndarray  # (n_blobs, 2) float64

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def from_inputs(cls, inputs: Sequence[ImuSample | CameraObservation]) -> "InputArrays":
        """The array form of ``inputs`` (the reference conversion; slow: one object at a time)."""
        n = len(inputs)
        kind = np.empty(n, np.int8)
        t = np.empty(n)
        index = np.empty(n, np.int64)
        w, a, cam, starts, uv = [], [], [], [0], []
        for i, inp in enumerate(inputs):
            t[i] = inp.t_s
            if isinstance(inp, ImuSample):
                kind[i] = KIND_IMU
                index[i] = len(w)
                w.append(np.asarray(inp.omega_B_rad_s, dtype=float))
                a.append(np.asarray(inp.a_B_m_s2, dtype=float))
            elif isinstance(inp, CameraObservation):
                kind[i] = KIND_CAMERA
                index[i] = len(cam)
                cam.append(int(inp.camera))
                b = np.asarray(inp.uv_px, dtype=float).reshape(-1, 2)
                uv.append(b)
                starts.append(starts[-1] + len(b))
            else:
                raise TypeError(f"not a tracker input: {type(inp).__name__}")
        return cls(kind, t, index,
                   np.array(w, dtype=float).reshape(-1, 3), np.array(a, dtype=float).reshape(-1, 3),
                   np.array(cam, dtype=np.int64), np.array(starts, dtype=np.int64),
                   np.concatenate(uv) if uv else np.empty((0, 2)))

    def to_inputs(self) -> list[ImuSample | CameraObservation]:
        """The object form (what the tracker's :meth:`fusion.tracker.Tracker.step` takes)."""
        out: list[ImuSample | CameraObservation] = []
        w, a, uv, bs, cam = self.omega_B_rad_s, self.a_B_m_s2, self.uv_px, self.blob_start, self.camera
        for k, t, j in zip(self.kind.tolist(), self.t_s.tolist(), self.index.tolist()):
            if k == KIND_IMU:
                out.append(ImuSample(t, w[j].copy(), a[j].copy()))
            else:
                out.append(CameraObservation(t, int(cam[j]), uv[bs[j]:bs[j + 1]].copy()))
        return out


@dataclass(frozen=True)
class EstimateColumns:
    """The per-sample estimates' columns (one row per estimate): ``t_s``, ``p_C`` (k, 3),
    ``q_BC`` (k, 4, wxyz), ``v_C``, ``a_b_B_m_s2``, ``w_b_B_rad_s`` (k, 3), ``var_pose`` (k, 6: the
    diagonal of ``P_pose``, position then attitude), ``status`` (k,) codes (:data:`STATUS_BY_CODE`),
    ``nis`` (k,), and the online time offsets ``time_offset_s`` / ``time_offset_std_s`` (k, n_td;
    n_td = 0 when not estimated)."""

    t_s: np.ndarray
    p_C: np.ndarray
    q_BC: np.ndarray
    v_C: np.ndarray
    a_b_B_m_s2: np.ndarray
    w_b_B_rad_s: np.ndarray
    var_pose: np.ndarray
    status: np.ndarray  # (k,) int8
    nis: np.ndarray
    time_offset_s: np.ndarray  # (k, n_td)
    time_offset_std_s: np.ndarray  # (k, n_td)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def n_time_offsets(self) -> int:
        return self.time_offset_s.shape[1]

    @classmethod
    def from_estimates(cls, estimates: Sequence[Estimate]) -> "EstimateColumns":
        """The columns of ``estimates`` (the reference conversion)."""
        k = len(estimates)
        n_td = len(estimates[0].time_offset_s) if k else 0
        var = np.array([e.P_pose for e in estimates], dtype=float).reshape(k, 36)[:, ::7]
        return cls(np.array([e.t_s for e in estimates], dtype=float),
                   np.array([e.p_C for e in estimates], dtype=float).reshape(k, 3),
                   np.array([e.q_BC for e in estimates], dtype=float).reshape(k, 4),
                   np.array([e.v_C for e in estimates], dtype=float).reshape(k, 3),
                   np.array([e.a_b_B_m_s2 for e in estimates], dtype=float).reshape(k, 3),
                   np.array([e.w_b_B_rad_s for e in estimates], dtype=float).reshape(k, 3),
                   np.ascontiguousarray(var),
                   np.array([STATUS_CODE[e.status] for e in estimates], dtype=np.int8),
                   np.array([e.nis for e in estimates], dtype=float),
                   np.array([e.time_offset_s for e in estimates], dtype=float).reshape(k, n_td),
                   np.array([e.time_offset_std_s for e in estimates], dtype=float).reshape(k, n_td))
