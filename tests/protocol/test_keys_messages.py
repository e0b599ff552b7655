"""Key expressions and message schemas: built, parsed, refused with a reason."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dtccl.protocol import PROTOCOL_VERSION, keys
from dtccl.protocol.keys import KeyExprError
from dtccl.protocol.messages import (
    BusStatus,
    ClipAck,
    ClipHeader,
    MessageError,
    UpdateReport,
    decode,
    encode,
)

SHA = "ab" * 32


def test_keys_are_built_and_parsed_back() -> None:
    k = keys.clip_key("bus-007", "bus-007-b0001-s00004-f125")
    assert k == "dtccl/fleet/bus-007/clips/bus-007-b0001-s00004-f125"
    assert keys.parse_fleet_key(k, "clips") == ("bus-007", "bus-007-b0001-s00004-f125")
    assert keys.parse_fleet_key(keys.ack_key("b", "c"), "acks") == ("b", "c")
    assert keys.parse_bus_key(keys.status_key("bus-1"), "status") == "bus-1"
    assert keys.updates_key("bus-1") == "dtccl/fleet/bus-1/updates"
    assert keys.alive_key("bus-1") == "dtccl/fleet/bus-1/alive"
    assert keys.parse_bus_key(keys.alive_key("bus-1"), "alive") == "bus-1"
    assert keys.announce_key("ebus-12m") == "dtccl/models/ebus-12m/announce"
    assert keys.latest_key("ebus-12m") == "dtccl/models/ebus-12m/latest"
    a = keys.artifact_key("ebus-12m", "base-policy", "1.2.0", 3)
    assert a == "dtccl/models/ebus-12m/base-policy/1.2.0/artifact/3"
    assert keys.parse_artifact_key(a) == ("ebus-12m", "base-policy", "1.2.0", 3)
    assert keys.key_matches(keys.ALL_CLIPS, k)
    assert keys.key_matches(keys.acks_of("bus-007"), keys.ack_key("bus-007", "x"))
    assert not keys.key_matches(keys.acks_of("bus-007"), keys.ack_key("bus-008", "x"))
    assert keys.key_matches("dtccl/**", k) and keys.key_matches("dtccl/fleet/**/c", "dtccl/fleet/c")
    piece = keys.artifact_key("ebus-12m", "m", "1", 0)
    assert keys.key_matches(keys.artifacts_of("ebus-12m"), piece)
    assert not keys.key_matches(keys.artifacts_of("tram"), piece)


@pytest.mark.parametrize(
    "bad",
    [
        "dtccl/models/ebus-12m/m/1/artifact",  # no piece
        "dtccl/models/ebus-12m/m/1/artifact/-1",
        "dtccl/models/ebus-12m/m/1/artifact/01",  # one piece, one spelling
        "dtccl/models/ebus-12m/m/1/artifact/1e3",
        "dtccl/models/ebus-12m/m/1/artifact/*",
        "dtccl/models/ebus-12m/m/1/manifest/0",
        "dtccl/fleet/ebus-12m/m/1/artifact/0",
        "dtccl/models/ebus-12m/*/1/artifact/0",
    ],
)
def test_only_a_piece_of_one_release_parses_as_an_artifact_key(bad: str) -> None:
    with pytest.raises(keys.KeyExprError):
        keys.parse_artifact_key(bad)
    with pytest.raises(keys.KeyExprError, match="index"):
        keys.artifact_key("ebus-12m", "m", "1", -1)


@pytest.mark.parametrize(
    "bad", ["", "a/b", "*", "**", "a*", "$x", "-lead", "a?b", "a#b", "x" * 129]
)
def test_an_id_that_could_widen_a_key_is_refused(bad: str) -> None:
    with pytest.raises(KeyExprError, match="bus id"):
        keys.clip_key(bad, "c")


@pytest.mark.parametrize(
    ("key", "kind"),
    [
        ("dtccl/fleet/b/clips", "clips"),
        ("dtccl/fleet/b/acks/c", "clips"),
        ("x/fleet/b/clips/c", "clips"),
    ],
)
def test_a_key_of_another_shape_is_refused(key: str, kind: str) -> None:
    with pytest.raises(KeyExprError, match="is not"):
        keys.parse_fleet_key(key, kind)


def test_messages_round_trip_with_a_protocol_version() -> None:
    h = ClipHeader(bus_id="bus-1", clip_id="c-1", sha256=SHA, length=10, attempt=2)
    assert decode(ClipHeader, encode(h)) == h
    assert json.loads(encode(h))["protocol"] == PROTOCOL_VERSION
    ack = ClipAck(bus_id="bus-1", clip_id="c-1", status="stored", sha256=SHA)
    assert decode(ClipAck, encode(ack)) == ack
    s = BusStatus(
        bus_id="bus-1", route="r", time_ns=1, uptime_s=0.5, policy_version="p@x", model="m",
        model_version="0", release_counter=0, km=1.5, takeovers=2, events=1, spool_depth=3,
        spool_bytes=10, clips_acked=4, clips_dropped=0, malformed=0,
    )  # fmt: skip
    assert decode(BusStatus, encode(s)) == s
    r = UpdateReport(
        bus_id="b", model="m", version="1", release_counter=1, outcome="rejected",
        reason="expired", time_ns=0,
    )  # fmt: skip
    assert decode(UpdateReport, encode(r)) == r


def _header(**changes) -> bytes:
    doc = {"bus_id": "b", "clip_id": "c", "sha256": "a" * 64, "length": 1, **changes}
    return json.dumps(doc).encode()


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (None, "no bytes"),
        (b"\xff\xfe", "not JSON"),
        (b"{not json", "not JSON"),
        (b"[1, 2]", "expected a JSON object"),
        (_header(protocol=2), "protocol version 2"),
        (_header(sha256="xyz"), "sha256"),
        (_header(bus_id="b/x"), "bus_id"),
        (_header(length=0), "length"),
        (_header(x=1), "x: Extra"),
    ],
)
def test_malformed_bytes_raise_a_message_error_naming_the_problem(data, match: str) -> None:
    with pytest.raises(MessageError, match=match) as info:
        decode(ClipHeader, data)
    assert str(info.value).startswith("ClipHeader")


def _status(**changes) -> bytes:
    doc = {
        "bus_id": "bus-07", "route": "corridor-main", "time_ns": 1, "uptime_s": 60.0,
        "policy_version": "planner@0123456789ab", "model": "planner", "model_version": "2",
        "release_counter": 2, "km": 12.5, "takeovers": 1, "events": 3, "spool_depth": 0,
        "spool_bytes": 0, "clips_acked": 3, "clips_dropped": 0, "malformed": 0, **changes,
    }  # fmt: skip
    return json.dumps(doc).encode()


def test_a_valid_status_decodes() -> None:
    status = decode(BusStatus, _status())
    assert status.km == 12.5
    with pytest.raises(ValueError, match="finite"):  # built in code, not only decoded
        status.model_validate({**status.model_dump(), "km": float("inf")})


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (_status().replace(b'"km": 12.5', b'"km": Infinity'), "Infinity is not a JSON number"),
        (_status().replace(b'"km": 12.5', b'"km": NaN'), "NaN is not a JSON number"),
        (_status().replace(b'"uptime_s": 60.0', b'"uptime_s": -Infinity'), "-Infinity"),
        # a number too large for a float: JSON's reader makes it inf, the field refuses it
        (_status().replace(b'"km": 12.5', b'"km": 1e400'), "km: Input should be a finite number"),
        (_status(km=-1.0), "km: Input should be greater than or equal to 0"),
        (_status(takeovers=-1), "takeovers"),
        (_status(time_ns=-5), "time_ns"),
        (_status(model_version="999x"), "version '999x' is not N"),
        (_status(model_version="planner@999"), "model_version"),
        (_status(model="plan ner"), "model 'plan ner' is not a valid id"),
        (_status(policy_version="<script>"), "policy_version"),
        (_status(route="r" * 129), "route"),
    ],
)
def test_a_status_with_a_bad_figure_or_version_is_refused(data, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        decode(BusStatus, data)


def test_the_published_schemas_are_the_models_and_validate_real_messages() -> None:
    """docs/schemas/clip-{header,ack}.schema.json are what the models generate (regenerate
    with ``python -m dtccl.protocol.schemas``) and accept / refuse what decode does."""
    from pathlib import Path

    import jsonschema

    from dtccl.protocol.messages import json_schemas
    from dtccl.protocol.schemas import render

    docs = Path(__file__).resolve().parents[2] / "docs" / "schemas"
    schemas = json_schemas()
    assert set(schemas) == {"clip-header.schema.json", "clip-ack.schema.json"}
    for name, schema in schemas.items():
        assert (docs / name).read_text(encoding="utf-8") == render(schema), name
        jsonschema.Draft202012Validator.check_schema(schema)
    header = jsonschema.Draft202012Validator(schemas["clip-header.schema.json"])
    ack = jsonschema.Draft202012Validator(schemas["clip-ack.schema.json"])
    h = ClipHeader(bus_id="bus-1", clip_id="c-1", sha256=SHA, length=10)
    header.validate(json.loads(encode(h)))
    ack.validate(json.loads(encode(ClipAck(bus_id="b", clip_id="c", status="stored", sha256=SHA))))
    for bad in (_header(sha256="xyz"), _header(x=1), _header(length=0), _header(bus_id="b/x")):
        assert not header.is_valid(json.loads(bad))
        with pytest.raises(MessageError):
            decode(ClipHeader, bad)
    assert not ack.is_valid({"bus_id": "b", "clip_id": "c", "status": "lost"})


def test_the_protocol_package_does_not_import_torch() -> None:
    code = (
        "import sys\n"
        "import dtccl.protocol.keys, dtccl.protocol.messages, dtccl.protocol.manifest\n"
        "import dtccl.protocol.release, dtccl.protocol.artifact, dtccl.protocol.link\n"
        "import dtccl.protocol.router, dtccl.protocol.receiver, dtccl.protocol.publisher\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# --- each refusal names what it refused (mutation testing: docs/TESTING.md) ------------------

BAD = "a/b"  # an id that would widen a key


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: keys.clip_key(BAD, "c"), "bus id"),
        (lambda: keys.clip_key("b", BAD), "clip id"),
        (lambda: keys.ack_key(BAD, "c"), "bus id"),
        (lambda: keys.ack_key("b", BAD), "clip id"),
        (lambda: keys.status_key(BAD), "bus id"),
        (lambda: keys.updates_key(BAD), "bus id"),
        (lambda: keys.alive_key(BAD), "bus id"),
        (lambda: keys.acks_of(BAD), "bus id"),
        (lambda: keys.announce_key(BAD), "vehicle class"),
        (lambda: keys.latest_key(BAD), "vehicle class"),
        (lambda: keys.artifacts_of(BAD), "vehicle class"),
        (lambda: keys.artifact_key(BAD, "m", "1", 0), "vehicle class"),
        (lambda: keys.artifact_key("c", BAD, "1", 0), "model"),
        (lambda: keys.artifact_key("c", "m", BAD, 0), "version"),
        (lambda: keys.parse_artifact_key("dtccl/models/$c/m/1/artifact/0"), "vehicle class"),
        (lambda: keys.parse_artifact_key("dtccl/models/c/$m/1/artifact/0"), "model"),
        (lambda: keys.parse_artifact_key("dtccl/models/c/m/$v/artifact/0"), "version"),
        (lambda: keys.parse_fleet_key("dtccl/fleet/$b/clips/c", "clips"), "bus id"),
        (lambda: keys.parse_fleet_key("dtccl/fleet/b/clips/$c", "clips"), "clips id"),
        (lambda: keys.parse_bus_key("dtccl/fleet/$b/status", "status"), "bus id"),
    ],
)
def test_a_bad_id_is_refused_by_the_name_of_its_field(build, field: str) -> None:
    with pytest.raises(KeyExprError) as info:
        build()
    assert str(info.value).startswith(f"{field} "), str(info.value)


@pytest.mark.parametrize("index", [True, False, -1, 1.0, "0"])
def test_an_artifact_index_is_a_plain_integer_from_zero(index) -> None:
    with pytest.raises(KeyExprError, match=f"got {index!r}"):
        keys.artifact_key("c", "m", "1", index)
    assert keys.artifact_key("c", "m", "1", 0).endswith("/artifact/0")


@pytest.mark.parametrize(
    ("chunk", "index"), [("0", 0), ("7", 7), ("10", 10), ("9" * 9, 999_999_999)]
)
def test_an_artifact_chunk_index_of_up_to_nine_digits_parses(chunk: str, index: int) -> None:
    assert keys.parse_artifact_key(f"dtccl/models/c/m/1/artifact/{chunk}")[3] == index


@pytest.mark.parametrize("chunk", ["00", "01", "1" * 10])
def test_a_chunk_index_with_a_leading_zero_or_ten_digits_is_refused(chunk: str) -> None:
    key = f"dtccl/models/c/m/1/artifact/{chunk}"
    with pytest.raises(KeyExprError, match=f"chunk index '{chunk}' is not a decimal number"):
        keys.parse_artifact_key(key)


def test_a_key_of_another_shape_is_refused_naming_the_key_and_the_shape() -> None:
    bad = "dtccl/models/c/m/1/manifest/0"
    with pytest.raises(KeyExprError, match=r"'dtccl/models/c/m/1/manifest/0' is not dtccl/models/"):
        keys.parse_artifact_key(bad)
    with pytest.raises(
        KeyExprError, match=r"key 'x/fleet/b/clips/c' is not dtccl/fleet/\{bus_id\}/clips/\{id\}"
    ):
        keys.parse_fleet_key("x/fleet/b/clips/c", "clips")
    with pytest.raises(
        KeyExprError, match=r"key 'dtccl/fleet/b' is not dtccl/fleet/\{bus_id\}/status"
    ):
        keys.parse_bus_key("dtccl/fleet/b", "status")


@pytest.mark.parametrize(
    "key",
    [
        "dtccl/fleet/b/status/x",  # one chunk too many
        "x/fleet/b/status",  # another root, the right kind
        "dtccl/x/b/status",
        "dtccl/fleet/b/alive",  # the right root, another kind
    ],
)
def test_a_bus_key_needs_its_root_its_length_and_its_kind(key: str) -> None:
    with pytest.raises(KeyExprError):
        keys.parse_bus_key(key, "status")


@pytest.mark.parametrize(
    "key",
    ["x/fleet/b/clips/c", "dtccl/x/b/clips/c", "dtccl/fleet/b/acks/c", "dtccl/fleet/b/clips/c/d"],
)
def test_a_fleet_key_needs_its_root_its_length_and_its_kind(key: str) -> None:
    with pytest.raises(KeyExprError):
        keys.parse_fleet_key(key, "clips")


@pytest.mark.parametrize(
    ("pattern", "key", "matches"),
    [
        ("a/**/b", "a/b", True),  # ** is zero chunks too
        ("a/**/b", "a/x/y/b", True),
        ("a/**/b", "a/x/c", False),  # what follows ** must still match
        ("a/**", "a", True),
        ("a/b", "a", False),  # a pattern longer than the key
        ("a/*", "a", False),
        ("a", "a/b", False),  # a key longer than the pattern
        ("*/b", "a/b", True),
    ],
)
def test_key_matching_follows_zenoh_wildcards(pattern: str, key: str, matches: bool) -> None:
    assert keys.key_matches(pattern, key) is matches
