"""``dtccl``: parse, select the world, run the command, report a user error in one line."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import NoReturn

from dtccl.errors import UserFacingError
from dtccl_cli.common import EXIT_USER_ERROR
from dtccl_cli.parser import build_parser


@contextlib.contextmanager
def _world_selected(world: str | None) -> Iterator[None]:
    """``--world DIR`` as ``$DTCCL_WORLD`` while the command runs: one switch for every
    lookup of a network or route (``dtccl.world.catalogue.user_world``) and for worker processes."""
    import os

    from dtccl.world.catalogue.user_world import WORLD_ENV

    if not world:
        yield
        return
    old = os.environ.get(WORLD_ENV)
    os.environ[WORLD_ENV] = str(Path(world).expanduser().resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(WORLD_ENV, None)
        else:
            os.environ[WORLD_ENV] = old


# What the CLI reports as one ``error:`` line (exit 2) instead of a traceback: every project
# error marked user-facing (``dtccl.errors``: no lookup by name, so an error that moves stays
# caught), and the OS's "no such file" family, whose message names the path.
USER_ERROR_TYPES: tuple[type[BaseException], ...] = (
    UserFacingError,
    FileNotFoundError,
    IsADirectoryError,
    FileExistsError,
    FloatingPointError,  # a NaN / inf loss: the run stops, the last good checkpoint stays
)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command ``argv`` names; its exit status (``EXIT_USER_ERROR`` for a user error,
    reported in one line; any other exception is a bug and keeps its traceback)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command line is a process of its own: let its rollouts reuse freed memory
    # (``dtccl.allocator``: a program's choice, never the library's).
    from dtccl.allocator import keep_freed_memory

    keep_freed_memory()
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        with _world_selected(getattr(args, "world", None)):
            return func(args)
    except BrokenPipeError:
        # The reader went away (`dtccl ... | head`): not an error. Point stdout at /dev/null
        # so that the interpreter's final flush does not raise again.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except USER_ERROR_TYPES as exc:
        msg = str(exc)
        if isinstance(exc, FileNotFoundError) and exc.filename:
            msg = f"{exc.filename}: no such file"
        print(f"error: {msg}", file=sys.stderr)
        return EXIT_USER_ERROR


def run() -> NoReturn:
    """The ``dtccl`` console entry: ``main``, then the exit. A command that opened a Zenoh
    session (``bench link``, ``bench ingest``, the demo) has closed its links by the time
    ``main`` returns, and leaves through ``exit_after_close`` so that no Zenoh thread meets
    the finalizing interpreter (a SIGABRT at exit, see there); any other command exits
    normally. The link module is looked up, not imported: a command that never imported it
    opened no session."""
    code = main()
    link = sys.modules.get("dtccl.protocol.link")
    if link is not None and link.zenoh_was_used():
        link.exit_after_close(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
