"""``oitrack batch replay``: every (recording, filter) pair as a task on Dask distributed.

The client (this module) reads each recording once (bytes, sidecar, the truth CSV beside it),
scatters the bytes to the cluster, submits one :func:`fleet.tasks.run_pair` per pair and
collects results as they complete (progress bar), writing each pair's CSV atomically into the
output folder as soon as it arrives: a crash of the client loses only the pairs still running.
A pair that fails (an unreadable or corrupt recording, a worker that died) is reported with its
error and does not stop the others. At the end: ``summary.csv``, ``summary.md`` (printed) and
plots (:mod:`fleet.plots`).

The cluster: a ``distributed.LocalCluster`` of ``workers`` single-threaded processes by default
(the filter is one thread of Python and numba; processes side-step the GIL), or an existing
scheduler (``tcp://host:8786``) whose workers have oitrack installed. No shared file system is
needed: the recordings travel with the tasks and the CSVs come back.

Lazy imports (deliberate): Dask, matplotlib, tqdm, scipy and the replay pipeline are imported where
used (the [fleet] extra is optional; start time of a worker).
"""
from __future__ import annotations

import io
import logging
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from fleet.plots import write_plots
from fleet.tasks import PairTask, error_text, failed_summary, run_pair, summary_csv, summary_markdown
from rig.io import load_rig
from sensor.recording import read_recording

TRUTH_SUFFIX = ".truth.csv"


def truth_path_for(recording: Path) -> Path:
    """``REC.bin`` -> ``REC.truth.csv`` beside it (the convention of ``shared/samples``)."""
    return recording.with_name(recording.stem + TRUTH_SUFFIX)


@dataclass
class BatchResult:
    rows: list[dict[str, Any]]
    out_dir: Path
    elapsed_s: float
    workers: int
    files: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if not r.get("ok")]


def _csv_names(recordings: Sequence[Path], filters: Sequence[str]) -> dict[tuple[int, str], str]:
    """``STEM.FILTER.csv``; recordings with the same stem get their position as a prefix."""
    stems = [p.stem for p in recordings]
    names = {}
    for i, p in enumerate(recordings):
        stem = p.stem if stems.count(p.stem) == 1 else f"{i + 1:03d}-{p.stem}"
        for f in filters:
            names[(i, f)] = f"{stem}.{f}.csv"
    return names


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _load(path: Path):
    """``(data, sidecar, truth, truth_note)`` of one recording, read on the client."""
    from bench.metrics import TruthSeries

    data, sidecar = read_recording(path)
    truth, note = None, None
    tp = truth_path_for(path)
    if tp.is_file():
        try:
            truth = TruthSeries.from_csv(tp)
        except (ValueError, OSError) as e:
            note = f"truth {tp.name} not used: {e}"
    return data, sidecar, truth, note


def make_client(scheduler: str | None, workers: int, timeout_s: float = 10.0):
    """A ``distributed.Client``: on the scheduler at ``scheduler``, or on a new LocalCluster."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise RuntimeError("batch processing needs Dask: pip install 'oitrack[fleet]' "
                           f"(dask[distributed]); {e}") from None
    if scheduler:
        try:
            return Client(scheduler, timeout=f"{timeout_s}s"), None
        except (OSError, TimeoutError) as e:
            raise ValueError(f"cannot reach the Dask scheduler {scheduler}: {e}") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def run_batch(recordings: Sequence[str | os.PathLike], filters: Sequence[str], out_dir: str | os.PathLike, *,
              rig_path: str | os.PathLike | None = None, scheduler: str | None = None,
              scheduler_timeout_s: float = 10.0, workers: int = 2,
              sigma_px: float | None = None, rig_tuning: bool = False, plots: bool = True,
              progress: Callable[[int, int, dict], None] | None = None) -> BatchResult:
    """Run every (recording, filter) pair on Dask and write CSVs, the summary and plots to ``out_dir``
    (created if missing; its parent must exist). ``progress(done, total, row)`` after each pair."""
    recs = [Path(r) for r in recordings]
    out = Path(out_dir)
    if not out.parent.is_dir():
        raise ValueError(f"--out: folder {out.parent.resolve()} does not exist")
    out.mkdir(exist_ok=True)
    rig_doc = load_rig(rig_path).raw if rig_path is not None else None
    names = _csv_names(recs, filters)
    total = len(recs) * len(filters)
    rows: dict[tuple[int, str], dict[str, Any]] = {}
    series: dict[tuple[int, str], dict] = {}
    files: list[Path] = []
    done = 0
    t0 = time.perf_counter()

    def finish(key, row):
        nonlocal done
        rows[key] = row
        done += 1
        if progress is not None:
            progress(done, total, row)

    client, cluster = make_client(scheduler, workers, scheduler_timeout_s)
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        futures = {}
        for i, path in enumerate(recs):
            try:
                data, sidecar, truth, note = _load(path)
            except Exception as e:  # noqa: BLE001 - this recording's pairs fail, the others go on
                for f in filters:
                    finish((i, f), failed_summary(str(path), f, error_text(e)))
                continue
            data_f = client.scatter(data, hash=False)  # once per recording, shared by its filters
            for f in filters:
                task = PairTask(name=str(path), filter_name=f, sidecar=sidecar, truth=truth, rig_doc=rig_doc,
                                rig_label=str(rig_path) if rig_path is not None else None, sigma_px=sigma_px,
                                rig_tuning=rig_tuning)
                fut = client.submit(run_pair, task, data_f, pure=False, retries=0,
                                    key=f"oitrack-replay-{i}-{f}-{os.getpid()}-{time.monotonic_ns()}")
                futures[fut] = ((i, f), note)
        from distributed import as_completed

        for fut in as_completed(list(futures)):
            key, note = futures.pop(fut)
            i, f = key
            try:
                res = fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. the worker died (KilledWorker): reported, never fatal
                finish(key, failed_summary(str(recs[i]), f, error_text(e)))
                continue
            finally:
                fut.release()
            if res.get("csv") is None:  # the task ran and failed (its error is in the summary)
                finish(key, res["summary"])
                continue
            csv_path = out / names[key]
            _write_atomic(csv_path, res["csv"])
            files.append(csv_path)
            row = dict(res["summary"], csv=csv_path.name)
            if note:
                row["error"] = note
            if res.get("series"):
                series[key] = res["series"]
            finish(key, row)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    ordered = [rows[(i, f)] for i in range(len(recs)) for f in filters]
    elapsed = time.perf_counter() - t0

    buf = io.StringIO()
    summary_csv(ordered, buf)
    for name, text in (("summary.csv", buf.getvalue()), ("summary.md", summary_markdown(ordered))):
        _write_atomic(out / name, text)
        files.append(out / name)
    if plots:
        files += write_plots(out, ordered, {(str(recs[i]), f): s for (i, f), s in series.items()})
    return BatchResult(ordered, out, elapsed, n_workers, files)


def print_progress_bar(total: int, quiet: bool = False):
    """A tqdm bar on stderr and the ``progress`` callback that advances it (``None`` when quiet)."""
    if quiet:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="pair", desc="batch replay", file=sys.stderr, mininterval=0.2)

    def progress(done, _total, row):
        bar.n = done
        if not row.get("ok"):
            bar.write(f"failed: {row['recording']} {row['filter']}: {row.get('error')}", file=sys.stderr)
        bar.refresh()
    return bar, progress
