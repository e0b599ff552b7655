"""``python -m services.registry``: migrations and bus tokens from the shell.

python -m services.registry migrate [--wait S]      # upgrade DTCCL_DATABASE_URL to head
python -m services.registry current                 # the revision it is at
python -m services.registry revision -m "add x"     # autogenerate a new migration
python -m services.registry register-bus bus-07     # prints the bus's token, once
python -m services.registry rotate-token bus-07     # a new token; the old one stops
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from services.registry.config import RegistrySettings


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
    finally:
        registry.dispose()
    return 0


if __name__ == "__main__":
    sys.exit(main())
