"""Ground truth beside the simulated bytes.

At every IMU sample (device time ``t_s``, unwrapped, same clock as the frames):
position ``p_C`` of the body origin, ``q_BC`` (``wxyz``), velocity ``v_C`` and
the in-run biases ``b_a``, ``b_w`` (body axes, on top of the rig calibration:
``a_m = f_B + b_a + noise``, ``w_m = omega_B + b_w + noise``). The CSV has
exactly the columns of ``shared/samples/freehand-20s.truth.csv``
(:data:`TRUTH_COLUMNS`); the in-memory :class:`Truth` carries more (exact
acceleration, angular rate, specific force, the unrounded IMU counts, the
noise-free marker projections of every camera frame).

Several bodies (the ``navigation`` scenario): the truth of every tool is in
:attr:`Truth.bodies` (:class:`BodyTruth`, name -> poses at the same IMU instants,
``nan`` while the tool is not in the scene, and its noise-free blobs per exposure).
The unit's CSV is unchanged; each tool gets its own CSV beside it,
``<stem>.<Name>.csv`` (:func:`body_csv_path`), with :data:`BODY_COLUMNS`: the pose of its
frame ``T`` in ``C`` (``q`` = ``q_TC``), velocity, and the tip in ``C`` when the tool
has one.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

TRUTH_COLUMNS = ("t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz", "vx_m_s", "vy_m_s", "vz_m_s",
                 "bax_m_s2", "bay_m_s2", "baz_m_s2", "bwx_rad_s", "bwy_rad_s", "bwz_rad_s")


BODY_COLUMNS = ("t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz", "vx_m_s", "vy_m_s", "vz_m_s")
TIP_COLUMNS = ("tipx_m", "tipy_m", "tipz_m")


def _z(*shape) -> np.ndarray:
    return np.zeros(shape)


@dataclass
class BodyTruth:
    """Truth of one optical-only tool: its frame ``T`` in ``C`` at every IMU instant of the run
    (rows ``nan`` and ``present`` False while no scenario puts it in the scene), its tip in ``C``
    (if the rig gives one), and per exposure its noise-free blobs and which were sent."""

    name: str
    t_s: np.ndarray = field(default_factory=lambda: _z(0))
    p_C: np.ndarray = field(default_factory=lambda: _z(0, 3))
    q_TC: np.ndarray = field(default_factory=lambda: _z(0, 4))  # wxyz, v_C = R v_T
    v_C: np.ndarray = field(default_factory=lambda: _z(0, 3))
    omega_T: np.ndarray = field(default_factory=lambda: _z(0, 3))  # rad/s in T
    present: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    tip_C: np.ndarray | None = None  # (N, 3)
    cam_uv_px: np.ndarray = field(default_factory=lambda: _z(0, 0, 0, 2))  # (M, n_cam, n_mk, 2)
    cam_visible: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), bool))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def rows(self) -> np.ndarray:
        cols = [self.t_s, self.p_C, self.q_TC, self.v_C]
        if self.tip_C is not None:
            cols.append(self.tip_C)
        return np.column_stack(cols)

    def columns(self) -> tuple[str, ...]:
        return BODY_COLUMNS + (TIP_COLUMNS if self.tip_C is not None else ())

    def interp(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """``(p_C, q_TC)`` at ``t_s`` (as :meth:`Truth.interp`; nan where the tool is absent)."""
        return interp_pose(self.t_s, self.p_C, self.q_TC, t_s)


def body_csv_path(truth_csv: str | Path, name: str) -> Path:
    """``truth.csv`` -> ``truth.<name>.csv`` (the tool's truth beside the unit's)."""
    p = Path(truth_csv)
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
    return p.with_name(f"{p.stem}.{safe}{p.suffix or '.csv'}")


@dataclass
class Truth:
    """Truth arrays; the first block is what the CSV holds (one row per IMU sample)."""

    t_s: np.ndarray = field(default_factory=lambda: _z(0))  # (N,) device time, unwrapped
    p_C: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) m
    q_BC: np.ndarray = field(default_factory=lambda: _z(0, 4))  # (N, 4) wxyz
    v_C: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) m/s
    b_a: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) m/s^2, accelerometer in-run bias
    b_w: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) rad/s, gyro in-run bias
    # -- beyond the CSV
    a_C: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) m/s^2, d2p/dt2
    omega_B: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) rad/s
    f_B: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) specific force R^T (a - g)
    gyro_counts: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3) raw counts before rounding
    accel_counts: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (N, 3)
    imu_sent: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # (N,) False: dropped on purpose
    # -- camera frames (one row per exposure, all cameras)
    cam_t_s: np.ndarray = field(default_factory=lambda: _z(0))  # (M,) stamped device time
    cam_uv_px: np.ndarray = field(default_factory=lambda: _z(0, 0, 0, 2))  # (M, n_cam, n_mk, 2) noise-free, nan behind
    cam_visible: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), bool))  # blob of that marker sent
    cam_sent: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))  # (M, n_cam) frame sent
    # -- held poses of the calibration target (scenario ``calibration_target``)
    target_t_s: np.ndarray = field(default_factory=lambda: _z(0, 2))  # (K, 2) [start, end] of each hold
    target_p_C: np.ndarray = field(default_factory=lambda: _z(0, 3))  # (K, 3) origin of T in C
    target_q_TC: np.ndarray = field(default_factory=lambda: _z(0, 4))  # (K, 4) wxyz, v_C = R v_T
    # -- optical-only tools (several bodies): name -> BodyTruth
    bodies: dict[str, BodyTruth] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)  # scenario, seed, options

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def rows(self) -> np.ndarray:
        """``(N, 17)`` in :data:`TRUTH_COLUMNS` order."""
        return np.column_stack([self.t_s, self.p_C, self.q_BC, self.v_C, self.b_a, self.b_w])

    def to_csv(self, path: str | Path) -> list[Path]:
        """The unit's CSV at ``path`` and one per tool that was in the scene beside it
        (:func:`body_csv_path`); the paths written."""
        write_truth_csv(path, self)
        out = [Path(path)]
        for name, b in self.bodies.items():
            if np.any(b.present):
                out.append(write_body_csv(body_csv_path(path, name), b))
        return out

    def interp(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """``(p_C, q_BC)`` at times ``t_s`` (linear position, normalised-lerp attitude between
        neighbouring samples; exact at sample times)."""
        return interp_pose(self.t_s, self.p_C, self.q_BC, t_s)


def interp_pose(t_grid, p_C, q_BC, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Interpolate a pose track (see :meth:`Truth.interp`); quaternion signs are aligned first."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    i = np.clip(np.searchsorted(t_grid, t, side="right") - 1, 0, len(t_grid) - 2)
    u = ((t - t_grid[i]) / (t_grid[i + 1] - t_grid[i]))[:, None]
    p = (1 - u) * p_C[i] + u * p_C[i + 1]
    q0, q1 = q_BC[i], q_BC[i + 1]
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0, -q1, q1)
    q = (1 - u) * q0 + u * q1
    return p, q / np.linalg.norm(q, axis=1, keepdims=True)


def write_truth_csv(path: str | Path, truth: Truth) -> None:
    """The CSV of the sample's format (header line, ``%.9g`` numbers)."""
    np.savetxt(path, truth.rows(), delimiter=",", fmt="%.9g", header=",".join(TRUTH_COLUMNS), comments="")


def write_body_csv(path: str | Path, body: BodyTruth) -> Path:
    """A tool's truth CSV (:data:`BODY_COLUMNS` [+ :data:`TIP_COLUMNS`]); rows while it is present."""
    rows = body.rows()[np.asarray(body.present, bool)]
    np.savetxt(path, rows, delimiter=",", fmt="%.9g", header=",".join(body.columns()), comments="")
    return Path(path)


def read_body_csv(path: str | Path, name: str = "") -> BodyTruth:
    """Read a tool's truth CSV written by :func:`write_body_csv`."""
    with open(path, encoding="utf-8") as f:
        header = tuple(f.readline().strip().split(","))
    if header not in (BODY_COLUMNS, BODY_COLUMNS + TIP_COLUMNS):
        raise ValueError(f"{path}: a body truth CSV must have the columns {','.join(BODY_COLUMNS)}"
                         f"[,{','.join(TIP_COLUMNS)}]")
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2).reshape(-1, len(header))
    return BodyTruth(name=name or Path(path).stem.rsplit(".", 1)[-1], t_s=a[:, 0], p_C=a[:, 1:4], q_TC=a[:, 4:8],
                     v_C=a[:, 8:11], omega_T=np.full((len(a), 3), np.nan), present=np.ones(len(a), bool),
                     tip_C=a[:, 11:14] if len(header) > 11 else None)


def read_truth_csv(path: str | Path) -> Truth:
    """Read a truth CSV with :data:`TRUTH_COLUMNS` (ours or the independent sample's)."""
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    if tuple(header) != TRUTH_COLUMNS:
        raise ValueError(f"{path}: truth CSV must have the columns {','.join(TRUTH_COLUMNS)}")
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return Truth(t_s=a[:, 0], p_C=a[:, 1:4], q_BC=a[:, 4:8], v_C=a[:, 8:11], b_a=a[:, 11:14], b_w=a[:, 14:17])


__all__ = ["TRUTH_COLUMNS", "BODY_COLUMNS", "TIP_COLUMNS", "Truth", "BodyTruth", "write_truth_csv", "read_truth_csv",
           "write_body_csv", "read_body_csv", "body_csv_path", "interp_pose"]
