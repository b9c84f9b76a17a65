"""Replay a recording through a tracker: bytes -> frames -> inputs -> estimates (no threads).

Used by ``oitrack replay``, the benchmarks and the console's replay. The
recording is decoded in bulk and converted through the rig in one place
(:func:`pipeline.inputs.input_arrays`: the same frames, stats and inputs as the
live port's streaming decoder and :func:`pipeline.inputs.to_inputs`, tested bit
for bit) and fed in wire order to :meth:`fusion.tracker.Tracker.run_arrays` (the
same estimates as one :meth:`fusion.tracker.Tracker.step` per input, tested field
for field). The CSV is written from the rows' columns (:func:`columns_to_csv`) or
from estimates (:func:`estimates_to_csv`): the same bytes.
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
from pipeline.arrays import STATUS_BY_CODE, STATUS_CODE, EstimateColumns
from pipeline.inputs import input_arrays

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
        arrays, stats = input_arrays(data, rig)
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
    """Write :func:`body_rows` as CSV (:data:`BODY_CSV_COLUMNS`); returns the number of rows.
    ``%.10g`` for the pose and its standard deviations, ``%.6g`` for the quality and the tip, by the
    compiled formatter of :func:`columns_to_csv`, :data:`_CSV_CHUNK` rows at a time."""
    out.write(",".join(BODY_CSV_COLUMNS) + "\n")
    n = 0
    nan3 = (math.nan,) * 3
    rows: list[list[float]] = []
    codes: list[int] = []
    for t, p, q, P, status, b, tip in body_rows(estimates, body, relative_to, tip_X_m):
        sd = np.sqrt(np.clip(np.diag(P), 0.0, None))
        rows.append([t, *p, *q, *sd, b.rms_px, b.rms_mm, b.nis, *(tip.p_F if tip is not None else nan3),
                     tip.r95_mm if tip is not None else math.nan])
        codes.append(STATUS_CODE[status])
        if len(rows) == _CSV_CHUNK:
            n += _write_body_rows(rows, codes, out)
            rows, codes = [], []
    if rows:
        n += _write_body_rows(rows, codes, out)
    return n


def _write_body_rows(rows: list[list[float]], codes: list[int], out: io.TextIOBase) -> int:
    from fusion import _jit

    _jit.load("csv")
    from pipeline._csv_kernels import format_table

    out.write(format_table(np.array(rows, dtype=float), [10] * 14 + [6] * 7, 14, codes,
                           tuple(s.value for s in STATUS_BY_CODE)))
    return len(rows)


def time_offset_columns(n: int) -> tuple[str, ...]:
    """The trailing columns of the online time offset (``--estimate-time-offset``): the estimate (the
    rig's offset plus the filter's residual, s) and its standard deviation, one shared or one pair
    per camera; none when not estimated (the CSV is then the one without the option, byte for byte)."""
    if n == 0:
        return ()
    if n == 1:
        return ("time_offset_s", "std_time_offset_s")
    return tuple(c for i in range(n) for c in (f"time_offset_c{i}_s", f"std_time_offset_c{i}_s"))


_CSV_CHUNK = 4096  # rows formatted per call of the compiled formatter (about 1 MB of text)


def columns_to_csv(cols: EstimateColumns, out: io.TextIOBase) -> int:
    """Write the estimates' columns as CSV (:data:`CSV_COLUMNS`, then :func:`time_offset_columns`
    when the columns carry time offsets); returns the number of rows.

    The numbers are C's ``%.10g`` (the NIS and time offsets ``%.6g``), formatted by compiled code
    (:mod:`pipeline._csv_kernels`: exactly rounded, the bytes of Python's ``%``) one chunk of rows
    at a time; the standard deviations are ``sqrt(max(var, 0))`` of the pose variances."""
    out.write(",".join(CSV_COLUMNS + time_offset_columns(cols.n_time_offsets)) + "\n")
    _write_columns(cols, out)
    return len(cols)


def estimates_to_csv(estimates: Iterable[Estimate], out: io.TextIOBase) -> int:
    """Write estimates as CSV (:data:`CSV_COLUMNS`, then :func:`time_offset_columns` when the
    estimates carry a time offset); returns the number of rows. The bytes of :func:`columns_to_csv`
    of :meth:`EstimateColumns.from_estimates`, gathered a chunk of estimates at a time."""
    it = iter(estimates)
    first = next(it, None)
    n_td = len(first.time_offset_s) if first is not None else 0
    out.write(",".join(CSV_COLUMNS + time_offset_columns(n_td)) + "\n")
    if first is None:
        return 0
    n = 0
    chunk: list[Estimate] = []
    for e in itertools.chain((first,), it):
        chunk.append(e)
        if len(chunk) == _CSV_CHUNK:
            n += _write_columns(EstimateColumns.from_estimates(chunk), out)
            chunk = []
    if chunk:
        n += _write_columns(EstimateColumns.from_estimates(chunk), out)
    return n


def _write_columns(cols: EstimateColumns, out: io.TextIOBase) -> int:
    """The rows of ``cols`` (no header), :data:`_CSV_CHUNK` at a time."""
    from fusion import _jit

    _jit.load("csv")
    from pipeline._csv_kernels import format_table

    k, n_td = len(cols), cols.n_time_offsets
    prec = [10] * 23 + [6] * (1 + 2 * n_td)
    texts = tuple(s.value for s in STATUS_BY_CODE)
    for a in range(0, k, _CSV_CHUNK):
        b = min(k, a + _CSV_CHUNK)
        num = np.empty((b - a, 24 + 2 * n_td))
        num[:, 0] = cols.t_s[a:b]
        num[:, 1:4] = cols.p_C[a:b]
        num[:, 4:8] = cols.q_BC[a:b]
        num[:, 8:11] = cols.v_C[a:b]
        num[:, 11:14] = cols.a_b_B_m_s2[a:b]
        num[:, 14:17] = cols.w_b_B_rad_s[a:b]
        num[:, 17:23] = np.sqrt(np.clip(cols.var_pose[a:b], 0.0, None))
        num[:, 23] = cols.nis[a:b]
        num[:, 24::2] = cols.time_offset_s[a:b]
        num[:, 25::2] = cols.time_offset_std_s[a:b]
        out.write(format_table(num, prec, 23, cols.status[a:b], texts))
    return k
