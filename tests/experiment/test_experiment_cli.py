"""``dtccl experiment ... --quick``: the whole offline experiment end to end at smoke-test
size. It asserts that the pipeline works and reports what it measured, not the figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dtccl_cli import main
from services.trainer.experiment import variants

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_paper_table_quick(tmp_path, capsys):
    from services.trainer.stats import check_per_scene

    out = tmp_path / "pt"
    rc = main(["experiment", "paper-table", "--quick", "--seeds", "2", "--threads", "1",
               "--out", str(out), "--json"])  # fmt: skip
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == json.loads((out / "paper-table.json").read_text())
    assert list(doc["table"]) == [v.name for v in variants(True)]
    for name, row in doc["table"].items():
        for split in ("disengagement", "nominal"):
            if not row["failed"]:
                score = row[split]["score"]["mean"]
                assert 0.0 <= score <= 1.0, (name, split)
        primary = not row["ablation"] or name in ("dtccl w2=0", "dtccl-plus w/o L_CL")
        assert row["seeds"] == (1 if name == "pretrained-il" else 2 if primary else 1), name
    for col in ("Score", "Collisions", "Drivable", "Direction", "TTC", "Comfort", "Speed"):
        assert col in (out / "paper-table.md").read_text()
    for key in ("scores", "losses"):
        assert (out / doc["figures"][key].split("/")[-1]).read_bytes().startswith(PNG)
    for case in doc["figures"]["case_studies"].values():
        assert Path(case["png"]).read_bytes().startswith(PNG)

    # Per-scene outcomes of every run that produced a candidate, on both splits, consistent
    # with the scene lists (check_per_scene raises on any mismatch).
    scenes, runs = check_per_scene(doc, "test")
    check_per_scene(doc, "validation")
    done = {n: r["seeds"] - len(r["failed"]) for n, r in doc["table"].items()}
    assert {n: len(seeds) for n, seeds in runs.items()} == {n: k for n, k in done.items() if k}
    n_test = {split: len(v) for split, v in scenes.items()}
    assert n_test["disengagement"] == doc["data"]["sets"]["disengagement"]["scenarios"]
    for seeds in runs.values():
        for cells in seeds.values():
            for split, n in n_test.items():
                assert len(cells["test"][split]["score"]) == n
    # The table's means are the per-scene scores' means (one seed of pretrained-il).
    base = runs["pretrained-il"]["0"]["test"]["disengagement"]["score"]
    valid = [x for x in base if x is not None]
    table_mean = doc["table"]["pretrained-il"]["disengagement"]["score"]["mean"]
    assert abs(sum(valid) / len(valid) - table_mean) < 1e-9

    # Paired comparisons: the primary endpoints Holm-corrected, forgetting counted.
    paired = doc["paired"]
    primary = [e for e in paired["endpoints"] if e["primary"]]
    assert {(e["a"], e["b"]) for e in primary} >= {("dtccl-plus", "direct-il")}
    assert set(paired["holm"]) == {e["name"] for e in primary}
    for e in paired["endpoints"]:
        lo, hi = e["difference"]["ci"]
        assert lo <= e["difference"]["estimate"] <= hi
    assert "dtccl-plus" in paired["forgetting"]
    assert doc["headline"]["plus_vs_direct_il"] is not None
    assert (out / "paper-table-paired.png").read_bytes().startswith(PNG)
    # Checkpoints were chosen on the validation split, never on the test split.
    assert doc["config"]["select_on"] == "validation"

    # The fine-tuning runs in two worker processes (on the cached data): the same rows.
    rc = main(["experiment", "paper-table", "--quick", "--seeds", "2", "--threads", "1",
               "--jobs", "2", "--work", str(out / "work"), "--no-case-studies",
               "--only", "dtccl-plus", "--only", "direct-il",
               "--out", str(tmp_path / "pt2"), "--json"])  # fmt: skip
    assert rc == 0
    doc2 = json.loads(capsys.readouterr().out)
    for name in ("pretrained-il", "dtccl-plus", "direct-il"):
        assert doc2["table"][name] == doc["table"][name], name
        assert doc2["per_scene"]["runs"][name] == doc["per_scene"]["runs"][name], name


@pytest.mark.slow
def test_continual_quick(tmp_path, capsys):
    out = tmp_path / "ct"
    rc = main(["experiment", "continual", "--quick", "--rounds", "1", "--threads", "1",
               "--out", str(out), "--json"])  # fmt: skip
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["round"] for r in doc["rounds"]] == [0]
    row = doc["rounds"][0]
    assert row["update"]["reason"].startswith(("promoted", "retained", "rejected"))
    assert row["fleet"]["km"] > 0
    assert (out / "continual.png").read_bytes().startswith(PNG)


def test_bad_arguments_are_user_errors(tmp_path, capsys):
    assert main(["experiment", "paper-table", "--seeds", "0", "--out", str(tmp_path)]) == 2
    assert "seeds must be >= 1" in capsys.readouterr().err
    assert main(["experiment", "paper-table", "--jobs", "0", "--out", str(tmp_path)]) == 2
    assert "jobs must be >= 1" in capsys.readouterr().err
    assert main(["experiment", "continual", "--rounds", "0", "--out", str(tmp_path)]) == 2
    assert "rounds must be >= 1" in capsys.readouterr().err
    # A configuration that would choose on the test split is refused before anything runs.
    argv = ["experiment", "paper-table", "--select-on", "test", "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "never on the test split" in err and err.startswith("error:")
    assert not (tmp_path / "x").exists()
