"""JSON formats: exact round trips, schema errors with field paths, atomic writes."""

from __future__ import annotations

import copy
import dataclasses
import json
import os

import jsonschema
import numpy as np
import pytest

from dtccl.world.routes.types import SCENARIO_KINDS
from dtccl.world.scenes import serialization as ser
from dtccl.world.scenes.serialization import FormatError
from dtccl.world.scenes.types import AGENT_KIND_NAMES, Scenario


def assert_same(a, b, where: str = "scenario") -> None:
    """Field-by-field equality, exact (atol=0), NaN == NaN, same dtype kind."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), where
        assert a.shape == b.shape, where
        assert a.dtype.kind == b.dtype.kind, (where, a.dtype, b.dtype)
        np.testing.assert_array_equal(a, b, err_msg=where, strict=False)
    else:
        assert a == b and type(a) is type(b), (where, a, b)


def with_infinities(s: Scenario) -> Scenario:
    """A scenario holding NaN (fixture), +inf and -inf in real fields."""
    ref = s.reference
    left = ref.left_clearance.copy()
    left[5] = np.inf  # no limit on the left here
    yield_s = s.behavior.yield_s.copy()
    yield_s[2] = -np.inf
    return dataclasses.replace(
        s,
        reference=dataclasses.replace(ref, left_clearance=left),
        behavior=dataclasses.replace(s.behavior, yield_s=yield_s),
    )


def doc(tiny_scenario) -> dict:
    return json.loads(json.dumps(ser.scenario_to_dict(tiny_scenario)))


def expect_error(d: dict, message: str, source: str = "scenario.json") -> FormatError:
    with pytest.raises(FormatError) as info:
        ser.scenario_from_dict(d, source=source)
    assert str(info.value) == f"{source}: {message}"
    return info.value


# ---- scenario round trips ------------------------------------------------------------------


def test_dict_round_trip_is_exact(tiny_scenario):
    s = with_infinities(tiny_scenario)
    text = json.dumps(ser.scenario_to_dict(s), allow_nan=False)  # strict JSON
    back = ser.scenario_from_dict(json.loads(text))
    assert_same(s, back)
    assert np.isnan(back.agents.xy[1, 0]).all() and not back.agents.valid[1, 0]
    assert back.reference.left_clearance[5] == np.inf and back.behavior.yield_s[2] == -np.inf


def test_file_round_trip_is_exact(tiny_scenario, tmp_path):
    s = with_infinities(tiny_scenario)
    path = ser.save_scenario(s, tmp_path / "scenario.json")
    assert_same(s, ser.load_scenario(path))
    assert os.listdir(tmp_path) == ["scenario.json"]  # no temp file left behind


def test_encoding_choices(tiny_scenario):
    d = ser.scenario_to_dict(with_infinities(tiny_scenario))
    assert d["format_version"] == "dtccl.scenario/1"
    assert d["network"] == "tiny" and d["reference"]["route"] == "tiny_route"
    assert d["agents"]["kind"] == ["vehicle", "pedestrian", "static"]
    assert d["light_states"][0][0] == "green" and d["light_states"][0][-1] == "red"
    assert d["agents"]["xy"][1][0] == [None, None]  # NaN -> null
    assert d["reference"]["left_clearance"][5] == "Infinity"
    assert d["behavior"]["yield_s"][2] == "-Infinity"


def test_empty_agents_round_trip(tiny_scenario):
    a = tiny_scenario.agents
    t = tiny_scenario.num_frames
    empty = dataclasses.replace(
        tiny_scenario,
        agents=dataclasses.replace(
            a,
            ids=(),
            kind=a.kind[:0],
            size=a.size[:0],
            xy=a.xy[:0],
            yaw=a.yaw[:0],
            speed=a.speed[:0],
            valid=a.valid[:0],
        ),
        behavior=empty_behavior(tiny_scenario),
        light_lane_ids=(),
        light_states=np.zeros((0, t), dtype=np.int64),
    )
    empty.validate()
    back = ser.scenario_from_dict(doc(empty))
    assert back.agents.xy.shape == (0, t, 2)
    assert back.light_states.shape == (0, t)
    assert back.behavior.stop_s.shape[0] == 0


def empty_behavior(s: Scenario):
    b = s.behavior
    return dataclasses.replace(
        b,
        path_xy=b.path_xy[:0],
        path_len=b.path_len[:0],
        desired_speed=b.desired_speed[:0],
        reactive=b.reactive[:0],
        stop_s=b.stop_s[:0],
        stop_light=b.stop_light[:0],
        yield_s=b.yield_s[:0],
    )


# ---- schema --------------------------------------------------------------------------------


def test_schemas_are_valid_and_in_sync():
    for name in (ser.SCENARIO_SCHEMA, ser.TRAJECTORY_SCHEMA):
        jsonschema.Draft202012Validator.check_schema(ser.load_schema(name))
    schema = ser.load_schema(ser.SCENARIO_SCHEMA)
    assert tuple(schema["properties"]["kind"]["enum"]) == SCENARIO_KINDS
    assert tuple(schema["$defs"]["agent_kind"]["enum"]) == AGENT_KIND_NAMES
    assert tuple(schema["$defs"]["light_state"]["enum"]) == ser.LIGHT_NAMES
    fields = {f.name for f in dataclasses.fields(Scenario)}
    assert set(schema["required"]) == fields | {"format_version"}


def test_saved_document_validates_against_schema(tiny_scenario):
    schema = ser.load_schema(ser.SCENARIO_SCHEMA)
    jsonschema.validate(doc(with_infinities(tiny_scenario)), schema)


def test_wrong_point_size_names_the_element(tiny_scenario):
    d = doc(tiny_scenario)
    d["agents"]["xy"][2][10] = [1.0, 2.0, 3.0]
    err = expect_error(d, "agents.xy[2][10]: expected 2 numbers, got 3")
    assert err.path == "agents.xy[2][10]" and err.source == "scenario.json"
    assert isinstance(err, ValueError)


def test_wrong_frame_count_names_the_row(tiny_scenario):
    d = doc(tiny_scenario)
    d["agents"]["yaw"][1].pop()
    expect_error(d, "agents.yaw[1]: expected 171 frames, got 170")


def test_wrong_agent_count(tiny_scenario):
    d = doc(tiny_scenario)
    d["behavior"]["desired_speed"].append(3.0)
    expect_error(d, "behavior.desired_speed: expected 3 agents (as agents.ids), got 4")


def test_ragged_paths(tiny_scenario):
    d = doc(tiny_scenario)
    d["behavior"]["path_xy"][1].pop()
    expect_error(d, "behavior.path_xy[1]: expected 281 points (as behavior.path_xy[0]), got 280")


def test_missing_field(tiny_scenario):
    d = doc(tiny_scenario)
    del d["agents"]["speed"]
    expect_error(d, "agents.speed: missing required field")


def test_unexpected_field(tiny_scenario):
    d = doc(tiny_scenario)
    d["reference"]["colour"] = "red"
    expect_error(d, "reference.colour: unexpected field")


def test_wrong_types(tiny_scenario):
    d = doc(tiny_scenario)
    d["seed"] = "7"
    expect_error(d, "seed: expected an integer, got the string '7'")
    d = doc(tiny_scenario)
    d["agents"]["valid"][0][3] = 1
    expect_error(d, "agents.valid[0][3]: expected a boolean, got a number")
    d = doc(tiny_scenario)
    d["agents"]["yaw"][0][4] = "north"
    expect_error(
        d,
        "agents.yaw[0][4]: expected a number, null (NaN), 'Infinity' or '-Infinity', "
        "got the string 'north'",
    )
    d = doc(tiny_scenario)
    d["ego_log"][3][0] = None  # the expert's drive must be finite
    expect_error(d, "ego_log[3][0]: expected a number, got null")


def test_unknown_names(tiny_scenario):
    d = doc(tiny_scenario)
    d["agents"]["kind"][1] = "horse"
    err = expect_error(
        d,
        "agents.kind[1]: expected one of 'vehicle', 'pedestrian', 'bicycle', 'static'; got 'horse'",
    )
    assert err.path == "agents.kind[1]"
    d = doc(tiny_scenario)
    d["kind"] = "parade"
    with pytest.raises(FormatError, match=r"^scenario.json: kind: expected one of 'nominal'"):
        ser.scenario_from_dict(d, source="scenario.json")


def test_index_out_of_range(tiny_scenario):
    d = doc(tiny_scenario)
    d["behavior"]["stop_light"][0][0] = 4
    expect_error(d, "behavior.stop_light[0][0]: expected in [-1, 0], got 4")
    d = doc(tiny_scenario)
    d["reference"]["lane_index"][7] = 2
    expect_error(d, "reference.lane_index[7]: expected in [0, 1], got 2")


def test_format_version(tiny_scenario):
    d = doc(tiny_scenario)
    d["format_version"] = "dtccl.scenario/2"
    expect_error(d, "format_version: expected 'dtccl.scenario/1', got 'dtccl.scenario/2'")
    traj = ser.trajectory_to_dict("x", np.zeros((3, 6)))
    expect_error(traj, "format_version: expected 'dtccl.scenario/1', got 'dtccl.trajectory/1'")
    expect_error([1, 2], "expected a JSON object, got a list of 2")


def test_scenario_validate_runs_after_the_schema(tiny_scenario):
    d = doc(tiny_scenario)
    d["reference"]["s"][3] = d["reference"]["s"][2]
    expect_error(d, "RouteReference.s must be strictly increasing")
    d = doc(tiny_scenario)
    d["agents"]["xy"][0][5] = [None, 0.0]  # NaN at a valid frame
    expect_error(d, "agents.xy holds non-finite values at valid frames")


def test_input_document_is_not_modified(tiny_scenario):
    d = doc(tiny_scenario)
    before = copy.deepcopy(d)
    ser.scenario_from_dict(d)
    assert d == before


# ---- files ---------------------------------------------------------------------------------


def test_truncated_file_names_the_file(tiny_scenario, tmp_path):
    path = ser.save_scenario(tiny_scenario, tmp_path / "scenario.json")
    text = path.read_text()
    for cut in (1, 100, len(text) // 2, len(text) - 3):
        path.write_text(text[:cut])
        with pytest.raises(FormatError) as info:
            ser.load_scenario(path)
        msg = str(info.value)
        assert msg.startswith(f"{path}: invalid JSON at line 1, column "), msg
        assert msg.endswith("(truncated file?)"), msg
        assert info.value.source == str(path)


def test_nan_tokens_are_rejected(tmp_path):
    path = tmp_path / "trajectory.json"
    path.write_text('{"format_version": "dtccl.trajectory/1", "dt": NaN}')
    with pytest.raises(FormatError, match=r"non-standard JSON token NaN; write NaN as null"):
        ser.load_trajectory(path)


def test_not_utf8(tmp_path):
    path = tmp_path / "scenario.json"
    path.write_bytes(b'{"id": "\xff"}')
    with pytest.raises(FormatError, match=r"scenario.json: not UTF-8 text \(byte 8\)"):
        ser.load_scenario(path)


def test_failed_save_leaves_no_file(tiny_scenario, tmp_path, monkeypatch):
    real = ser.scenario_to_dict
    # A value json cannot encode, after enough data that the writer has started to flush.
    monkeypatch.setattr(
        ser, "scenario_to_dict", lambda s: {**real(s), "zzz": [0.5] * 100_000 + [object()]}
    )
    with pytest.raises(TypeError, match="not JSON serializable"):
        ser.save_scenario(tiny_scenario, tmp_path / "new.json")
    assert os.listdir(tmp_path) == []


def test_failed_save_keeps_the_old_file(tiny_scenario, tmp_path, monkeypatch):
    path = ser.save_scenario(tiny_scenario, tmp_path / "scenario.json")
    before = path.read_bytes()
    monkeypatch.setattr(ser, "scenario_to_dict", lambda s: {"a": float("nan")})  # strict JSON
    with pytest.raises(ValueError, match="Out of range float values"):
        ser.save_scenario(tiny_scenario, path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["scenario.json"]


def test_save_refuses_an_invalid_scenario(tiny_scenario, tmp_path):
    bad = dataclasses.replace(tiny_scenario, kind="parade")
    with pytest.raises(ValueError, match="unknown kind"):
        ser.save_scenario(bad, tmp_path / "bad.json")
    assert os.listdir(tmp_path) == []


# ---- trajectories --------------------------------------------------------------------------


def driven(s: Scenario) -> np.ndarray:
    return s.ego_log[s.history_steps :].copy()  # (horizon + 1, 6) from "now"


def test_trajectory_round_trip_is_exact(tiny_scenario, tmp_path):
    states = driven(tiny_scenario)
    states[:, 2] += np.linspace(0, 0.1, len(states))  # non-trivial floats
    path = ser.save_trajectory(tiny_scenario.id, states, tmp_path / "traj.json")
    sid, dt, back = ser.load_trajectory(path, scenario=tiny_scenario)
    assert sid == tiny_scenario.id and dt == 0.1
    assert back.dtype == np.float64 and back.shape == (151, 6)
    np.testing.assert_array_equal(back, states)
    d = json.loads(path.read_text())
    assert set(d) == {"format_version", "scenario_id", "dt", "states"}
    jsonschema.validate(d, ser.load_schema(ser.TRAJECTORY_SCHEMA))


def test_trajectory_checked_against_its_scenario(tiny_scenario, tmp_path):
    s = tiny_scenario
    path = tmp_path / "trajectory.json"
    ser.save_trajectory(s.id, driven(s)[:40], path)
    with pytest.raises(FormatError) as info:
        ser.load_trajectory(path, scenario=s)
    assert str(info.value) == (
        f"{path}: states: expected 151 frames for scenario 'tiny-red_light-0007', got 40"
    )
    assert ser.load_trajectory(path)[2].shape == (40, 6)  # fine without a scenario

    ser.save_trajectory("other", driven(s), path)
    with pytest.raises(FormatError, match="scenario_id: trajectory is for 'other', scenario is"):
        ser.load_trajectory(path, scenario=s)

    ser.save_trajectory(s.id, driven(s), path, dt=0.05)
    with pytest.raises(FormatError, match=r"dt: expected 0.1 s for scenario .*, got 0.05"):
        ser.load_trajectory(path, scenario=s)

    shifted = driven(s)
    shifted[:, 0] += 0.8  # one frame ahead: the usual off-by-one
    ser.save_trajectory(s.id, shifted, path)
    with pytest.raises(FormatError, match=r"states\[0\]: expected the scenario's initial state"):
        ser.load_trajectory(path, scenario=s)


def test_trajectory_bad_input():
    ok = ser.trajectory_to_dict("x", np.zeros((3, 6)))
    bad = copy.deepcopy(ok)
    bad["states"][1] = [0.0] * 5
    with pytest.raises(FormatError, match=r"^t.json: states\[1\]: expected 6 numbers, got 5$"):
        ser.trajectory_from_dict(bad, source="t.json")
    bad = {k: v for k, v in ok.items() if k != "dt"}
    with pytest.raises(FormatError, match=r"^t.json: dt: missing required field$"):
        ser.trajectory_from_dict(bad, source="t.json")
    bad = {**ok, "states": []}
    with pytest.raises(FormatError, match=r"^t.json: states: expected at least 1 states, got 0$"):
        ser.trajectory_from_dict(bad, source="t.json")


def test_trajectory_save_rejects_bad_states(tmp_path):
    states = np.zeros((5, 6))
    states[3, 4] = np.nan
    with pytest.raises(ValueError, match=r"states\[3\]\[4\] is not finite"):
        ser.save_trajectory("x", states, tmp_path / "t.json")
    with pytest.raises(ValueError, match=r"shape \(5, 3\), want \(T >= 1, 6\)"):
        ser.save_trajectory("x", states[:, :3], tmp_path / "t.json")
    assert os.listdir(tmp_path) == []


def test_trajectory_from_python_dict_rejects_nan():
    d = ser.trajectory_to_dict("x", np.zeros((3, 6)))
    d["states"][2][1] = float("nan")  # only a Python-built document can hold one
    with pytest.raises(FormatError, match=r"^t: states\[2\]\[1\]: expected a finite number$"):
        ser.trajectory_from_dict(d, source="t")


def test_valid_documents_take_the_fast_path(tiny_scenario, tmp_path, monkeypatch):
    path = ser.save_scenario(tiny_scenario, tmp_path / "deep" / "er" / "s.json")  # makes dirs

    def no_jsonschema(name):
        raise AssertionError("jsonschema ran on a valid document")

    monkeypatch.setattr(ser, "_validator", no_jsonschema)
    assert_same(tiny_scenario, ser.load_scenario(path))


def test_docs_carry_the_same_schemas_as_the_package():
    from pathlib import Path

    docs = Path(__file__).resolve().parents[2] / "docs" / "schemas"
    for name in ("scenario.schema.json", "trajectory.schema.json"):
        assert json.loads((docs / name).read_text()) == ser.load_schema(name)
