"""The ``dtccl`` command line: one entry point, one subcommand per job.

Every subcommand that computes figures takes ``--json`` and then prints exactly one JSON
document on stdout; progress bars and logs go to stderr. User errors (bad files, unknown
names) print one line ``error: ...`` on stderr and exit with status 2, without a traceback.

An entry point above the services (docs/ARCHITECTURE.md): one module per command group, each
with its ``add_parsers``; ``parser.build_parser`` puts them together and ``main`` runs one.
"""

from dtccl_cli.common import EXIT_USER_ERROR, UserError
from dtccl_cli.entry import main, run

__all__ = ["EXIT_USER_ERROR", "UserError", "main", "run"]
