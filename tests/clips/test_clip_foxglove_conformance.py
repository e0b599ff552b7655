"""The Foxglove channels conform to the official JSON schemas (``@foxglove/schemas``).

Foxglove draws a channel by its schema *name*; a third party that validates the messages uses
the official schema *text*. Since ``@foxglove/schemas`` 2.0.0 that text lists every property
as required, so an entity without its empty ``arrows`` (say) is invalid. The official schemas
are vendored, unchanged, in ``tests/data/foxglove-schemas/<version>/`` (README there); every
message of every ``foxglove.*`` channel of the clips written here is validated against them
with ``jsonschema``, and the writer's own copies (stored in every clip) must be those schemas
less their description texts.
"""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from dtccl.clips import write_clip
from dtccl.clips.schemas import schema_doc

OFFICIAL_VERSION = "2.1.0"
OFFICIAL = Path(__file__).parents[1] / "data" / "foxglove-schemas" / OFFICIAL_VERSION
FOXGLOVE_SCHEMAS = ("foxglove.SceneUpdate", "foxglove.PosesInFrame", "foxglove.FrameTransform")
_TEXTS = ("description", "$comment")  # annotations only: they never change what validates


def official_schema(name: str) -> dict[str, Any]:
    path = OFFICIAL / f"{name}.json"
    assert path.is_file(), f"no official schema {name} vendored in {OFFICIAL}"
    return json.loads(path.read_text(encoding="utf-8"))


@cache
def official_validator(name: str) -> jsonschema.protocols.Validator:
    schema = official_schema(name)
    cls = jsonschema.validators.validator_for(schema)  # no $schema: the latest draft, 2020-12
    cls.check_schema(schema)
    return cls(schema)


def without_texts(node: Any, *, field_names: bool = False) -> Any:
    """``node`` without its ``description`` / ``$comment`` keywords; the keys of a
    ``properties`` map are field names, kept whatever they are called."""
    if isinstance(node, dict):
        return {
            k: without_texts(v, field_names=(k == "properties" and not field_names))
            for k, v in node.items()
            if field_names or k not in _TEXTS
        }
    if isinstance(node, list):
        return [without_texts(v) for v in node]
    return node


def foxglove_messages(path: Path) -> list[tuple[str, str, int, Any]]:
    """``(topic, schema name, sequence, document)`` of every message on a ``foxglove.*``
    channel of ``path``, read with the official mcap reader."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            if schema is not None and schema.name.startswith("foxglove."):
                out.append((channel.topic, schema.name, msg.sequence, json.loads(msg.data)))
    return out


def conformance_errors(path: Path, limit: int = 10) -> tuple[int, list[str]]:
    """How many messages of ``path`` break their official schema, and up to ``limit`` of the
    distinct problems (one per topic and message text) as ``topic #seq: field.path: message
    (N times)``."""
    bad = 0
    first: dict[tuple[str, str], str] = {}
    times: dict[tuple[str, str], int] = {}
    for topic, name, seq, doc in foxglove_messages(path):
        errors = list(official_validator(name).iter_errors(doc))
        bad += bool(errors)
        for e in errors:
            key = (topic, e.message)
            where = ".".join(str(p) for p in e.absolute_path) or "(top level)"
            first.setdefault(key, f"{topic} #{seq}: {where}: {e.message}")
            times[key] = times.get(key, 0) + 1
    problems = [f"{text} ({times[key]} times)" for key, text in list(first.items())[:limit]]
    return bad, problems


@pytest.mark.parametrize("clip", ["clip_file", "fleet_clip", "route_only"])
def test_every_foxglove_message_follows_the_official_schema(clip, request, tmp_path):
    if clip == "route_only":
        path = write_clip(request.getfixturevalue("tiny_record"), tmp_path / "tiny.mcap")
    else:
        path = request.getfixturevalue(clip)
    messages = foxglove_messages(path)
    frames = sum(topic == "/objects" for topic, *_ in messages)
    assert frames >= 100 and len(messages) == 1 + 4 * frames  # /map once, 4 channels a frame
    assert {name for _, name, _, _ in messages} == set(FOXGLOVE_SCHEMAS)
    bad, problems = conformance_errors(path)
    assert bad == 0, (
        f"{bad} of {len(messages)} Foxglove messages in {path.name} break the official "
        f"@foxglove/schemas {OFFICIAL_VERSION} schemas, e.g.:\n  " + "\n  ".join(problems)
    )


def test_the_check_refuses_a_missing_or_mistyped_field(clip_file):
    """The check is not vacuous: without an empty primitive array, a line's ``colors`` or a
    timestamp's type, a message from the clip is refused with the missing field named."""
    update = next(doc for topic, _, _, doc in foxglove_messages(clip_file) if topic == "/map")
    validator = official_validator("foxglove.SceneUpdate")
    assert not list(validator.iter_errors(update))
    entity = update["entities"][0]
    for broken, words in [
        ({**entity, "arrows": None}, "None is not of type 'array'"),
        ({k: v for k, v in entity.items() if k != "models"}, "'models' is a required property"),
        (
            {**entity, "lines": [{k: v for k, v in entity["lines"][0].items() if k != "colors"}]},
            "'colors' is a required property",
        ),
        ({**entity, "timestamp": {"sec": 1.5, "nsec": 0}}, "1.5 is not of type 'integer'"),
    ]:
        messages = [e.message for e in validator.iter_errors({**update, "entities": [broken]})]
        assert messages == [words]


def test_shipped_schemas_are_the_official_ones_without_their_texts(clip_file):
    """``dtccl/clips/schemas/foxglove.*.json`` (what every clip stores, in its chunk 0 and its
    summary) is the official schema less descriptions: the same rules, ~11 kB less per file."""
    for name in FOXGLOVE_SCHEMAS:
        assert schema_doc(name) == without_texts(official_schema(name)), (
            f"dtccl/clips/schemas/{name}.json is not @foxglove/schemas {OFFICIAL_VERSION}'s "
            f"{name} without its description texts: regenerate it from {OFFICIAL}"
        )
    with open(clip_file, "rb") as f:
        stored = {s.name: json.loads(s.data) for s in make_reader(f).get_summary().schemas.values()}
    for name in FOXGLOVE_SCHEMAS:
        assert stored[name] == without_texts(official_schema(name)), name


def test_without_texts_keeps_fields_named_like_annotations():
    schema = {
        "description": "x",
        "properties": {"description": {"type": "string", "description": "y"}},
        "required": ["description"],
    }
    assert without_texts(schema) == {
        "properties": {"description": {"type": "string"}},
        "required": ["description"],
    }
