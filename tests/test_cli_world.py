"""The world commands: ``dtccl scenarios check`` counts, per kind, the scenes that hold their
decisive cue (and fails when one does not)."""

from __future__ import annotations

import json
from dataclasses import replace

from dtccl.cli import main
from dtccl.world.serialization import load_scenario, save_scenario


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
