"""Batch re-processing: one task per (recording, filter), its CSV and its numbers (no Dask here).

:func:`run_pair` is what a Dask worker runs (``oitrack batch replay``, :mod:`fleet.batch`): it
replays the recording through :func:`pipeline.jobs.replay_recording` (the code path of
``oitrack replay``), writes the CSV with :func:`pipeline.replay.estimates_to_csv` into a string,
and scores the run. Everything it needs travels with the task (recording bytes, sidecar, parsed
truth, rig document), so workers need oitrack installed but no shared file system; the client
writes the files.

Numbers per pair (:func:`score_truth`, :func:`nis_stats`):

- against truth (a truth CSV beside the recording, ``REC.truth.csv`` as ``shared/samples``
  does, read by :func:`sim.truth.read_truth_csv`), after the first ``skip_s`` = 5 s of the
  truth (convergence, as the sample's README), at each filter's own output times (250 Hz for the
  inertial filters, the exposures for the optical tracker): position RMSE
  ``sqrt(mean |p_true - p_hat|^2)`` (mm), attitude RMSE of ``Log(R_true R_hat^T)`` (deg), the
  largest position error, and the mean pose NEES ``e^T P_pose^-1 e`` (6 dof: 6 for a consistent
  filter) -- :mod:`bench.metrics` conventions;
- NIS of every camera correction that used markers: ``sum NIS / sum dof`` (1 for a consistent
  filter), the fraction above the 95 % chi-square quantile of its own dof (0.05 expected);
- the tracker's losses and (re)initialisations, frames the decoder dropped.

Lazy imports (deliberate): Dask, matplotlib, tqdm, scipy and the replay pipeline are imported where
used (the [fleet] extra is optional; start time of a worker).
"""
from __future__ import annotations

import csv
import io
import math
import os
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

SKIP_S = 5.0  # truth scored after the first 5 s (convergence)
SERIES_POINTS = 2000  # error series returned for plots, at most


@dataclass(frozen=True)
class PairTask:
    """One (recording, filter) pair as shipped to a worker."""

    name: str  # the recording as the user named it (for tables)
    filter_name: str
    sidecar: dict | None
    truth: Any | None  # bench.metrics.TruthSeries or None
    rig_doc: dict | None  # --rig, else None (the sidecar's, else the built-in rig)
    rig_label: str | None
    sigma_px: float | None = None
    rig_tuning: bool = False


def score_truth(t_s: np.ndarray, p_C: np.ndarray, q_BC: np.ndarray, P_pose: np.ndarray | None, truth,
                skip_s: float = SKIP_S) -> dict[str, Any]:
    """Errors of estimates ``(t_s, p_C, q_BC[, P_pose])`` against ``truth`` (a
    :class:`bench.metrics.TruthSeries`) after ``truth.t_s[0] + skip_s``, within the truth's span.
    Empty window: counts only (``n_scored`` 0, RMSEs None)."""
    from bench.metrics import attitude_errors_C, nees, rmse

    t_s = np.asarray(t_s, float)
    keep = (t_s >= truth.t_s[0] + skip_s) & (t_s <= truth.t_s[-1])
    out: dict[str, Any] = {"n_scored": int(keep.sum()), "pos_rmse_mm": None, "att_rmse_deg": None,
                           "pos_max_mm": None, "nees_pose": None}
    if not keep.any():
        return out
    tr = truth.at(t_s[keep])
    e_p = tr.p_C - np.asarray(p_C, float)[keep]
    e_th = attitude_errors_C(tr.q_BC, np.asarray(q_BC, float)[keep])
    out.update(pos_rmse_mm=1e3 * rmse(e_p), att_rmse_deg=math.degrees(rmse(e_th)),
               pos_max_mm=1e3 * float(np.max(np.linalg.norm(e_p, axis=1))))
    if P_pose is not None:
        e = np.concatenate([e_p, e_th], axis=1)
        P = np.asarray(P_pose, float)[keep]
        ok = np.all(np.isfinite(P.reshape(len(P), -1)), axis=1)
        if ok.any():
            out["nees_pose"] = float(np.mean(nees(e[ok], P[ok])))
    out["_series"] = (t_s[keep], np.linalg.norm(e_p, axis=1), np.linalg.norm(e_th, axis=1))
    return out


def nis_stats(reports) -> dict[str, Any]:
    """NIS of the corrections that used markers: count, ``sum NIS / sum dof``, median NIS per dof,
    fraction above the 95 % chi-square quantile of each correction's dof."""
    from scipy.stats import chi2

    rows = [(r.nis, r.dof) for r in reports if r.n_used > 0 and r.dof > 0 and math.isfinite(r.nis)]
    if not rows:
        return {"nis_n": 0, "nis_per_dof": None, "nis_per_dof_median": None, "nis_over_95": None}
    nis, dof = np.array(rows, float).T
    return {"nis_n": len(rows), "nis_per_dof": float(nis.sum() / dof.sum()),
            "nis_per_dof_median": float(np.median(nis / dof)),
            "nis_over_95": float(np.mean(nis > chi2.ppf(0.95, dof)))}


def _thin(series, n_max: int = SERIES_POINTS):
    t, ep, eth = series
    step = max(1, int(math.ceil(len(t) / n_max)))
    return {"t_s": t[::step].tolist(), "pos_err_mm": (1e3 * ep[::step]).tolist(),
            "att_err_deg": np.degrees(eth[::step]).tolist()}


def run_pair(task: PairTask, data: bytes) -> dict[str, Any]:
    """Replay one pair (on a worker): ``{"csv", "summary", "series"}``, or ``{"summary"}`` of a failed
    pair whose ``error`` says why (a corrupt recording: the tracker never produced an estimate).

    Errors are returned, not raised: an exception travels back to the client with its traceback,
    and some (a RecursionError's) are more than the transport can carry; one line always is."""
    try:
        return _run_pair(task, data)
    except Exception as e:  # noqa: BLE001 - reported as this pair's failure
        return {"csv": None, "series": None, "summary": failed_summary(task.name, task.filter_name, error_text(e))}


def error_text(e: BaseException) -> str:
    """One line: ``Type: first line of the message``."""
    s = [ln for ln in str(e).strip().splitlines() if ln.strip()]
    return f"{type(e).__name__}: {s[0].strip()}" if s else type(e).__name__


def _run_pair(task: PairTask, data: bytes) -> dict[str, Any]:
    from fusion.tracker import warm_up
    from pipeline.jobs import ReplayOptions, replay_recording
    from pipeline.replay import estimates_to_csv

    warm_up()  # compiled kernels: loaded once per worker process
    t0 = time.perf_counter()
    out = replay_recording(data, task.sidecar, task.filter_name, rig=task.rig_doc, rig_label=task.rig_label,
                           options=ReplayOptions(task.sigma_px, task.rig_tuning), collect_reports=True)
    elapsed = time.perf_counter() - t0
    res = out.result
    if not res.estimates:
        raise ValueError(f"no estimate: the tracker never initialised "
                         f"({res.health.get('last_init_failure') or 'no camera frames'})")
    buf = io.StringIO()
    n = estimates_to_csv(res.estimates, buf)
    ests = res.estimates
    t = np.fromiter((e.t_s for e in ests), float, len(ests))
    h = res.health
    summary: dict[str, Any] = {
        "recording": task.name, "filter": task.filter_name, "ok": True, "error": None,
        "rig": out.rig_source, "estimates": n, "span_s": float(t[-1] - t[0]),
        "replay_s": elapsed, "status_end": h.get("status"), "losses": int(h.get("losses", 0)),
        "initialisations": int(h.get("initialisations", 0)),
        "dropped_frames": int(sum(res.decoder_stats.get("dropped", {}).values())),
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
    summary.update(nis_stats(out.reports))
    series = None
    if task.truth is not None:
        p = np.array([e.p_C for e in ests], float)
        q = np.array([e.q_BC for e in ests], float)
        P = np.array([e.P_pose for e in ests], float)
        sc = score_truth(t, p, q, P, task.truth)
        s = sc.pop("_series", None)
        series = _thin(s) if s is not None else None
        summary.update(sc)
    return {"csv": buf.getvalue(), "summary": summary, "series": series}


SUMMARY_COLUMNS = ("recording", "filter", "ok", "estimates", "span_s", "pos_rmse_mm", "att_rmse_deg",
                   "pos_max_mm", "nees_pose", "nis_n", "nis_per_dof", "nis_over_95", "losses",
                   "initialisations", "dropped_frames", "replay_s", "worker", "csv", "error")


def failed_summary(name: str, filter_name: str, error: str) -> dict[str, Any]:
    return {"recording": name, "filter": filter_name, "ok": False, "error": error,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


def _cell(v: Any, md: bool = False) -> str:
    if v is None:
        return "" if not md else "-"
    if isinstance(v, bool):
        return "yes" if v else "FAILED"
    if isinstance(v, float):
        return f"{v:.4g}"
    s = str(v)
    return s.replace("|", "/") if md else s


def summary_markdown(rows: list[dict[str, Any]]) -> str:
    """The summary as a Markdown table (units in the headers)."""
    head = ("recording", "filter", "ok", "pos RMSE mm", "att RMSE deg", "pos max mm", "NEES pose (6)",
            "NIS/dof (1)", "NIS>95% (0.05)", "losses", "inits", "estimates", "error")
    keys = ("recording", "filter", "ok", "pos_rmse_mm", "att_rmse_deg", "pos_max_mm", "nees_pose",
            "nis_per_dof", "nis_over_95", "losses", "initialisations", "estimates", "error")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(k), md=True) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def summary_csv(rows: list[dict[str, Any]], out) -> None:
    w = csv.writer(out)
    w.writerow(SUMMARY_COLUMNS)
    for r in rows:
        w.writerow(["" if r.get(k) is None else (repr(r[k]) if isinstance(r[k], float) else r[k])
                    for k in SUMMARY_COLUMNS])
