"""The demo's small parts and the hooks it added, without starting anything."""

from __future__ import annotations

import pytest


def test_config_checks_itself(tmp_path):
    from services.demo.config import DemoConfig, small

    with pytest.raises(ValueError, match=r"DemoConfig\.buses"):
        DemoConfig(buses=0)
    c = small(tmp_path)
    assert c.bus_source == "log" and c.budget_min < 4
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
    from services.pipeline.stages.gate import _holdout_files

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.mcap").write_bytes(b"")
    (tmp_path / "a" / "notes.txt").write_text("")
    assert [p.name for p in _holdout_files([str(tmp_path / "a")])] == ["x.mcap"]
    assert _holdout_files([]) == []


def test_hotspots_only_source_cycles_the_route_places():
    from dtccl.world.generator import route_world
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
