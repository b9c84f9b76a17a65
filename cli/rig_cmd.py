"""``oitrack rig check|export``: validate a rig file, or write the built-in/any rig out."""
from __future__ import annotations

import argparse

HELP = "validate a rig file (check) or export a rig (export; the built-in thesis rig by default)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="rig_action", metavar="ACTION", required=True)
    c = sub.add_parser("check", help="validate a rig file and print a summary")
    c.add_argument("file")
    e = sub.add_parser("export", help="write a rig file (from --rig, or the built-in default)")
    e.add_argument("--rig", default=None, help="rig file to read (default: built-in thesis rig)")
    e.add_argument("--out", required=True, help="where to write the rig JSON")


def run(args: argparse.Namespace) -> int:
    from rig.io import load_rig, save_rig

    if args.rig_action == "check":
        rig = load_rig(args.file)
        print(f"ok: {rig.name!r}: {len(rig.cameras)} cameras, IMU {rig.imu.rate_hz:g} Hz, "
              f"camera {rig.camera_rate_hz:g} Hz, {len(rig.sensor_units)} sensor unit(s), "
              f"{rig.unit.n_markers} markers")
        return 0
    rig = load_rig(args.rig)
    save_rig(rig, args.out)
    print(f"wrote {args.out}")
    return 0
