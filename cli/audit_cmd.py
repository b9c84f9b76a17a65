"""``oitrack audit --db DB``: the audit log, newest first.

Every state-changing request to a console (principal, role, client address, action, target,
outcome), every calibration change and every token change. ``--json`` prints the rows as
JSON; ``--actor`` / ``--action`` filter (an action prefix like ``wizards`` matches
``wizards.accept``).

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import json

from cli.main import CliError

HELP = "the audit log: who did what, from where, with which outcome"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", required=True, metavar="DB")
    p.add_argument("--limit", type=int, default=50, metavar="N", help="newest N rows (default 50)")
    p.add_argument("--actor", metavar="NAME", help="only rows by this principal")
    p.add_argument("--action", metavar="ACTION", help="only this action (or prefix, e.g. wizards)")
    p.add_argument("--json", action="store_true", help="rows as a JSON list")


def run(args: argparse.Namespace) -> int:
    from storage import open_store
    from storage.auth import AuthStore

    if args.limit < 1:
        raise CliError(f"--limit must be at least 1, got {args.limit}")
    with open_store(args.db) as st:  # reading needs no HMAC key: the audit log holds no secret
        rows = AuthStore.audit_rows(st.engine, limit=args.limit, actor=args.actor, action=args.action)
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=2))
        return 0
    for r in rows:
        who = r.actor + (f" ({r.role})" if r.role else "")
        where = f" from {r.client}" if r.client else ""
        what = r.action + (f" {r.target}" if r.target else "")
        if r.version_id is not None:
            what += f" [version {r.version_id}]"
        print(f"{r.id:>6} {r.utc:%Y-%m-%d %H:%M:%S} {who}{where}: {what} -> {r.outcome or 'ok'}")
    return 0
