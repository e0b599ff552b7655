"""``dtccl experiment ... --quick``: the whole offline experiment end to end at smoke-test
size. It asserts that the pipeline works and reports what it measured, not the figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dtccl.cli import main
from services.trainer.experiment import variants

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_paper_table_quick(tmp_path, capsys):
    out = tmp_path / "pt"
    rc = main(["experiment", "paper-table", "--quick", "--seeds", "1", "--threads", "1",
               "--out", str(out), "--json"])  # fmt: skip
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc == json.loads((out / "paper-table.json").read_text())
    assert list(doc["table"]) == [v.name for v in variants(True)]
    assert doc["data"]["sets"]["disengagement"]["scenarios"] >= 1
    for name, row in doc["table"].items():
        for split in ("disengagement", "nominal"):
            if not row["failed"]:
                score = row[split]["score"]["mean"]
                assert 0.0 <= score <= 1.0, (name, split)
        assert row["seeds"] == 1
    for col in ("Score", "Collisions", "Drivable", "Direction", "TTC", "Comfort", "Speed"):
        assert col in (out / "paper-table.md").read_text()
    for key in ("scores", "losses"):
        assert (out / doc["figures"][key].split("/")[-1]).read_bytes().startswith(PNG)
    for case in doc["figures"]["case_studies"].values():
        assert Path(case["png"]).read_bytes().startswith(PNG)
    assert set(doc["headline"]) >= {"dtccl_vs_pretrained_pct", "dtccl_vs_direct_il_pct"}

    # The fine-tuning runs in two worker processes (on the cached data): the same table.
    rc = main(["experiment", "paper-table", "--quick", "--seeds", "1", "--threads", "1",
               "--jobs", "2", "--work", str(out / "work"), "--no-case-studies",
               "--out", str(tmp_path / "pt2"), "--json"])  # fmt: skip
    assert rc == 0
    doc2 = json.loads(capsys.readouterr().out)
    assert doc2["table"] == doc["table"] and doc2["headline"] == doc["headline"]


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
