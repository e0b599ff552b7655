"""The learning subcommands: dataset build / info, pretrain, evaluate, bench policy."""

from __future__ import annotations

import json

import pytest

from dtccl_cli import EXIT_USER_ERROR, main


def test_dataset_info_summarises_a_build(tiny_dataset, capsys):
    assert main(["dataset", "info", str(tiny_dataset[0]), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == doc["train_samples"] + doc["val_samples"] > 0
    assert doc["shards"] == doc["shards_planned"]


def test_pretrain_and_evaluate_from_the_command_line(tiny_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["pretrain", "--data", str(tiny_dataset[0]), "--out", str(run), "--epochs", "1"]
    assert main([*args, "--batch-size", "16", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["epochs"][0]["epoch"] == 1 and (run / "best" / "model.safetensors").exists()
    assert doc["command"].startswith("dtccl")
    assert (run / "training.png").stat().st_size > 1000
    # Same run directory again without --resume: refused, nothing replaced.
    before = (run / "best" / "model.safetensors").read_bytes()
    assert main([*args, "--json"]) == EXIT_USER_ERROR
    assert "not empty" in capsys.readouterr().err
    assert (run / "best" / "model.safetensors").read_bytes() == before

    plot = tmp_path / "scores.png"
    argv = ["evaluate", "--policy", str(run / "best"), "--split", "red_light", "--scenarios", "1"]
    argv += ["--route", "corridor-main", "--compare-expert", "--plot", str(plot), "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["planner"] == "learned" and doc["scenarios"] == 1
    assert doc["per_scenario"][0]["kind"] == "red_light"
    assert 0.0 <= doc["mean"]["score"] <= 1.0
    assert doc["expert"]["num_scenarios"] == 1
    assert len(doc["policy_sha256"]) == 64
    assert plot.stat().st_size > 1000


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["dataset", "build", "--out", "{tmp}/d", "--route", "nowhere"], "nowhere"),
        (["dataset", "build", "--out", "{tmp}/d", "--samples", "0"], "samples"),
        (["dataset", "info", "{tmp}/missing"], "dataset.json"),
        (["pretrain", "--data", "{tmp}/missing", "--out", "{tmp}/r"], "dataset.json"),
        (["evaluate", "--policy", "{tmp}/nowhere", "--scenarios", "1"], "nowhere"),
        (["sim", "--planner", "learned", "--policy", "{tmp}/nowhere"], "nowhere"),
    ],
)
def test_learning_user_errors_exit_2_and_name_the_culprit(argv, needle, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and "Traceback" not in err


def test_evaluate_refuses_a_checkpoint_from_other_code(tiny_run, tmp_path, capsys):
    import shutil

    bad = tmp_path / "policy"
    shutil.copytree(tiny_run[0] / "best", bad)
    doc = json.loads((bad / "config.json").read_text())
    doc["model_config"]["d_model_typo"] = 3
    (bad / "config.json").write_text(json.dumps(doc))
    assert main(["evaluate", "--policy", str(bad), "--scenarios", "1"]) == EXIT_USER_ERROR
    assert "d_model_typo" in capsys.readouterr().err
