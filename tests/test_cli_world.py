"""The world commands: ``dtccl scenarios check`` counts, per kind, the scenes that hold their
decisive cue (and fails when one does not)."""

from __future__ import annotations

import json
from dataclasses import replace

from dtccl.world.scenes.serialization import load_scenario, save_scenario
from dtccl_cli import main


def test_scenarios_check_counts_the_cues_of_saved_scenes(tmp_path, capsys):
    out = tmp_path / "scen"
    assert main(["scenarios", "generate", "--split", "cut_in", "--scenarios", "1",
                 "--route", "corridor-main", "--out", str(out), "--json"]) == 0  # fmt: skip
    made = json.loads(capsys.readouterr().out)
    assert made["skipped_places"] == []
    (path,) = out.glob("*.scenario.json")
    assert main(["scenarios", "check", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kinds"]["cut_in"] == {"scenes": 1, "with_cue": 1, "without": []}
    assert doc["without_cue"] == 0
    # The same scene without its cut-in car: a hotspot by name only.
    sc = load_scenario(path)
    ids = tuple(a.replace("cut_in-", "traffic-") for a in sc.agents.ids)
    lost = tmp_path / "lost.scenario.json"
    save_scenario(replace(sc, agents=replace(sc.agents, ids=ids)), lost)
    assert main(["scenarios", "check", str(path), str(lost), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["kinds"]["cut_in"]["with_cue"] == 1 and doc["without_cue"] == 1
    assert doc["kinds"]["cut_in"]["without"] == [
        {"scenario_id": sc.id, "reason": "no cut_in agent"}
    ]


def test_metrics_reports_the_bus_rules_beside_the_score(tmp_path, capsys):
    out = tmp_path / "scen"
    assert main(["scenarios", "generate", "--split", "red_light", "--scenarios", "1",
                 "--route", "corridor-main", "--out", str(out), "--with-expert"]) == 0  # fmt: skip
    capsys.readouterr()
    scenario = next(out.glob("*.scenario.json"))
    trajectory = next(out.glob("*.expert.trajectory.json"))
    assert main(["metrics", str(scenario), str(trajectory), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    rules = doc["bus_rules"]
    assert set(rules) == {
        "red_light_compliance",
        "crosswalk_yielding",
        "bus_stop_service",
        "passenger_comfort",
    }
    assert rules["red_light_compliance"] == {
        "value": 1.0,
        "valid": True,
        "details": {"signals": 1, "violations": []},
    }
    assert "red_light_compliance" not in doc["metrics"]  # not part of nuPlan's composite
