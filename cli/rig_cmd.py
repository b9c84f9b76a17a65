"""``oitrack rig ...``: rig files and the calibration store.

Without a store::

    oitrack rig check FILE                         validate a rig file and print a summary
    oitrack rig export [--rig FILE] --out FILE     write a rig file (the built-in thesis rig by default)

With a store (``--db``: a SQLite file path or a ``postgresql://`` URL, :func:`storage.open_store`)::

    oitrack rig import FILE --db DB [--name NAME] [--author A] [--note T]
        new name: creates the rig with FILE as its base; existing rig: every calibration target
        whose fields differ gets a new, activated version (storage.import_rig)
    oitrack rig export --db DB --name NAME --out FILE    the active rig document
    oitrack rig list --db DB                             rigs in the store
    oitrack rig history --db DB --name NAME [--kind K] [--index I]
    oitrack rig activate --db DB VERSION_ID [--author A] (an older version: roll-back)
    oitrack rig diff --db DB A B                         field-by-field change from version A to B

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

from cli.main import CliError

HELP = "rig files and the calibration store: check, export, import, list, history, activate, diff"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="rig_action", metavar="ACTION", required=True)
    c = sub.add_parser("check", help="validate a rig file and print a summary")
    c.add_argument("file")
    e = sub.add_parser("export", help="write a rig file (from --rig, the built-in default, or --db/--name)")
    e.add_argument("--rig", default=None, help="rig file to read (default: built-in thesis rig)")
    e.add_argument("--db", metavar="DB", help="store to export the active rig from (needs --name)")
    e.add_argument("--name", metavar="NAME", help="rig name in the store")
    e.add_argument("--out", required=True, help="where to write the rig JSON")
    e.add_argument("--author", default="", help="with --db: who exported (audit log)")
    i = sub.add_parser("import", help="import a rig file into the store (new rig, or new versions)")
    i.add_argument("file")
    i.add_argument("--db", required=True, metavar="DB")
    i.add_argument("--name", metavar="NAME", help="rig name (default: the file's name field)")
    i.add_argument("--author", default="")
    i.add_argument("--note", default="")
    ls = sub.add_parser("list", help="rigs in the store")
    ls.add_argument("--db", required=True, metavar="DB")
    h = sub.add_parser("history", help="calibration versions of a rig")
    h.add_argument("--db", required=True, metavar="DB")
    h.add_argument("--name", required=True, metavar="NAME")
    h.add_argument("--kind", metavar="K", help="only this kind (camera, stereo, accel, gyro, marker_body, noise, gravity)")
    h.add_argument("--index", type=int, metavar="I", help="only this target index")
    a = sub.add_parser("activate", help="activate a calibration version (an older one: roll-back)")
    a.add_argument("--db", required=True, metavar="DB")
    a.add_argument("version_id", type=int, metavar="VERSION_ID")
    a.add_argument("--author", default="")
    d = sub.add_parser("diff", help="field-by-field change from version A to version B (same target)")
    d.add_argument("--db", required=True, metavar="DB")
    d.add_argument("a", type=int, metavar="A")
    d.add_argument("b", type=int, metavar="B")


def _store(db: str):
    from storage import StoreError, open_store
    from storage.engine import check_location

    try:
        check_location(db)  # before connecting: a bad path or URL is a usage error
    except StoreError as e:
        raise CliError(f"--db: {e}") from None
    return open_store(db)


def _kind(kind: str | None) -> str | None:
    if kind is None:
        return None
    from rig.fields import kind_spec
    k = kind.replace("-", "_")
    kind_spec(k)  # RigError naming the known kinds
    return k


def _version_line(v) -> str:
    t = v.created_utc.isoformat(timespec="seconds") if v.created_utc else ""
    state = "ACTIVE" if v.active else "      "
    who = f" by {v.author}" if v.author else ""
    note = f"  {v.note}" if v.note else ""
    return f"{v.id:6d}  {state}  {v.kind}[{v.index}] #{v.number}  {t}{who}{note}"


def run(args: argparse.Namespace) -> int:
    from rig.io import load_rig, save_rig

    act = args.rig_action
    if act == "check":
        rig = load_rig(args.file)
        print(f"ok: {rig.name!r}: {len(rig.cameras)} cameras, IMU {rig.imu.rate_hz:g} Hz, "
              f"camera {rig.camera_rate_hz:g} Hz, {len(rig.sensor_units)} sensor unit(s), "
              f"{rig.unit.n_markers} markers")
        if len(rig.bodies) > 1:
            from rig import separation as sep
            thr = sep.alike_threshold_m(rig.cameras)
            for b in rig.bodies:
                print(f"  body {b.name!r}: {b.path}, {b.n_markers} markers, tip {'yes' if b.tip_X_m is not None else 'no'}"
                      + (" (reference)" if b.name == rig.reference else ""))
            for a, b in itertools.combinations(rig.bodies, 2):
                s = sep.separation(a.name, a.markers_X_m, b.name, b.markers_X_m, thr)
                print(f"  {a.name!r} vs {b.name!r}: whole body {s.rms_m * 1e3:.1f} mm, any 3 markers "
                      f"{sep.subset_separation(a.markers_X_m, b.markers_X_m) * 1e3:.1f} mm (alike below "
                      f"{thr * 1e3:.1f} mm)")
        return 0
    if act == "export":
        if not Path(args.out).resolve().parent.is_dir():
            raise CliError(f"--out: folder {Path(args.out).resolve().parent} does not exist")
        if args.db is None:
            if args.name:
                raise CliError("--name needs --db (the rig name in a store)")
            rig = load_rig(args.rig)
            save_rig(rig, args.out)
            print(f"wrote {args.out}")
            return 0
        if args.rig:
            raise CliError("give either --rig FILE or --db DB --name NAME, not both")
        if not args.name:
            raise CliError("export from --db needs --name NAME (see 'oitrack rig list --db DB')")
        with _store(args.db) as store:
            info = store.get_rig(args.name)
            store.export_rig(info.id, args.out, author=args.author)
            n = sum(1 for v in store.history(info.id) if v.active)
        print(f"wrote {args.out}: rig {args.name!r} with {n} active calibration version(s)")
        return 0
    with _store(args.db) as store:
        if act == "import":
            if not Path(args.file).is_file():
                raise CliError(f"no such rig file: {args.file}")
            res = store.import_rig(args.file, args.name, author=args.author, note=args.note)
            if res.created_rig:
                print(f"created rig {res.rig.name!r} (id {res.rig.id}) from {args.file}")
            elif res.versions:
                print(f"rig {res.rig.name!r}: {len(res.versions)} new active version(s): " +
                      ", ".join(f"{v.kind}[{v.index}] #{v.number} (id {v.id})" for v in res.versions))
            else:
                print(f"rig {res.rig.name!r}: nothing changed (the file equals the active rig)")
            return 0
        if act == "list":
            rigs = store.list_rigs()
            if not rigs:
                print("no rigs in the store")
            for r in rigs:
                n = sum(1 for v in store.history(r.id) if v.active)
                print(f"{r.id:4d}  {r.name}  (generation {r.generation}, {n} active version(s))")
            return 0
        if act == "history":
            vs = store.history(args.name, _kind(args.kind), args.index)
            if not vs:
                print(f"rig {args.name!r}: no calibration versions" + (f" of {args.kind}" if args.kind else ""))
            for v in vs:
                print(_version_line(v))
            return 0
        if act == "activate":
            v = store.activate(args.version_id, author=args.author)
            print(f"active: version {v.id}, {v.kind}[{v.index}] #{v.number} of rig id {v.rig_id}")
            return 0
        if act == "diff":
            for d in store.diff(args.a, args.b):
                extra = ""
                if d.get("max_abs_change") is not None:
                    extra = f"max |change| {d['max_abs_change']:.4g}"
                    if d.get("angle_deg") is not None:
                        extra += f", {d['angle_deg']:.4f} deg"
                mark = "*" if d["changed"] else " "
                print(f"{mark} {d['field']}  {extra}\n    {args.a}: {json.dumps(d['old'])}\n    {args.b}: "
                      f"{json.dumps(d['new'])}")
            return 0
    raise CliError(f"unknown rig action {act!r}")
