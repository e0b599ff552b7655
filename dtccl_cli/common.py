"""What every command group shares: the user-error type and exit status, the one JSON document
a ``--json`` command prints, the ``--world`` option and loading ``--policy``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from dtccl.errors import UserFacingError

EXIT_USER_ERROR = 2


class UserError(UserFacingError):
    """A mistake in what the user asked for; reported without a traceback."""


def emit(args: argparse.Namespace, doc: dict[str, Any], text: str) -> None:
    """``doc`` as one JSON document on stdout under ``--json``, else ``text`` for people."""
    if getattr(args, "json", False):
        json.dump(doc, sys.stdout, indent=2, sort_keys=False, default=json_default)
        sys.stdout.write("\n")
    else:
        print(text)


def json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def add_world_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--world",
        default=None,
        metavar="DIR",
        help="a user world directory (networks and routes added by command; or $DTCCL_WORLD)",
    )


def load_policy(policy: str | None) -> tuple[Any, Path]:
    """The learned planner at ``--policy`` (default: the base policy) and its path; a policy
    that does not load is a user error, not a traceback."""
    from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path

    path = Path(policy) if policy else default_policy_path()
    try:
        return LearnedPlanner.from_checkpoint(path), path
    except Exception as exc:  # whatever the failure: the input is the user's
        raise UserError(f"--policy {str(path)!r} does not load: {exc}") from None
