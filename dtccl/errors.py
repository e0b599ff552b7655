"""The root of every error the project raises on purpose (issue 23).

- ``DtcclError``: every project exception derives from it (``tests/test_errors.py`` walks
  every module and checks), so that a caller can tell "ours" from a bug in a library or the
  interpreter with one ``except``. Each keeps its built-in base too (``ValueError``,
  ``KeyError``, ...), so that code catching those goes on working.
- ``UserFacingError``: the marker of an error whose message is written for the person at the
  command line: it names what is wrong (a file, a field, a value, a route) and needs no
  traceback. ``dtccl`` prints such an error as one ``error:`` line and exits 2; anything
  else is a bug and keeps its traceback.
"""

from __future__ import annotations


class DtcclError(Exception):
    """Base of every exception this project defines."""


class UserFacingError(DtcclError):
    """An error whose message is the whole story for a user (the CLI prints it, exit 2)."""


__all__ = ["DtcclError", "UserFacingError"]
