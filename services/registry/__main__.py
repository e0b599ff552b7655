"""``python -m services.registry``: migrations and bus tokens from the shell.

python -m services.registry migrate [--wait S]      # upgrade DTCCL_DATABASE_URL to head
python -m services.registry current                 # the revision it is at
python -m services.registry revision -m "add x"     # autogenerate a new migration
python -m services.registry register-bus bus-07     # prints the bus's token, once
python -m services.registry rotate-token bus-07     # a new token; the old one stops

REST tokens of people and tools (``viewer`` reads, ``operator`` also moves aliases), each
create / rotate / revoke audited (actor ``cli``, or ``--actor``):

python -m services.registry token create alice --role viewer [--expires-days 90]
python -m services.registry token rotate alice [--overlap-s 3600]   # the old one then stops
python -m services.registry token revoke alice
python -m services.registry token list                             # JSON, never the secrets
python -m services.registry audit [--limit 50]                     # JSON, newest first
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from services.registry.config import RegistrySettings
from services.registry.models import ROLES

if TYPE_CHECKING:
    from services.registry.repository import Registry


def _url() -> str:
    settings = RegistrySettings()
    url = settings.resolved_database_url()
    if url.startswith("sqlite:///") and settings.database_url is None:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
    return url


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.registry")
    sub = parser.add_subparsers(dest="command", required=True)
    mig = sub.add_parser("migrate", help="upgrade the database to the latest revision")
    mig.add_argument(
        "--wait", type=float, default=0.0, metavar="S",
        help="retry connecting for up to S seconds first (a database still starting)",
    )  # fmt: skip
    sub.add_parser("current", help="print the database's revision")
    rev = sub.add_parser("revision", help="autogenerate a migration from the models")
    rev.add_argument("-m", "--message", required=True)
    for name in ("register-bus", "rotate-token"):
        p = sub.add_parser(name)
        p.add_argument("bus_id")
        if name == "register-bus":
            p.add_argument("--description", default="")
    tokens = sub.add_parser("token", help="REST tokens: create, rotate, revoke, list")
    tsub = tokens.add_subparsers(dest="token_command", required=True)
    create = tsub.add_parser("create", help="a new token; prints its secret, once")
    create.add_argument("name")
    create.add_argument("--role", required=True, choices=ROLES)
    create.add_argument("--expires-days", type=float, default=None, metavar="D")
    rotate = tsub.add_parser("rotate", help="a new secret; prints it, once")
    rotate.add_argument("name")
    rotate.add_argument(
        "--overlap-s", type=float, default=0.0, metavar="S",
        help="the old secret keeps working this long (default 0: it stops now)",
    )  # fmt: skip
    revoke = tsub.add_parser("revoke", help="stop every token of a name for good")
    revoke.add_argument("name")
    tsub.add_parser("list", help="every token (JSON), never the secrets")
    for p in (create, rotate, revoke):
        p.add_argument("--actor", default="cli", help="who, for the audit log")
    audit = sub.add_parser("audit", help="the audit log (JSON), newest first")
    audit.add_argument("--limit", type=int, default=50)
    args = parser.parse_args(argv)

    from services.registry.migrate import (
        alembic_config,
        current_revision,
        upgrade_database,
        wait_for_database,
    )
    from services.registry.repository import Registry

    if args.command == "revision":
        from alembic import command

        # Compare the models against a scratch SQLite database at head, never a real one.
        with tempfile.TemporaryDirectory() as tmp:
            url = f"sqlite:///{Path(tmp) / 'scratch.db'}"
            upgrade_database(url)
            command.revision(alembic_config(url), message=args.message, autogenerate=True)
        return 0
    url = _url()
    if args.command == "migrate" and args.wait > 0:
        wait_for_database(url, args.wait)
    if args.command != "current":
        upgrade_database(url)  # idempotent; a fresh embedded install needs its tables first
    if args.command == "migrate":
        return 0
    registry = Registry(url)
    try:
        if args.command == "current":
            print(current_revision(registry.engine) or "(empty database)")
        elif args.command == "register-bus":
            _, token = registry.register_bus(args.bus_id, description=args.description)
            print(token)
        elif args.command == "rotate-token":
            print(registry.rotate_bus_token(args.bus_id))
        elif args.command == "token":
            return _token(registry, args)
        elif args.command == "audit":
            page = registry.audit_log(limit=args.limit)
            print(json.dumps([_plain(a) for a in page.items], indent=2))
    finally:
        registry.dispose()
    return 0


def _plain(record: Any) -> dict[str, Any]:
    return {k: v.isoformat() if hasattr(v, "isoformat") else v
            for k, v in dataclasses.asdict(record).items()}  # fmt: skip


def _token(registry: Registry, args: argparse.Namespace) -> int:
    """The ``token`` commands; a bad name, role or period is a user error (exit 2)."""
    from services.registry.errors import NotFoundError

    try:
        if args.token_command == "create":
            days = args.expires_days
            _, secret = registry.create_api_token(
                args.name, args.role, actor=args.actor,
                expires_in_s=None if days is None else days * 86400.0,
            )  # fmt: skip
            print(secret)
        elif args.token_command == "rotate":
            _, secret = registry.rotate_api_token(
                args.name, actor=args.actor, overlap_s=args.overlap_s
            )
            print(secret)
        elif args.token_command == "revoke":
            n = registry.revoke_api_token(args.name, actor=args.actor)
            print(f"revoked {n} token(s) of {args.name!r}", file=sys.stderr)
        else:
            print(json.dumps([_plain(t) for t in registry.list_api_tokens()], indent=2))
    except (ValueError, NotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
