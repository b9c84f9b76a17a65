"""``oitrack batch replay RECS... --filters riekf,mekf,optical --out DIR [--scheduler ADDRESS]``.

Every (recording, filter) pair is a task on Dask distributed (:mod:`fleet.batch`): a local
cluster of ``--workers`` processes by default, or an existing scheduler. One CSV per pair (the
CSV of ``oitrack replay``), ``summary.csv`` / ``summary.md`` (RMSE where a truth CSV
``REC.truth.csv`` sits beside the recording, NIS statistics, losses) and plots in DIR. A pair
that fails is reported and the others go on; the exit code is 1 when any failed.

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from cli.main import CliError

HELP = "re-process recordings in batch on Dask: every (recording, filter) pair as a task"

FILTER_NAMES = ("riekf", "liekf", "mekf", "riekf-indirect", "optical")


def _filters(text: str) -> list[str]:
    names = [f.strip() for f in text.split(",") if f.strip()]
    bad = [f for f in names if f not in FILTER_NAMES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown filter(s) {', '.join(bad) or '(none)'}; "
                                         f"choose from {','.join(FILTER_NAMES)}")
    return list(dict.fromkeys(names))


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="batch_action", metavar="ACTION", required=True)
    r = sub.add_parser("replay", help="replay recordings with several filters; CSVs, summary and plots",
                       description=__doc__.split("\n\n")[1] if __doc__ else None)
    r.add_argument("recordings", nargs="+", metavar="REC.bin", help="recordings (wire protocol v1 bytes)")
    r.add_argument("--filters", type=_filters, default=["riekf"], metavar="F1,F2",
                   help=f"comma-separated filters (default riekf; from {','.join(FILTER_NAMES)})")
    r.add_argument("--rig", default=None, metavar="FILE",
                   help="rig file for every recording (default: each recording's sidecar rig, else built-in)")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder (created; its parent must exist)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (tcp://host:8786); default: a local cluster")
    r.add_argument("--scheduler-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the scheduler to answer (default 10)")
    r.add_argument("--workers", type=int, default=None, metavar="N",
                   help="processes of the local cluster (default: the number of cores, at most 4)")
    r.add_argument("--sigma-px", type=float, default=None, help="as for oitrack replay")
    r.add_argument("--rig-tuning", action="store_true", help="as for oitrack replay")
    r.add_argument("--no-plots", action="store_true", help="skip the plots")
    r.add_argument("--quiet", action="store_true", help="no progress bar or table")


def run(args: argparse.Namespace) -> int:
    for rec in args.recordings:
        p = Path(rec)
        if not p.exists():
            raise CliError(f"no such recording: {rec}")
        if p.is_dir():
            raise CliError(f"a recording is a file, not a folder: {rec}")
    if args.rig is not None and not Path(args.rig).is_file():
        raise CliError(f"no such rig file: {args.rig}")
    if args.sigma_px is not None and not (args.sigma_px > 0):
        raise CliError(f"--sigma-px must be positive, got {args.sigma_px}")
    if not (args.scheduler_timeout > 0):
        raise CliError(f"--scheduler-timeout must be positive, got {args.scheduler_timeout}")
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    if args.scheduler and args.workers is not None:
        raise CliError("--workers sizes the local cluster; an existing --scheduler has its own workers")
    if not Path(args.out).resolve().parent.is_dir():
        raise CliError(f"--out: folder {Path(args.out).resolve().parent} does not exist")
    workers = args.workers or max(1, min(4, os.cpu_count() or 1))

    from fleet.batch import print_progress_bar, run_batch

    n_pairs = len(args.recordings) * len(args.filters)
    bar, progress = print_progress_bar(n_pairs, args.quiet)
    try:
        res = run_batch(args.recordings, args.filters, args.out, rig_path=args.rig, scheduler=args.scheduler,
                        scheduler_timeout_s=args.scheduler_timeout, workers=workers, sigma_px=args.sigma_px, rig_tuning=args.rig_tuning,
                        plots=not args.no_plots, progress=progress)
    except RuntimeError as e:  # Dask missing
        raise CliError(str(e)) from None
    finally:
        if bar is not None:
            bar.close()
    if not args.quiet:
        from fleet.tasks import summary_markdown

        print(summary_markdown(res.rows), end="")
        print(f"{len(res.rows) - len(res.failed)} of {len(res.rows)} pairs done in {res.elapsed_s:.1f} s on "
              f"{res.workers} worker(s); results in {res.out_dir}")
    if res.failed:
        sys.stderr.write(f"oitrack: {len(res.failed)} of {len(res.rows)} pairs failed (see summary.md)\n")
        return 1
    return 0
