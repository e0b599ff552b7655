"""Lossless numeric arrays inside JSON messages: ``{"dtype", "shape", "data"}``.

``data`` is the array's bytes in C order, little-endian, base64 (RFC 4648, with padding).
JSON numbers cannot hold NaN or infinities and decimal text invites rounding questions; raw
IEEE-754 bytes round-trip every float64 bit for bit (NaN payloads included) at 4/3 of the
binary size. Three dtypes are allowed, named as numpy's ``dtype.str``:

- ``"<f8"`` float64 (states, tracks, plans, arc lengths; NaN marks "none" / invalid)
- ``"<i8"`` int64 (indices, counts)
- ``"|b1"`` bool, one byte each, 0 or 1 (valid masks, flags)
"""

from __future__ import annotations

import base64
import binascii
from typing import Any

import numpy as np

from dtccl.errors import DtcclError

F8, I8, B1 = "<f8", "<i8", "|b1"
DTYPES = {F8: np.dtype("<f8"), I8: np.dtype("<i8"), B1: np.dtype("|b1")}


class ArrayDecodeError(DtcclError, ValueError):
    """An encoded array that is not one this module writes; the message says what is wrong."""


def encode_array(a: Any, dtype: str) -> dict[str, Any]:
    """``a`` as ``{"dtype", "shape", "data"}`` in ``dtype`` (``F8``, ``I8`` or ``B1``).

    Integers and bools are converted only when that is exact (no silent truncation)."""
    want = DTYPES[dtype]
    arr = np.asarray(a)
    if dtype == F8 and arr.dtype.kind not in "fiub":
        raise ValueError(f"cannot store {arr.dtype} as float64")
    if dtype == I8 and arr.dtype.kind not in "iub":
        raise ValueError(f"cannot store {arr.dtype} as int64 exactly")
    if dtype == B1 and arr.dtype.kind != "b":
        raise ValueError(f"cannot store {arr.dtype} as bool")
    if dtype == F8 and arr.dtype.kind == "f" and arr.dtype.itemsize > 8:
        raise ValueError(f"cannot store {arr.dtype} as float64 exactly")
    out = np.ascontiguousarray(arr, dtype=want)
    return {
        "dtype": dtype,
        "shape": [int(n) for n in out.shape],
        "data": base64.b64encode(out.tobytes(order="C")).decode("ascii"),
    }


def decode_array(doc: Any, dtype: str) -> np.ndarray:
    """The array of an encoded ``doc`` that must hold ``dtype``; ``ArrayDecodeError`` if not.

    Returns a writable native-endian copy (not a view on the message bytes)."""
    if not isinstance(doc, dict) or set(doc) != {"dtype", "shape", "data"}:
        raise ArrayDecodeError("expected an encoded array {dtype, shape, data}")
    if doc["dtype"] != dtype:
        raise ArrayDecodeError(f"expected dtype {dtype!r}, got {doc['dtype']!r}")
    shape = doc["shape"]
    if not isinstance(shape, list) or not all(type(n) is int and n >= 0 for n in shape):
        raise ArrayDecodeError(f"shape must be a list of non-negative integers, got {shape!r}")
    if not isinstance(doc["data"], str):
        raise ArrayDecodeError("data must be a base64 string")
    try:
        raw = base64.b64decode(doc["data"], validate=True)
    except (binascii.Error, ValueError) as e:
        raise ArrayDecodeError(f"data is not base64 ({e})") from None
    want = DTYPES[dtype]
    count = int(np.prod(shape, dtype=np.int64))
    if len(raw) != count * want.itemsize:
        raise ArrayDecodeError(
            f"data holds {len(raw)} bytes, shape {tuple(shape)} of {dtype} needs "
            f"{count * want.itemsize}"
        )
    if dtype == B1 and raw and max(raw) > 1:
        raise ArrayDecodeError("bool data holds bytes other than 0 and 1")
    return np.frombuffer(raw, dtype=want).astype(want.newbyteorder("="), copy=True).reshape(shape)
