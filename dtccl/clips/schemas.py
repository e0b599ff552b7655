"""Channels of a clip file, their schemas (package data in ``schemas/``) and message checks.

Every channel uses message encoding ``json`` and a schema of encoding ``jsonschema``: the
two domain channels carry the clip losslessly (``dtccl.clip.Scene``, ``dtccl.clip.Frame``);
the Foxglove channels carry a picture of it under Foxglove's well-known schema names, which
is what makes Foxglove draw them (the names must match exactly). Their schema files are the
official ``@foxglove/schemas`` 2.1.0 ones without the ``description`` / ``$comment`` texts
(same rules, a smaller file; tests/data/foxglove-schemas/ holds the originals).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

from dtccl.world.scenes.fast_schema import Unsupported, compile_schema

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "dtccl.clip"  # the MCAP metadata record holding ClipMetadata

SCENE_SCHEMA = "dtccl.clip.Scene"
FRAME_SCHEMA = "dtccl.clip.Frame"
SCENE_UPDATE_SCHEMA = "foxglove.SceneUpdate"
POSES_SCHEMA = "foxglove.PosesInFrame"
TRANSFORM_SCHEMA = "foxglove.FrameTransform"

# Foxglove coordinate frames: the fixed map frame and the bus (rear axle, x forward).
MAP_FRAME, BUS_FRAME = "map", "base_link"


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: ``topic``, the schema it carries, and what it is for."""

    topic: str
    schema: str
    description: str


SCENE = ChannelSpec("/dtccl/scene", SCENE_SCHEMA, "the static scene, once (lossless)")
FRAME = ChannelSpec("/dtccl/frame", FRAME_SCHEMA, "one message per 10 Hz frame (lossless)")
MAP = ChannelSpec("/map", SCENE_UPDATE_SCHEMA, "lanes, road edges, crosswalks, route; once")
OBJECTS = ChannelSpec("/objects", SCENE_UPDATE_SCHEMA, "agents and the 12 m bus as cubes")
PLANNER_PLAN = ChannelSpec("/plan/planner", POSES_SCHEMA, "the learned planner's 8 s plan")
HUMAN_PLAN = ChannelSpec("/plan/human", POSES_SCHEMA, "the human's (expert's) 8 s plan")
TF = ChannelSpec("/tf", TRANSFORM_SCHEMA, "map -> base_link (the bus's rear axle)")
CHANNELS = (SCENE, FRAME, MAP, OBJECTS, PLANNER_PLAN, HUMAN_PLAN, TF)  # registration order
DOMAIN_CHANNELS = (SCENE, FRAME)
SCHEMA_NAMES = (
    SCENE_SCHEMA,
    FRAME_SCHEMA,
    SCENE_UPDATE_SCHEMA,
    POSES_SCHEMA,
    TRANSFORM_SCHEMA,
)


@cache
def schema_text(name: str) -> str:
    """The shipped JSON Schema ``name`` (e.g. ``"dtccl.clip.Frame"``) as text."""
    files = resources.files("dtccl.clips").joinpath("schemas", f"{name}.json")
    return files.read_text(encoding="utf-8")


@cache
def schema_doc(name: str) -> dict[str, Any]:
    return json.loads(schema_text(name))


@cache
def schema_bytes(name: str) -> bytes:
    """The schema as stored in a clip: compact JSON (the file's copy needs no indentation)."""
    return json.dumps(schema_doc(name), separators=(",", ":"), ensure_ascii=False).encode()


@cache
def _fast(name: str) -> Callable[[Any], bool] | None:
    try:
        return compile_schema(schema_doc(name))
    except Unsupported:
        return None


@cache
def _reference(name: str):
    import jsonschema

    schema = schema_doc(name)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def schema_error(doc: Any, name: str) -> str | None:
    """``None`` if ``doc`` follows schema ``name``, else the first problem as
    ``"field.path: message"``. The fast checker answers for valid documents; ``jsonschema``
    (the reference) explains the invalid ones."""
    fast = _fast(name)
    if fast is not None and fast(doc):
        return None
    error = next(iter(_reference(name).iter_errors(doc)), None)
    if error is None:
        return None
    where = ".".join(str(p) for p in error.absolute_path) or "(top level)"
    message = error.message if len(error.message) <= 160 else error.message[:157] + "..."
    return f"{where}: {message}"
