"""Content digests of frozen world data: equal digests mean equal content, bit for bit.

``content_digest`` walks dataclasses, tuples, lists, dicts, numpy arrays and scalars and
feeds a sha256 with each value's type, shape and bytes, so that two scenarios built the same
way (the same seed, or the same clip) have the same digest and any changed sample, agent or
light state changes it. Used to recognise a set of scenes that was evaluated before.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Iterable
from typing import Any

import numpy as np


def _feed(h: Any, value: Any) -> None:
    if isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(f"nd:{a.dtype.str}:{a.shape}:".encode())
        if a.dtype == object:  # e.g. string ids kept in an object array
            for item in a.ravel():
                _feed(h, item)
        else:
            h.update(a.tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(f"dc:{type(value).__qualname__}:".encode())
        for f in dataclasses.fields(value):
            h.update(f"{f.name}=".encode())
            _feed(h, getattr(value, f.name))
    elif isinstance(value, (tuple, list)):
        h.update(f"seq:{len(value)}:".encode())
        for item in value:
            _feed(h, item)
    elif isinstance(value, dict):
        h.update(f"map:{len(value)}:".encode())
        for k in sorted(value, key=repr):
            _feed(h, k)
            _feed(h, value[k])
    elif value is None or isinstance(value, (bool, int, float, str, np.generic)):
        # repr keeps every bit of a float and tells 1 from 1.0 from True
        h.update(f"{type(value).__name__}:{value!r};".encode())
    else:
        raise TypeError(f"content_digest: cannot digest a {type(value).__name__}")


def content_digest(value: Any) -> str:
    """Hex sha256 of ``value``'s content (see the module docstring for what it walks)."""
    h = hashlib.sha256()
    _feed(h, value)
    return h.hexdigest()


def set_digest(items: Iterable[Any]) -> str:
    """Digest of an ordered collection (order matters: a set's figures are kept in order)."""
    return content_digest(tuple(items))


__all__ = ["content_digest", "set_digest"]
