"""``oitrack replay REC.bin --filter NAME --out POSES.csv``: run a filter over a recording.

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

HELP = "run a filter over a recording and write one CSV row per estimate"
STARTS_ITSELF = True  # cli.main.started() once the kernels are loaded (the garbage collector waits)

from cli.main import CliError, started
from fusion.filters import FILTERS as FILTER_NAMES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", metavar="REC.bin", help="recording (wire protocol v1 bytes)")
    p.add_argument("--rig", default=None,
                   help="rig file (default: the rig in the recording's sidecar, else the built-in thesis rig)")
    p.add_argument("--filter", default="riekf", choices=FILTER_NAMES, help="filter (default: riekf)")
    p.add_argument("--out", required=True, metavar="POSES.csv", help="output CSV ('-' for standard output)")
    p.add_argument("--sigma-px", type=float, default=None,
                   help="pixel noise (1 sigma, px) instead of the automatic estimate")
    p.add_argument("--rig-tuning", action="store_true",
                   help="use the rig's filter.pixel_noise_px_rtHz tuning as it is (thesis 4.59), no estimation")
    p.add_argument("--body", default=None, metavar="NAME",
                   help="write this body's poses (a body of the rig: the Sensor Unit or a tool) instead of the "
                        "Sensor Unit's full state; rows where it has no pose are left out")
    p.add_argument("--relative-to", default=None, metavar="NAME",
                   help="write the poses in this body's frame (position of the body origin in it, q from the "
                        "body to it; tracking only while both bodies are); default body: the Sensor Unit")
    p.add_argument("--estimate-time-offset", action="store_true",
                   help="estimate the camera time offset online on top of the rig's cameras[i].time_offset_s "
                        "(one shared, or one per camera when the rig's offsets differ; riekf, liekf, mekf); "
                        "adds the columns time_offset_s, std_time_offset_s (or one pair per camera) to the CSV")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def load_kernels(filter_name: str, rig=None, sidecar: dict | None = None) -> None:
    """Load (compile, once per machine) the kernels a replay with ``filter_name`` on ``rig`` (else
    the recording's rig) calls: a rig without tools skips the several-bodies kernels."""
    from fusion.tracker import warm_up
    from pipeline.jobs import rig_for_recording

    warm_up(filter_name, rig_for_recording(rig, sidecar)[0])


def run(args: argparse.Namespace) -> int:
    from pipeline.jobs import ReplayOptions, replay_recording
    from pipeline.replay import columns_to_csv
    from rig.io import load_rig
    from sensor.recording import read_recording

    if args.sigma_px is not None and not (args.sigma_px > 0):
        raise CliError(f"--sigma-px must be positive, got {args.sigma_px}")
    if args.estimate_time_offset and args.filter not in ("riekf", "liekf", "mekf"):
        raise CliError(f"--estimate-time-offset needs the riekf, liekf or mekf filter, not {args.filter}")
    options = ReplayOptions(sigma_px=args.sigma_px, rig_tuning=args.rig_tuning,
                            estimate_time_offset=args.estimate_time_offset)
    data, sidecar = read_recording(args.recording)
    rig = load_rig(args.rig) if args.rig else None
    per_body = args.body is not None or args.relative_to is not None
    if per_body:
        from pipeline.jobs import rig_for_recording

        names_rig = rig_for_recording(rig, sidecar, args.rig)[0]
        names = [b.name for b in names_rig.bodies]
        for opt, n in (("--body", args.body), ("--relative-to", args.relative_to)):
            if n is not None and n not in names:
                raise CliError(f"{opt}: no body {n!r} in the rig {names_rig.name!r} (bodies: {', '.join(names)})")
        body = args.body or names_rig.unit.name
        if body == args.relative_to:
            raise CliError(f"--body and --relative-to are the same body {body!r}")
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=1, unit="input", desc=f"replay {args.filter}", file=sys.stderr, leave=False)

    def progress(k, n):
        if bar is not None:
            bar.total = n
            bar.n = k
            bar.refresh()

    t_load = time.perf_counter()
    load_kernels(args.filter, rig, sidecar)  # before the clock starts: only what this run needs
    started()
    t0 = time.perf_counter()
    out = replay_recording(data, sidecar, args.filter, rig=rig, rig_label=args.rig, options=options,
                           progress=progress)
    res, rig_src = out.result, out.rig_source
    elapsed = time.perf_counter() - t0
    load_s = t0 - t_load
    if bar is not None:
        bar.close()
    if per_body:
        from pipeline.replay import body_rows_to_csv

        tip = names_rig.body(body).tip_X_m

        def write(fh):
            return body_rows_to_csv(res.estimates, fh, body, args.relative_to, tip)
    else:
        def write(fh):
            return columns_to_csv(res.columns, fh)  # the rows' columns: no Estimate objects built
    if args.out == "-":
        n = write(sys.stdout)
    else:
        tmp = args.out + ".tmp"
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            n = write(fh)

        os.replace(tmp, args.out)
    if not args.quiet:
        t = res.columns.t_s
        span = float(t[-1] - t[0]) if len(t) else 0.0
        h = res.health
        speed = f", {span / elapsed:.0f}x real time" if elapsed > 0 and span > 0 else ""
        sys.stderr.write(
            f"replay: {args.filter} on {rig_src}: {n} estimates over {span:.2f} s in {elapsed:.2f} s{speed} "
            f"(+{load_s:.1f} s loading compiled kernels); "
            f"status {h['status']}, {h['initialisations']} initialisation(s), {h['losses']} loss(es), "
            f"dropped frames {sum(res.decoder_stats['dropped'].values())}"
            + (f", pixel noise {h['sigma_px']:.2f} px" if 'sigma_px' in h else "")
            + (", time offset " + ", ".join(f"{1e3 * o:.3f} +- {1e3 * s:.3f} ms" for o, s in
                                            zip(h["time_offset"]["offset_s"], h["time_offset"]["std_s"]))
               if "time_offset" in h else "") + "\n")
    if not len(res.rows):
        raise CliError(f"no estimate: the tracker never initialised ({res.health.get('last_init_failure') or 'no camera frames'})")
    return 0
