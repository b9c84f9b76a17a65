"""``oitrack token ...``: API tokens of the console (stored only as HMACs in ``--db``).

::

    oitrack token create --db DB --role ROLE --name NAME [--expires DAYS] [--label TEXT]
        prints one line, the token (the only time it is shown); a new NAME is created with ROLE,
        an existing one keeps its role (--role may be omitted)
    oitrack token list --db DB [--all] [--json]      tokens (never their secrets)
    oitrack token revoke --db DB ID                  one token
    oitrack token revoke --db DB --name NAME         every token of NAME (browser sessions too)

Roles: viewer < operator < calibrator < admin. API clients send ``Authorization: Bearer TOKEN``
(REST and websocket handshakes); a browser signs in with it on ``/login``. Each change is an
audit row by ``<os user> (cli)``.

Lazy imports (deliberate, start time): the heavy modules are imported in ``run``, because ``oitrack
--help`` imports every command module.
"""
from __future__ import annotations

import argparse
import json
import sys

from cli.main import CliError

HELP = "API tokens of the console: create, list, revoke"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="token_action", metavar="ACTION", required=True)
    c = sub.add_parser("create", help="create a token; prints it (only time it is shown)")
    c.add_argument("--db", required=True, metavar="DB")
    c.add_argument("--name", required=True, metavar="NAME", help="principal (person or program)")
    c.add_argument("--role", choices=("viewer", "operator", "calibrator", "admin"),
                   help="role of a new principal (an existing one keeps its role)")
    c.add_argument("--expires", type=float, metavar="DAYS", help="lifetime in days (default: until revoked)")
    c.add_argument("--label", default="", help="what the token is for")
    _key(c)
    ls = sub.add_parser("list", help="tokens (never their secrets)")
    ls.add_argument("--db", required=True, metavar="DB")
    ls.add_argument("--all", action="store_true", help="include revoked and expired tokens, and sessions")
    ls.add_argument("--json", action="store_true")
    _key(ls)
    r = sub.add_parser("revoke", help="revoke a token by id, or every token of --name")
    r.add_argument("--db", required=True, metavar="DB")
    r.add_argument("id", nargs="?", type=int, metavar="ID")
    r.add_argument("--name", metavar="NAME", help="revoke every token of this principal")
    _key(r)


def _key(p: argparse.ArgumentParser) -> None:
    p.add_argument("--auth-key-file", metavar="FILE", help="HMAC key of the tokens (default: DB.auth-key)")


def cli_actor() -> str:
    from server.auth import _os_user

    return f"{_os_user()} (cli)"


def open_store(args):
    from storage.auth import open_auth_store

    return open_auth_store(args.db, args.auth_key_file)


def run(args: argparse.Namespace) -> int:
    with open_store(args) as st:
        if args.token_action == "create":
            if args.expires is not None and not args.expires > 0:
                raise CliError(f"--expires must be a positive number of days, got {args.expires:g}")
            secret, _ = st.create_token(args.name, args.role, kind="api", label=args.label, by=cli_actor(),
                                        expires_s=args.expires * 86400.0 if args.expires else None)
            print(secret)
            return 0
        if args.token_action == "list":
            kinds = ("api", "session", "login") if args.all else ("api",)
            items = st.list_tokens(kinds=kinds, include_invalid=args.all)
            if args.json:
                print(json.dumps([dict(t.to_dict(), valid=t.valid) for t in items], indent=2))
                return 0
            print(f"{'id':>4}  {'principal':<20} {'role':<10} {'kind':<7} {'expires (UTC)':<16} {'last used':<16} "
                  "state  label")
            for t in items:
                state = "valid" if t.valid else ("revoked" if t.revoked_utc else "used" if t.used_utc else "expired")
                fmt = lambda d: d.strftime("%Y-%m-%d %H:%M") if d else "-"  # noqa: E731
                print(f"{t.id:>4}  {t.principal:<20} {t.role:<10} {t.kind:<7} {fmt(t.expires_utc):<16} "
                      f"{fmt(t.last_used_utc):<16} {state:<6} {t.label}")
            return 0
        if args.token_action == "revoke":
            if (args.id is None) == (args.name is None):
                raise CliError("give a token ID or --name NAME (not both)")
            if args.id is not None:
                t = st.revoke(args.id, cli_actor())
                print(f"revoked token {t.id} of {t.principal} ({t.role})")
            else:
                ids = st.revoke_principal(args.name, cli_actor())
                print(f"revoked {len(ids)} token(s) of {args.name}" + (f": {', '.join(map(str, ids))}" if ids else ""))
            print("a running console refuses them at once; open websockets close within 5 s", file=sys.stderr)
            return 0
    raise CliError(f"unknown action {args.token_action!r}")
