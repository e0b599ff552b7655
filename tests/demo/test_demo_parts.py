"""The demo's small parts and the hooks it added, without starting anything."""

from __future__ import annotations

from pathlib import Path

import pytest


def test_config_checks_itself(tmp_path):
    from services.demo.config import DemoConfig, small

    with pytest.raises(ValueError, match=r"DemoConfig\.buses"):
        DemoConfig(buses=0)
    c = small(tmp_path)
    assert c.bus_source == "log" and c.max_minutes is not None
    assert DemoConfig().max_minutes is None  # the demo has no time limit unless asked
    with pytest.raises(ValueError, match=r"DemoConfig\.max_minutes"):
        DemoConfig(max_minutes=0)
    assert [c.route_of(i) for i in range(3)] == ["corridor-main"] * 3
    assert DemoConfig().bus_ids() == ["bus-1", "bus-2", "bus-3"]


def test_pipeline_values_name_the_held_out_folder_and_the_key(tmp_path):
    from services.demo.config import DemoConfig
    from services.demo.loop import pipeline_values
    from services.pipeline.config import PipelineSettings

    values = pipeline_values(DemoConfig(), tmp_path, tmp_path / "keys" / "k.key")
    s = PipelineSettings(**values)
    assert s.holdout_clip_dirs == [str(tmp_path / "heldout")]
    assert not s.auto_train and s.release_key == tmp_path / "keys" / "k.key"
    assert PipelineSettings(holdout_clip_dirs="a, b").holdout_clip_dirs == ["a", "b"]


def test_gate_reads_clip_files_of_the_held_out_folders(tmp_path):
    from services.pipeline.stages.gate import holdout_files

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.mcap").write_bytes(b"")
    (tmp_path / "a" / "notes.txt").write_text("")
    assert [p.name for p in holdout_files([str(tmp_path / "a")])] == ["x.mcap"]
    assert holdout_files([]) == []


def test_hotspots_only_source_cycles_the_route_places():
    from dtccl.generation.generator import route_world
    from edge_agent.settings import EdgeSettings
    from edge_agent.source import SimSource

    assert EdgeSettings().scenes == "route"
    assert EdgeSettings(scenes="hotspots").scenes == "hotspots"
    src = SimSource("bus-1", "corridor-main", seed=3, boot=0, hotspots_only=True)
    places = {p.name for p in route_world("corridor-main")[1].places}
    assert {s.place for s in src.hotspots} == places
    assert SimSource("bus-1", "corridor-main", seed=3, boot=0).hotspots == []


def test_render_names_a_stall():
    from services.demo.loop import render

    text = render({"completed": False, "failure": "budget of 1 min spent", "urls": {}})
    assert "NOT COMPLETED: budget of 1 min spent" in text


def test_no_time_limit_unless_one_is_asked_for():
    from services.demo.loop import time_limit_passed

    assert not time_limit_passed(None, 0.0, 1e9)  # a day, a year: a slow machine waits on
    assert not time_limit_passed(2.0, 100.0, 100.0 + 119.0)
    assert time_limit_passed(2.0, 100.0, 100.0 + 121.0)


def test_a_waiting_stage_says_so_and_the_limit_names_what_it_waited_for(tmp_path, monkeypatch):
    from services.demo import loop
    from services.demo.config import small

    clock = [1000.0]
    monkeypatch.setattr(loop.time, "monotonic", lambda: clock[0])
    said: list[str] = []
    monkeypatch.setattr(loop, "say", lambda t0, msg: said.append(msg))
    tree = loop.Tree(tmp_path / "logs")
    state = loop.DemoState(small(tmp_path, max_minutes=None), tmp_path, 1000.0)
    state.stage = "clips"
    for _ in range(100):  # 100 checks over 100 simulated hours: never stopped
        clock[0] += 3600.0
        state.check(tree, "8 kept, augmented clips (have 4)")
    assert said and all("still waiting for 8 kept" in m for m in said)
    limited = loop.DemoState(small(tmp_path, max_minutes=5.0), tmp_path, clock[0])
    limited.stage = "train"
    clock[0] += 4 * 60.0
    limited.check(tree, "the training run")
    clock[0] += 2 * 60.0
    with pytest.raises(loop.Stalled, match=r"--max-minutes 5 reached while waiting for the "):
        limited.check(tree, "the training run")


def test_phases_come_from_the_timeline():
    from services.demo.loop import phases

    marks = {"started": 10.0, "prep_done": 200.0, "train_requested": 150.0, "trained": 400.0}
    got = phases(marks, end_s=450.0)
    assert got == {"setup": 10.0, "clips": 140.0, "train": 250.0, "gate": 50.0, "heldout": 190.0}


def test_the_held_out_set_is_built_once_and_reused_by_its_inputs(tmp_path):
    from services.demo.heldout_cache import cached_heldout, code_digest, heldout_key

    spec = {"passes": 4, "seed": 1, "kind": "hotspot", "routes": [], "replay_runs": 3}
    code = code_digest()
    key = heldout_key("ab" * 32, spec, code)
    builds: list[Path] = []

    def build(folder):
        builds.append(folder)
        (folder / "c1.mcap").write_bytes(b"clip one")
        return {"scenes": 4, "events": 1, "files": ["c1.mcap"]}

    first = cached_heldout(key, tmp_path / "run1", build, cache_root=tmp_path / "cache")
    again = cached_heldout(key, tmp_path / "run2", build, cache_root=tmp_path / "cache")
    assert len(builds) == 1 and not first["cached"] and again["cached"]
    assert (tmp_path / "run2" / "c1.mcap").read_bytes() == b"clip one"
    # Another seed, other weights or other code: another entry.
    assert heldout_key("ab" * 32, {**spec, "seed": 2}, code) != key
    assert heldout_key("cd" * 32, spec, code) != key
    assert heldout_key("ab" * 32, spec, "0" * 64) != key

    def crash(folder):
        (folder / "half.mcap").write_bytes(b"")
        raise RuntimeError("killed mid-build")

    other = heldout_key("ef" * 32, spec, code)
    with pytest.raises(RuntimeError):
        cached_heldout(other, tmp_path / "run3", crash, cache_root=tmp_path / "cache")
    assert not (tmp_path / "cache" / "demo-heldout" / other).exists()
    assert [p.name for p in (tmp_path / "cache" / "demo-heldout").iterdir()] == [key]
