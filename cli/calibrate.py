"""``oitrack calibrate KIND REC.bin``: one calibration from a recording, to a result file and/or storage.

Usage::

    oitrack calibrate {camera,stereo,accel,gyro,marker-body,noise,gravity,pivot,time-offset} REC.bin [REC2.bin ...]
        [--rig FILE] [--target FILE] [--camera I] [--unit I] [--distortion none|radial|full]
        [--part full|rotation] [--body NAME [--relative-to NAME] [--method lsq|ransac] [--every N]]
        [--per-camera] [--max-lag-ms MS] [--max-sigma-ms MS] [--coarse-only]
        [--out RESULT.json] [--print]
        [--db FILE|URL [--name RIG] [--activate] [--author NAME] [--note TEXT]]

``pivot --body NAME``: the tip of that body (a tool: ``tools[k].tip_T_m``, kind ``pivot``; a
Sensor Unit: ``sensor_units[k].tip_B_m``, kind ``pivot_unit``) from a recording of it turning
about its tip in a divot; ``--relative-to NAME`` pivots in that body's frame (a divot on the
patient's reference).

The rig given (``--rig``; else, with ``--db`` and ``--name``, that rig's active
document; else the recording's sidecar rig; else the built-in thesis rig) is the
STARTING point: IMU calibrations work from counts times the lsb scale (the
rig's current accelerometer/gyro calibration is not in the raw values; it only
seeds the quasi-static selection and calibrates the inputs of the gyro,
marker-body and gravity fits), camera calibrations start from the rig's
intrinsics. Several recordings are allowed for ``camera`` and ``stereo`` (their
views are pooled). ``time-offset`` (camera latency, ``cameras[i].time_offset_s``) needs a
recording of the Sensor Unit waved briskly in view; it sets every camera (one offset for all, the
cameras being triggered together; ``--per-camera`` for one each) and, with ``--db``, stores one
version per camera in one transaction.

``RESULT.json`` (``oitrack.calibration/1``)::

    {"schema": "oitrack.calibration/1", "kind": "accel", "index": 0,
     "fields": {"imu.accel_A": [[...]], "imu.accel_bias_m_s2": [...]},   # rig field paths -> values
     "quality": {...},                     # the algorithm's metrics (RMS residuals, std, counts)
     "current": {...},                     # the starting rig's values of the same fields
     "diff": [{field, old, new, changed, max_abs_change[, angle_deg]}],   # rig.fields.diff_fields
     "source_recording": "REC.bin" | ["REC.bin", ...], "rig_name": "...", "rig_source": "...",
     "created_utc": "2024-...+00:00"}

``fields`` can be applied to a rig with :func:`rig.fields.apply_fields` or saved
as a storage version (``--db``: the next version of ``(rig, kind, index)``,
activated with ``--activate``). Progress goes to stderr. A refusal
(:class:`CalibrationError`: the data cannot determine the parameters) is one
line on stderr, ``oitrack: calibrate KIND: refused: <reason>``, and exit code 3;
bad arguments exit 2.

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from cli.main import CliError
from rig.kinds import KINDS as _RIG_KINDS

# the command-line spelling of rig.fields' kinds; `pivot` serves tools and sensor units (--body)
KINDS = tuple(k.replace("_", "-") for k in _RIG_KINDS if k != "pivot_unit")
HELP = f"calibrate the rig from a recording ({', '.join(KINDS)})"
SCHEMA = "oitrack.calibration/1"
EXIT_REFUSED = 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", choices=KINDS, metavar="KIND", help="one of: " + ", ".join(KINDS))
    p.add_argument("recordings", nargs="+", metavar="REC.bin", help="recording(s) (sidecar REC.json beside each)")
    p.add_argument("--rig", metavar="FILE", help="starting rig (default: --db/--name, else the sidecar's, else built-in)")
    p.add_argument("--target", metavar="FILE", help="calibration target file (default: the built-in 4-LED target)")
    p.add_argument("--camera", type=int, metavar="I", help="camera index (camera: default 0; stereo: default 1)")
    p.add_argument("--unit", type=int, default=0, metavar="I", help="sensor unit (marker-body, gravity; default 0)")
    p.add_argument("--distortion", choices=("none", "radial", "full"), default="radial",
                   help="camera: distortion terms fitted (none; radial k1 k2 (default); full k1 k2 p1 p2)")
    p.add_argument("--part", choices=("full", "rotation"), default="full",
                   help="marker-body: rotation and translation from the motion (default), or the rotation only "
                        "from static orientations")
    p.add_argument("--min-views", type=int, metavar="N", help="camera/stereo: fewest usable views (default 15/10)")
    p.add_argument("--body", metavar="NAME", help="pivot: the body whose tip is calibrated (a tool or a Sensor Unit)")
    p.add_argument("--relative-to", metavar="NAME", help="pivot: pivot in this body's frame (the divot moves with it)")
    p.add_argument("--method", choices=("lsq", "ransac"), default="ransac",
                   help="pivot: least squares, or RANSAC with a least-median threshold (default)")
    p.add_argument("--every", type=int, default=2, metavar="N",
                   help="pivot: optical pose of every N-th exposure (default 2: 25 poses/s at 50 Hz)")
    p.add_argument("--per-camera", action="store_true",
                   help="time-offset: one offset per camera (default: one for all, triggered together)")
    p.add_argument("--max-lag-ms", type=float, default=100.0, metavar="MS",
                   help="time-offset: search the offset within +-MS of the rig's (default 100)")
    p.add_argument("--max-sigma-ms", type=float, default=0.5, metavar="MS",
                   help="time-offset: refuse a result less precise than this standard deviation (default 0.5)")
    p.add_argument("--coarse-only", action="store_true",
                   help="time-offset: the gyro/optical rate match only, without the filter-likelihood refinement")
    p.add_argument("--out", metavar="RESULT.json", help="where to write the result")
    p.add_argument("--print", dest="show", action="store_true",
                   help="print the result and the difference from the rig's current value")
    p.add_argument("--db", metavar="FILE|URL", help="save the result as a new calibration version in this store "
                   "(SQLite file or postgresql:// URL)")
    p.add_argument("--name", metavar="RIG", help="rig name in the store (default: the starting rig's name)")
    p.add_argument("--activate", action="store_true", help="with --db: activate the new version")
    p.add_argument("--author", default="", metavar="NAME", help="with --db: who calibrated")
    p.add_argument("--note", default="", metavar="TEXT", help="with --db: a note for the version")


def _progress(kind: str):
    def say(msg: str, frac: float) -> None:
        sys.stderr.write(f"oitrack: calibrate {kind}: {msg}\n")
        sys.stderr.flush()
    return say


def _fmt(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 120 else s[:117] + "..."


def print_result(doc: dict, out=None) -> None:
    """Human-readable result: every field (current -> new, largest change) and the quality."""
    out = out or sys.stdout
    idx = f"[{doc['index']}]" if doc["kind"] in ("camera", "stereo", "marker_body", "pivot", "pivot_unit") else ""
    if doc["kind"] == "time_offset":
        idx = "[" + ",".join(str(i) for i in doc.get("indices", [doc["index"]])) + "]"
    out.write(f"{doc['kind']}{idx} calibration of rig {doc['rig_name']!r} from {doc['source_recording']}\n")
    for d in doc["diff"]:
        extra = ""
        if d.get("max_abs_change") is not None:
            extra = f"  (max |change| {d['max_abs_change']:.4g}"
            extra += f", {d['angle_deg']:.4f} deg)" if d.get("angle_deg") is not None else ")"
        out.write(f"  {d['field']}{extra}\n    current: {_fmt(d['old'])}\n    new:     {_fmt(d['new'])}\n")
    out.write("  quality:\n")
    for k, v in doc["quality"].items():
        out.write(f"    {k}: {_fmt(v)}\n")


def run(args: argparse.Namespace) -> int:
    from calib_wizard import calibrate as cal
    from calib_wizard import recording_io as rio
    from calib_wizard.algorithms import CalibrationError
    from rig.io import load_rig, load_target, parse_rig, rig_to_dict
    from sensor.recording import utc_now_iso

    kind = args.kind.replace("-", "_")
    if not (args.out or args.show or args.db):
        raise CliError("nothing to do: give --out RESULT.json, --print and/or --db FILE|URL")
    if (args.activate or args.author or args.note) and not args.db:
        raise CliError("--activate, --author and --note need --db FILE|URL")
    if len(args.recordings) > 1 and kind not in ("camera", "stereo"):
        raise CliError(f"{args.kind} takes one recording (several are pooled only for camera and stereo)")
    if args.out:
        folder = Path(args.out).resolve().parent
        if not folder.is_dir():
            raise CliError(f"--out: folder {folder} does not exist")
    for r in args.recordings:
        if not Path(r).is_file():
            raise CliError(f"no such recording: {r}")

    store = None
    rig = rig_source = None
    db_shown = None
    if args.db:
        from storage import open_store
        from storage.engine import display_location
        store = open_store(args.db)
        db_shown = display_location(args.db)
    if args.rig:
        rig, rig_source = load_rig(args.rig), f"--rig {args.rig}"
    elif store is not None and args.name:
        rig, rig_source = parse_rig(store.active_rig_doc(args.name)), f"active rig {args.name!r} of {db_shown}"
    target = load_target(args.target) if args.target else None

    say = _progress(args.kind)
    loaded = []
    for r in args.recordings:
        say(f"reading {r}", 0.0)
        loaded.append(rio.load_recording(r, rig))
    if rig is None:
        rig, rig_source = loaded[0].rig, loaded[0].rig_source
        if store is not None:  # the store's active version of the recording's rig, when it has one
            from storage import NotFoundError
            try:
                rig, rig_source = parse_rig(store.active_rig_doc(rig.name)), f"active rig {rig.name!r} of {db_shown}"
            except NotFoundError:
                pass
    data = loaded[0].data if len(loaded) == 1 else rio.SensorData.concat([x.data for x in loaded])
    say(f"{data.n_imu} IMU samples, {len(data.observations)} camera frames, {data.duration_s:.1f} s; "
        f"starting rig {rig.name!r} ({rig_source})", 0.0)

    options: dict = {}
    index = None
    if kind in ("camera", "stereo"):
        index = args.camera
        if kind == "camera":
            options["distortion"] = args.distortion
        if args.min_views is not None:
            options["min_views"] = args.min_views
    elif args.camera is not None:
        raise CliError(f"--camera applies to camera and stereo, not {args.kind}")
    if kind in ("marker_body", "gravity"):
        index = args.unit
    if kind == "marker_body":
        options["part"] = args.part
    tof_flags = args.per_camera or args.coarse_only or args.max_lag_ms != 100.0 or args.max_sigma_ms != 0.5
    if kind == "time_offset":
        for name, v in (("--max-lag-ms", args.max_lag_ms), ("--max-sigma-ms", args.max_sigma_ms)):
            if not (math.isfinite(v) and v > 0):
                raise CliError(f"{name} must be a positive number of milliseconds, got {v:g}")
        options.update(per_camera=args.per_camera, max_lag_s=args.max_lag_ms / 1e3,
                       max_sigma_s=args.max_sigma_ms / 1e3, fine=not args.coarse_only)
    elif tof_flags:
        raise CliError(f"--per-camera, --max-lag-ms, --max-sigma-ms and --coarse-only apply to time-offset, "
                       f"not {args.kind}")
    pivot_args = {"--body": args.body, "--relative-to": args.relative_to}
    if kind == "pivot":
        if not args.body:
            raise CliError("pivot needs --body NAME (the body whose tip is calibrated)")
        if args.every < 1:
            raise CliError(f"--every must be at least 1, got {args.every}")
        options.update(body=args.body, relative_to=args.relative_to, method=args.method, every=args.every)
    elif any(v is not None for v in pivot_args.values()):
        raise CliError(f"{', '.join(k for k, v in pivot_args.items() if v is not None)} applies to pivot, "
                       f"not {args.kind}")
    try:
        result = cal.run(kind, data, rig, target=target, index=index, progress=say, **options)
    except CalibrationError as e:
        sys.stderr.write(f"oitrack: calibrate {args.kind}: refused: {e.reason}\n")
        return EXIT_REFUSED
    src = [str(Path(r)) for r in args.recordings]
    doc = {"schema": SCHEMA, **cal.review_document(kind, result, rig_to_dict(rig)),
           "source_recording": src[0] if len(src) == 1 else src, "rig_name": rig.name, "rig_source": rig_source,
           "created_utc": utc_now_iso()}
    fields, i = doc["fields"], doc["index"]
    if args.out:
        Path(args.out).write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
        say(f"wrote {args.out}", 1.0)
    if args.show:
        print_result(doc)
    if store is not None:
        name = args.name or rig.name
        kind = doc["kind"]  # pivot: "pivot" (a tool's tip) or "pivot_unit" (a Sensor Unit's)
        by_index = cal.fields_by_index(kind, fields)
        source = ";".join(str(Path(r).resolve()) for r in src)
        if len(by_index) == 1:
            saved = [store.add_version(name, kind, i, fields, doc["quality"], source, args.author, args.note,
                                       activate=args.activate)]
        else:  # one version per target, in one transaction (the time offsets of all cameras)
            saved = store.add_versions(name, kind, by_index, doc["quality"], source, args.author, args.note,
                                       activate=args.activate)
        for v in saved:
            print(f"saved version {v.id} of rig {name!r}: {kind}[{v.index}] #{v.number}" + (
                " (active)" if v.active else " (not active)"))
        store.close()
    return 0
