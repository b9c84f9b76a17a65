"""``oitrack`` command line: one subcommand per module in :mod:`cli`.

Each subcommand module defines ``HELP`` (one line), ``add_arguments(parser)``
and ``run(args) -> int``. Modules keep heavy imports inside ``run`` so that
``oitrack --help`` is fast. Errors are one line on stderr and a non-zero exit,
never a traceback (set ``OITRACK_DEBUG=1`` to see one).
"""
from __future__ import annotations

import argparse
import gc
import importlib
import os
import sys

# (command, module) in the order shown by --help
COMMANDS = [
    ("serve", "cli.serve"),
    ("simulate", "cli.simulate"),
    ("inspect", "cli.inspect_cmd"),
    ("replay", "cli.replay"),
    ("batch", "cli.batch"),
    ("calibrate", "cli.calibrate"),
    ("rig", "cli.rig_cmd"),
    ("token", "cli.token_cmd"),
    ("audit", "cli.audit_cmd"),
]


class CliError(Exception):
    """A user-facing error: printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse default prints usage too)
        sys.stderr.write(f"oitrack: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="oitrack", description="Optical-inertial tracking console (direct RIEKF).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, modname in COMMANDS:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name == modname:
                continue
            raise
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _starts_itself=getattr(mod, "STARTS_ITSELF", False))
    return parser


def started() -> None:
    """The start is over (modules imported, kernels loaded): collect garbage from here on, but never
    walk the objects of the start again (``gc.freeze``). :func:`main` holds the collector off until
    then: the start creates several hundred thousand objects (numba's registries, the kernels) and
    no garbage worth collecting, and each generation-2 pass over them costs tens of ms on a loaded
    machine. A command module that loads something heavy in ``run`` sets ``STARTS_ITSELF = True``
    and calls this when done (:mod:`cli.replay`); for the others :func:`main` calls it before ``run``."""
    if not gc.isenabled():
        gc.enable()
        gc.freeze()


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: the process's). As the process's own entry
    (``argv`` None) it holds the garbage collector off during the start (:func:`started`) and
    freezes it at the end; called with ``argv`` (tests, other programs) it leaves it alone."""
    process = argv is None
    if process:
        gc.disable()  # until started(): the start makes no garbage
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
    except BaseException:  # --help, a usage error (SystemExit)
        started()
        raise
    if not getattr(args, "_starts_itself", False):
        started()
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        sys.stderr.write("oitrack: interrupted\n")
        return 130
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - the edge: one clear line, no traceback
        if os.environ.get("OITRACK_DEBUG"):
            raise
        from rig.io import RigError
        if isinstance(e, (CliError, RigError)):
            sys.stderr.write(f"oitrack: error: {e}\n")
            return 2
        if isinstance(e, FileNotFoundError):
            sys.stderr.write(f"oitrack: error: no such file: {e.filename or e}\n")
            return 2
        if isinstance(e, (IsADirectoryError, PermissionError)):
            sys.stderr.write(f"oitrack: error: {e.strerror}: {e.filename}\n")
            return 2
        if isinstance(e, ValueError):
            sys.stderr.write(f"oitrack: error: {e}\n")
            return 2
        sys.stderr.write(f"oitrack: internal error: {type(e).__name__}: {e} (set OITRACK_DEBUG=1 for a traceback)\n")
        return 1
    finally:
        started()
        if process:  # the process ends and its objects with it: the interpreter's last collection
            gc.freeze()  # would walk every one of them (0.2 s after numba's start, bench.start_time)


if __name__ == "__main__":
    # ``python -m cli.main``: run the imported module's main, so that its CliError is the one
    # the subcommands raise (this file is loaded twice under -m: as __main__ and as cli.main)
    from cli.main import main as _main

    raise SystemExit(_main())
