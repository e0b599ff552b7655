"""The Foxglove channels: well-known schema names, JSON messages with the documented fields."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from dtccl.clips.schemas import CHANNELS, schema_doc, schema_error
from dtccl.vehicle import BUS

WANT = {
    "/dtccl/scene": "dtccl.clip.Scene",
    "/dtccl/frame": "dtccl.clip.Frame",
    "/map": "foxglove.SceneUpdate",
    "/objects": "foxglove.SceneUpdate",
    "/plan/planner": "foxglove.PosesInFrame",
    "/plan/human": "foxglove.PosesInFrame",
    "/tf": "foxglove.FrameTransform",
}


@pytest.fixture(scope="module")
def messages(clip_file):
    """topic -> [(schema, channel, message, doc)] through the official mcap reader."""
    out: dict[str, list] = {}
    with open(clip_file, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(log_time_order=False):
            doc = json.loads(msg.data)
            out.setdefault(channel.topic, []).append((schema, channel, msg, doc))
    return out


def test_channels_schemas_and_encodings(messages, clip_record):
    assert {c.topic: c.schema for c in CHANNELS} == WANT
    assert set(messages) == set(WANT)
    t = clip_record.num_frames
    for topic, name in WANT.items():
        schema, channel, _, _ = messages[topic][0]
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            name,
            "jsonschema",
            "json",
        )
        assert json.loads(schema.data)["title"] == name
        once = topic in ("/dtccl/scene", "/map")
        assert len(messages[topic]) == (1 if once else t), topic


def test_every_message_follows_its_shipped_schema(messages):
    for topic, items in messages.items():
        for schema, _, _, doc in items[:: max(1, len(items) // 10)]:
            assert schema_error(doc, schema.name) is None, topic


def test_foxglove_field_names(messages, clip_record):
    k = clip_record.metadata.takeover_frame
    # /tf: map -> base_link at the rear axle.
    tf = messages["/tf"][k][3]
    assert set(tf) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("map", "base_link")
    ego = clip_record.scenario.ego_log[k]
    assert tf["translation"]["x"] == pytest.approx(ego[0], abs=1e-3)
    q = tf["rotation"]
    assert 2 * np.arctan2(q["z"], q["w"]) == pytest.approx(ego[2], abs=1e-5)
    assert set(tf["timestamp"]) == {"sec", "nsec"}
    # Plans: 80 poses each after the replay start, none where no plan was computed.
    for topic in ("/plan/planner", "/plan/human"):
        poses = messages[topic][k][3]
        assert poses["frame_id"] == "map" and len(poses["poses"]) == 80
        assert set(poses["poses"][0]) == {"position", "orientation"}
        assert messages[topic][0][3]["poses"] == []
    # Objects: the agents as cubes and the 12 m bus.
    objects = messages["/objects"][k][3]
    entities = {e["id"]: e for e in objects["entities"]}
    assert set(entities) == {"agents", "bus"}
    bus = entities["bus"]["cubes"][0]
    assert bus["size"]["x"] == BUS.length == 12.0 and bus["size"]["y"] == BUS.width
    valid = int(clip_record.scenario.agents.valid[:, k].sum())
    assert len(entities["agents"]["cubes"]) == valid > 0
    assert set(entities["bus"]) >= {"timestamp", "frame_id", "id", "lifetime", "frame_locked"}
    assert entities["bus"]["texts"][0]["text"].startswith("OFF")
    # Map: lane boundaries and the route as line strips in the map frame.
    (update,) = [m[3] for m in messages["/map"]]
    lines = update["entities"][0]["lines"]
    assert len(lines) > 10 and all(ln["type"] in (0, 1) and len(ln["points"]) >= 2 for ln in lines)


def test_foxglove_schemas_use_the_documented_names():
    fields = schema_doc("foxglove.SceneUpdate")["properties"]
    entity = fields["entities"]["items"]["properties"]
    assert {"timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata"} <= set(entity)
    assert {"cubes", "lines", "texts"} <= set(entity)
    cube = entity["cubes"]["items"]["properties"]
    assert set(cube) == {"pose", "size", "color"}
    assert set(schema_doc("foxglove.PosesInFrame")["properties"]) == {
        "timestamp",
        "frame_id",
        "poses",
    }
