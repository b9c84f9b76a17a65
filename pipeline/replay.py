"""Replay a recording through a tracker: bytes -> frames -> inputs -> estimates (no threads).

Used by ``oitrack replay``, the benchmarks and the console's replay. The
recording is decoded with the same decoder as a live port
(:func:`sensor.decoder.decode_bytes`), converted through the rig in one
place (:func:`pipeline.inputs.to_inputs`) and fed in wire order to
:class:`fusion.tracker.Tracker`.
"""
from __future__ import annotations

import gc
import io
import itertools
import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

from fusion.estimate_rows import EstimateRows
from fusion.params import FilterParams
from fusion.relative import relative_state
from fusion.tracker import Tracker, TrackerConfig
from fusion.types import Estimate
from pipeline.arrays import EstimateColumns, InputArrays
from pipeline.inputs import to_inputs
from sensor.decoder import decode_bytes

CSV_COLUMNS = (
    "t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz",
    "vx_m_s", "vy_m_s", "vz_m_s",
    "bax_m_s2", "bay_m_s2", "baz_m_s2", "bwx_rad_s", "bwy_rad_s", "bwz_rad_s",
    "std_px_m", "std_py_m", "std_pz_m", "std_thx_rad", "std_thy_rad", "std_thz_rad",
    "status", "nis",
)

# ``oitrack replay --body NAME [--relative-to REF]``: the same leading columns (the body's origin in the
# reference body's frame, or in C, and q from the body to that frame), then its uncertainty, status,
# quality and tip
BODY_CSV_COLUMNS = (
    "t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz",
    "std_px_m", "std_py_m", "std_pz_m", "std_thx_rad", "std_thy_rad", "std_thz_rad",
    "status", "rms_px", "rms_mm", "nis", "tipx_m", "tipy_m", "tipz_m", "tip_r95_mm",
)


@dataclass
class ReplayResult:
    """A replay's output: ``rows`` (:class:`fusion.estimate_rows.EstimateRows`, what
    :meth:`fusion.tracker.Tracker.run_arrays` wrote), its :attr:`columns` and its :attr:`estimates`
    (objects, built on first use: equal to one :meth:`fusion.tracker.Tracker.step` per input)."""

    rows: EstimateRows
    decoder_stats: dict
    health: dict
    n_inputs: int
    _estimates: list[Estimate] | None = field(default=None, repr=False, compare=False)
    _columns: EstimateColumns | None = field(default=None, repr=False, compare=False)

    @property
    def estimates(self) -> list[Estimate]:
        if self._estimates is None:
            self._estimates = self.rows.estimates()
        return self._estimates

    @property
    def columns(self) -> EstimateColumns:
        """The estimates' columns (:class:`pipeline.arrays.EstimateColumns`), from the rows."""
        if self._columns is None:
            self._columns = EstimateColumns(**self.rows.columns())
        return self._columns


def run_tracker(inputs: Iterable, tracker: Tracker,
                progress: Callable[[int], None] | None = None) -> Iterator[Estimate]:
    """Feed ``inputs`` (ImuSample / CameraObservation) in order; yield every estimate."""
    step = tracker.step
    for k, inp in enumerate(inputs):
        est = step(inp)
        if est is not None:
            yield est
        if progress is not None and (k & 1023) == 0:
            progress(k)


def replay_bytes(data: bytes, rig, filter_name: str = "riekf", params: FilterParams | None = None,
                 config: TrackerConfig | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 reports: list | None = None) -> ReplayResult:
    """Decode ``data`` and run the tracker over it; every estimate in memory. ``reports``, when
    given, receives every camera correction's :class:`fusion.types.CorrectionReport` (NIS, dof).

    The cyclic garbage collector is paused meanwhile: the replay allocates some 10^5 small,
    acyclic objects (frames, inputs, estimates) and the collector's generation scans over them
    cost a third of the run; reference counting frees everything as usual."""
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        frames, stats = decode_bytes(data)
        # (the reference conversion, object by object, until the decoder gives the arrays)
        arrays = InputArrays.from_inputs(to_inputs(frames, rig))
        tracker = Tracker(rig, filter_name, params, config,
                          report_sink=reports.append if reports is not None else None)
        n = len(arrays)
        prog = (lambda k: progress(k, n)) if progress is not None else None
        rows = tracker.run_arrays(arrays, prog)
    finally:
        if gc_was_on:
            gc.enable()
    if progress is not None:
        progress(n, n)
    return ReplayResult(rows, stats.to_dict(), tracker.health(), n)


def body_rows(estimates: Iterable[Estimate], body: str, relative_to: str | None = None, tip_X_m=None):
    """``(t_s, p, q, P_pose, status, BodyState, Tip | None)`` of ``body`` in C, or in the frame of the
    body ``relative_to`` (:func:`fusion.relative.relative_state`: tracking only while both are), at every
    estimate where it has a pose (tracking or coasting; rows without one are left out).
    ``tip_X_m``: the body's tip, for a frame other than the rig's reference (the estimate has it in C
    and in the reference's frame)."""
    for e in estimates:
        b = e.body_state(body)
        if relative_to is None:
            p, q, P, status, tip = b.p_C, b.q_XC, b.P_pose, b.status, b.tip_C
        else:
            r = e.relative_state(body) if relative_to == e.reference else None
            if r is None:
                r = relative_state(b, e.body_state(relative_to), tip_X_m)
            p, q, P, status, tip = r.p_R, r.q_XR, r.P_pose, r.status, r.tip_R
        if np.isfinite(p).all() and np.isfinite(q).all():
            yield e.t_s, p, q, P, status, b, tip


def body_rows_to_csv(estimates: Iterable[Estimate], out: io.TextIOBase, body: str, relative_to: str | None = None,
                     tip_X_m=None) -> int:
    """Write :func:`body_rows` as CSV (:data:`BODY_CSV_COLUMNS`); returns the number of rows."""
    out.write(",".join(BODY_CSV_COLUMNS) + "\n")
    n = 0
    nan3 = (math.nan,) * 3
    for t, p, q, P, status, b, tip in body_rows(estimates, body, relative_to, tip_X_m):
        sd = np.sqrt(np.clip(np.diag(P), 0.0, None))
        vals = [t, *p, *q, *sd]
        tail = [b.rms_px, b.rms_mm, b.nis, *(tip.p_F if tip is not None else nan3),
                tip.r95_mm if tip is not None else math.nan]
        out.write(",".join("%.10g" % v for v in vals) + f",{status.value}," + ",".join("%.6g" % v for v in tail)
                  + "\n")
        n += 1
    return n


def time_offset_columns(n: int) -> tuple[str, ...]:
    """The trailing columns of the online time offset (``--estimate-time-offset``): the estimate (the
    rig's offset plus the filter's residual, s) and its standard deviation, one shared or one pair
    per camera; none when not estimated (the CSV is then the one without the option, byte for byte)."""
    if n == 0:
        return ()
    if n == 1:
        return ("time_offset_s", "std_time_offset_s")
    return tuple(c for i in range(n) for c in (f"time_offset_c{i}_s", f"std_time_offset_c{i}_s"))


_ROW_FMT = ",".join(["%.10g"] * 23) + ",%s,%.6g\n"
_CSV_CHUNK = 4096  # rows formatted per string operation


def estimates_to_csv(estimates: Iterable[Estimate], out: io.TextIOBase) -> int:
    """Write estimates as CSV (:data:`CSV_COLUMNS`, then :func:`time_offset_columns` when the
    estimates carry a time offset); returns the number of rows.

    In bulk: the numbers of a chunk of rows are gathered into one array (standard deviations by
    one vectorised square root) and formatted by one ``%`` operation per chunk with the per-value
    formats (``%.10g``, the NIS ``%.6g``, the time offsets ``%.6g``) -- the same bytes as one row at
    a time, about four times faster (a replay writes 60 000 rows)."""
    it = iter(estimates)
    first = next(it, None)
    n_td = len(first.time_offset_s) if first is not None else 0
    out.write(",".join(CSV_COLUMNS + time_offset_columns(n_td)) + "\n")
    if first is None:
        return 0
    fmt = _ROW_FMT if not n_td else _ROW_FMT[:-1] + ",%.6g,%.6g" * n_td + "\n"
    n = 0
    chunk: list[Estimate] = []
    for e in itertools.chain((first,), it):
        chunk.append(e)
        if len(chunk) == _CSV_CHUNK:
            n += _write_rows(chunk, out, fmt, n_td)
            chunk = []
    if chunk:
        n += _write_rows(chunk, out, fmt, n_td)
    return n


def _write_rows(chunk: list[Estimate], out: io.TextIOBase, fmt: str = _ROW_FMT, n_td: int = 0) -> int:
    k = len(chunk)
    num = np.empty((k, 23))
    num[:, 0] = [e.t_s for e in chunk]
    num[:, 1:4] = [e.p_C for e in chunk]
    num[:, 4:8] = [e.q_BC for e in chunk]
    num[:, 8:11] = [e.v_C for e in chunk]
    num[:, 11:14] = [e.a_b_B_m_s2 for e in chunk]
    num[:, 14:17] = [e.w_b_B_rad_s for e in chunk]
    var = np.array([e.P_pose for e in chunk], dtype=float).reshape(k, 36)[:, ::7]  # the diagonals
    num[:, 17:23] = np.sqrt(np.clip(var, 0.0, None))
    vals: list = []
    for e, r in zip(chunk, num.tolist()):
        r.append(e.status.value)
        r.append(e.nis)
        if n_td:
            for v, sd in zip(e.time_offset_s, e.time_offset_std_s):
                r.append(v)
                r.append(sd)
        vals.extend(r)
    out.write((fmt * k) % tuple(vals))
    return k
