"""The fleet's id rule, one for every id a clip, a key expression or a file name carries: 1-128
of ``A-Z a-z 0-9 . _ -``, starting with a letter or digit. An id is a single Zenoh key chunk
(no ``/``, no wildcard or reserved character, so it can never widen a subscription) and a safe
file name (no ``..`` prefix, nothing outside ASCII). The clip format and the fleet link both
check it here; each raises its own error."""

from __future__ import annotations

import re

ID_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}"
_ID = re.compile(ID_PATTERN)

ID_RULE = "1-128 of A-Z a-z 0-9 . _ -, starting with a letter or digit"


def is_valid_id(value: object) -> bool:
    """Whether ``value`` is a string that follows the id rule."""
    return isinstance(value, str) and _ID.fullmatch(value) is not None


def id_problem(value: object, what: str) -> str | None:
    """``None`` for a valid id, else the message naming ``what`` and the value."""
    if is_valid_id(value):
        return None
    return f"{what} {value!r} is not a valid id ({ID_RULE})"
