"""The fast schema check agrees with jsonschema (the reference) on many broken documents."""

from __future__ import annotations

import copy
import dataclasses
import json
import random

import jsonschema
import numpy as np
import pytest

from dtccl.world.scenes import serialization as ser
from dtccl.world.scenes.fast_schema import Unsupported, compile_schema

VALUES = [
    None,
    True,
    False,
    0,
    1,
    -1,
    1.0,
    1.5,
    -2.5,
    "",
    "x",
    "Infinity",
    "-Infinity",
    "green",
    "vehicle",
    "dtccl.scenario/1",
    [],
    [1.0, 2.0],
    [1.0, 2.0, 3.0],
    {},
    {"a": 1},
]


def shrink(node, n: int = 6):
    """Every list cut to ``n`` items: still schema-valid (no minItems > 6), fast to check."""
    if isinstance(node, list):
        return [shrink(v, n) for v in node[:n]]
    if isinstance(node, dict):
        return {k: shrink(v, n) for k, v in node.items()}
    return node


def locations(node, path=()):
    yield path
    if isinstance(node, list):
        for i, v in enumerate(node):
            yield from locations(v, (*path, i))
    elif isinstance(node, dict):
        for k, v in node.items():
            yield from locations(v, (*path, k))


def mutate(doc, rng: random.Random):
    d = copy.deepcopy(doc)
    path = rng.choice(list(locations(d))[1:])
    parent = d
    for key in path[:-1]:
        parent = parent[key]
    key, op = path[-1], rng.random()
    if op < 0.6:
        parent[key] = copy.deepcopy(rng.choice(VALUES))
    elif op < 0.8:
        del parent[key]
    elif isinstance(parent, dict):
        parent["extra"] = 1
    else:
        parent.append(copy.deepcopy(parent[key]))
    return d


@pytest.mark.parametrize(
    ("name", "make"),
    [
        (ser.SCENARIO_SCHEMA, "scenario"),
        (ser.TRAJECTORY_SCHEMA, "trajectory"),
    ],
)
def test_fast_check_agrees_with_jsonschema(name, make, tiny_scenario):
    if make == "scenario":
        ref = tiny_scenario.reference
        left = ref.left_clearance.copy()
        left[1] = np.inf  # strings in real arrays take the per-item path
        ref = dataclasses.replace(ref, left_clearance=left)
        base = shrink(ser.scenario_to_dict(dataclasses.replace(tiny_scenario, reference=ref)))
    else:
        base = shrink(ser.trajectory_to_dict("x", tiny_scenario.ego_log[20:]))
    base = json.loads(json.dumps(base))
    fast = compile_schema(ser.load_schema(name))
    reference = jsonschema.Draft202012Validator(ser.load_schema(name))
    assert fast(base) and reference.is_valid(base)
    rng = random.Random(0)
    verdicts = set()
    for _ in range(250):
        d = mutate(base, rng)
        want = reference.is_valid(d)
        assert fast(d) == want, json.dumps(d)[:300]
        verdicts.add(want)
    assert verdicts == {True, False}  # the mutations hit both sides


@pytest.mark.parametrize(
    ("schema", "good", "bad"),
    [
        ({"type": "number"}, [0, 1.5, -3], [True, None, "1"]),
        ({"type": "integer", "minimum": -1}, [-1, 3, 2.0], [2.5, -2, False]),
        ({"enum": [1, "a"]}, [1, 1.0, "a"], [True, "b", None]),
        ({"const": False}, [False], [0, None]),
        ({"type": "string", "minLength": 1, "pattern": "^a"}, ["a", "ab"], ["", "ba", 1]),
        (
            {"type": ["number", "null", "string"], "pattern": "^-?Infinity$"},
            [None, 1, "Infinity"],
            ["inf", [], True],
        ),
        (
            {"type": "array", "minItems": 1, "maxItems": 2, "items": {"type": "boolean"}},
            [[True], [True, False]],
            [[], [True] * 3, [1], {}],
        ),
        (
            {
                "type": "object",
                "required": ["a"],
                "additionalProperties": False,
                "properties": {"a": {"type": "number", "exclusiveMinimum": 0}},
            },
            [{"a": 1}],
            [{}, {"a": 0}, {"a": 1, "b": 2}, []],
        ),
    ],
)
def test_keywords(schema, good, bad):
    fast = compile_schema(schema)
    reference = jsonschema.Draft202012Validator(schema)
    for x in good:
        assert fast(x) and reference.is_valid(x), x
    for x in bad:
        assert not fast(x) and not reference.is_valid(x), x


def test_unsupported_keywords_fall_back_to_jsonschema(tiny_scenario, monkeypatch):
    with pytest.raises(Unsupported, match="oneOf"):
        compile_schema({"oneOf": [{"type": "number"}]})
    with pytest.raises(Unsupported, match="outside"):
        compile_schema({"$ref": "other.json#/x"})
    monkeypatch.setattr(ser, "_fast_check", lambda name: None)
    d = json.loads(json.dumps(ser.scenario_to_dict(tiny_scenario)))
    ser.scenario_from_dict(d)
    d["agents"]["xy"][0][0] = [1.0]
    with pytest.raises(ser.FormatError, match=r"agents.xy\[0\]\[0\]: expected 2 numbers, got 1"):
        ser.scenario_from_dict(d)
