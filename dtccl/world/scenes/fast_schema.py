"""A fast yes/no JSON Schema check for the small keyword subset the dtccl schemas use.

``jsonschema`` spends 20-40 µs per array element; a scenario holds 10^4-10^5 numbers, so
loading one would take seconds. ``compile_schema`` turns a schema into a predicate that
checks whole lists of scalars at C speed (``set(map(type, items))``) and answers only "valid
or not". Callers run it first and fall back to ``jsonschema`` (the reference, and the source of
error messages) when it says no. A schema using any keyword outside ``SUPPORTED`` raises
``Unsupported`` at compile time, so the fallback is always correct, only slower; the tests
check the two agree on many broken documents.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Callable, Mapping
from typing import Any

from dtccl.errors import DtcclError

Predicate = Callable[[Any], bool]

SUPPORTED = frozenset(
    {
        "$ref",
        "type",
        "const",
        "enum",
        "pattern",
        "minLength",
        "maxLength",
        "minimum",
        "maximum",
        "exclusiveMinimum",
        "exclusiveMaximum",
        "items",
        "minItems",
        "maxItems",
        "properties",
        "required",
        "additionalProperties",
    }
)
ANNOTATIONS = frozenset(
    {"$schema", "$id", "$defs", "$comment", "title", "description", "default", "examples"}
)
_PY_TYPES: dict[str, tuple[type, ...]] = {
    "number": (int, float),
    "integer": (int, float),  # 1.0 is an integer in JSON Schema
    "string": (str,),
    "boolean": (bool,),
    "null": (type(None),),
    "array": (list,),
    "object": (dict,),
}
_NUMERIC = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")


class Unsupported(DtcclError, ValueError):
    """The schema uses a keyword (or a ``$ref``) this checker does not implement."""


def compile_schema(schema: Mapping[str, Any]) -> Predicate:
    """A predicate ``instance -> bool`` equivalent to validating against ``schema``."""
    return _Compiler(schema.get("$defs", {})).compile(schema)


def _equal(a: Any, b: Any) -> bool:
    """JSON equality: booleans differ from numbers (``True != 1``)."""
    return a == b and (type(a) is bool) == (type(b) is bool)


def _equals(c: Any) -> Predicate:
    return lambda x: _equal(x, c)


def _one_of(values: tuple[Any, ...]) -> Predicate:
    return lambda x: any(_equal(x, v) for v in values)


def _length(ok: Callable[[int, Any], bool], n: Any) -> Predicate:
    """A string's length against ``n`` (non-strings pass)."""
    return lambda x: type(x) is not str or ok(len(x), n)


def _bound(op: Callable[[Any, Any], bool], b: Any) -> Predicate:
    """A number against the bound ``b`` (non-numbers pass)."""
    return lambda x: type(x) not in (int, float) or op(x, b)


class _Compiler:
    def __init__(self, defs: Mapping[str, Any]) -> None:
        self.defs = defs
        self.done: dict[str, tuple[Predicate, Callable[[list], bool]]] = {}

    def compile(self, schema: Any) -> Predicate:
        return self._compile(schema)[0]

    def _compile(self, schema: Any) -> tuple[Predicate, Callable[[list], bool]]:
        """(check one value, check every value of a list)."""
        if schema is True or schema == {}:
            return (lambda x: True), (lambda xs: True)
        if schema is False:
            return (lambda x: False), (lambda xs: not xs)
        unknown = set(schema) - SUPPORTED - ANNOTATIONS
        if unknown:
            raise Unsupported(f"keywords {sorted(unknown)}")
        if "$ref" in schema:
            return self._ref(schema)
        types = schema.get("type")
        names = [types] if isinstance(types, str) else list(types or _PY_TYPES)
        allowed = frozenset(t for n in names for t in _PY_TYPES[n])
        value_checks = self._value_checks(schema, names)

        def one(x: Any) -> bool:
            return type(x) in allowed and all(c(x) for c in value_checks)

        # Types whose values the keywords above never look at: a list of only those passes on
        # its type set alone, the common case (a list of plain numbers).
        free = set(allowed)
        if "enum" in schema or "const" in schema:
            free.clear()
        if {"pattern", "minLength", "maxLength"} & set(schema):
            free.discard(str)
        if any(k in schema for k in _NUMERIC):
            free -= {int, float}
        if "integer" in names and "number" not in names:
            free.discard(float)
        if {list, dict} & allowed:
            free -= {list, dict}

        def many(xs: list) -> bool:
            kinds = set(map(type, xs))
            return kinds <= free or all(map(one, xs))

        return one, many

    def _ref(self, schema: Mapping[str, Any]) -> tuple[Predicate, Callable[[list], bool]]:
        ref = schema["$ref"]
        if set(schema) - ANNOTATIONS != {"$ref"} or not ref.startswith("#/$defs/"):
            raise Unsupported(f"$ref {ref!r} with siblings or outside #/$defs/")
        name = ref.removeprefix("#/$defs/")
        if name not in self.done:
            if name not in self.defs:
                raise Unsupported(f"$ref {ref!r}: no such definition")
            self.done[name] = (lambda x: False, lambda xs: False)  # no recursive schemas
            self.done[name] = self._compile(self.defs[name])
        return self.done[name]

    def _value_checks(self, s: Mapping[str, Any], names: list[str]) -> list[Predicate]:
        checks: list[Predicate] = []
        if "const" in s:
            checks.append(_equals(s["const"]))
        if "enum" in s:
            checks.append(_one_of(tuple(s["enum"])))
        if "integer" in names and "number" not in names:
            checks.append(lambda x: type(x) is not float or x.is_integer())
        if "pattern" in s:
            rx = re.compile(s["pattern"])
            checks.append(lambda x: type(x) is not str or rx.search(x) is not None)
        for key, ok in (("minLength", operator.ge), ("maxLength", operator.le)):
            if key in s:
                checks.append(_length(ok, s[key]))
        num_ops = {
            "minimum": operator.ge,
            "maximum": operator.le,
            "exclusiveMinimum": operator.gt,
            "exclusiveMaximum": operator.lt,
        }
        for key, op in num_ops.items():
            if key in s:
                checks.append(_bound(op, s[key]))
        if "items" in s or "minItems" in s or "maxItems" in s:
            checks.append(self._array_check(s))
        if "properties" in s or "required" in s or "additionalProperties" in s:
            checks.append(self._object_check(s))
        return checks

    def _array_check(self, s: Mapping[str, Any]) -> Predicate:
        lo, hi = s.get("minItems", 0), s.get("maxItems")
        many = self._compile(s["items"])[1] if "items" in s else (lambda xs: True)

        def check(x: Any) -> bool:
            if type(x) is not list:
                return True
            return lo <= len(x) and (hi is None or len(x) <= hi) and many(x)

        return check

    def _object_check(self, s: Mapping[str, Any]) -> Predicate:
        props = {k: self.compile(v) for k, v in s.get("properties", {}).items()}
        required = tuple(s.get("required", ()))
        extra = s.get("additionalProperties", True)
        extra_ok = None if extra is False else self.compile(extra)

        def check(x: Any) -> bool:
            if type(x) is not dict:
                return True
            if any(k not in x for k in required):
                return False
            for k, v in x.items():
                p = props.get(k)
                if p is not None:
                    if not p(v):
                        return False
                elif extra_ok is None or not extra_ok(v):
                    return False
            return True

        return check
