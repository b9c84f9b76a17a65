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
import math
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from fusion.params import FilterParams
from fusion.tracker import Tracker, TrackerConfig
from fusion.types import Estimate
from pipeline.inputs import to_inputs
from sensor.decoder import decode_bytes

CSV_COLUMNS = (
    "t_s", "px_m", "py_m", "pz_m", "qw", "qx", "qy", "qz",
    "vx_m_s", "vy_m_s", "vz_m_s",
    "bax_m_s2", "bay_m_s2", "baz_m_s2", "bwx_rad_s", "bwy_rad_s", "bwz_rad_s",
    "std_px_m", "std_py_m", "std_pz_m", "std_thx_rad", "std_thy_rad", "std_thz_rad",
    "status", "nis",
)


@dataclass
class ReplayResult:
    estimates: list[Estimate]
    decoder_stats: dict
    health: dict
    n_inputs: int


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
        inputs = to_inputs(frames, rig)
        tracker = Tracker(rig, filter_name, params, config,
                          report_sink=reports.append if reports is not None else None)
        n = len(inputs)
        prog = (lambda k: progress(k, n)) if progress is not None else None
        ests = list(run_tracker(inputs, tracker, prog))
    finally:
        if gc_was_on:
            gc.enable()
    if progress is not None:
        progress(n, n)
    return ReplayResult(ests, stats.to_dict(), tracker.health(), n)



def _fmt(x: float) -> str:
    return "nan" if not math.isfinite(x) else repr(round(float(x), 12))


def estimates_to_csv(estimates: Iterable[Estimate], out: io.TextIOBase) -> int:
    """Write estimates as CSV (:data:`CSV_COLUMNS`); returns the number of rows."""
    out.write(",".join(CSV_COLUMNS) + "\n")
    n = 0
    for e in estimates:
        sd = np.sqrt(np.clip(np.diag(e.P_pose), 0.0, None))
        vals = [e.t_s, *e.p_C, *e.q_BC, *e.v_C, *e.a_b_B_m_s2, *e.w_b_B_rad_s, *sd]
        out.write(",".join("%.10g" % v for v in vals) + f",{e.status.value},{'%.6g' % e.nis}\n")
        n += 1
    return n
