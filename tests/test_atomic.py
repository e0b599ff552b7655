"""dtccl/atomic.py: the project's one home for atomic writes (JSON both ways, torch files)."""

from __future__ import annotations

import json
import math

import pytest

from dtccl.atomic import torch_save_atomic, write_json_atomic


def test_json_is_indented_for_people_and_compact_and_strict_for_the_world(tmp_path) -> None:
    doc = {"a": [1, 2], "b": "x"}
    write_json_atomic(tmp_path / "metrics.json", doc)
    assert (tmp_path / "metrics.json").read_text() == json.dumps(doc, indent=2) + "\n"
    nested = tmp_path / "new" / "folder" / "scene.json"
    write_json_atomic(nested, doc, compact=True)  # its folder is made
    assert nested.read_text() == '{"a":[1,2],"b":"x"}\n'


def test_a_failed_write_leaves_the_old_file_and_no_temp_file(tmp_path) -> None:
    path = tmp_path / "scene.json"
    write_json_atomic(path, {"ok": 1}, compact=True)
    with pytest.raises(ValueError):
        write_json_atomic(path, {"bad": math.nan}, compact=True)  # no NaN in world files
    assert path.read_text() == '{"ok":1}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["scene.json"]


def test_torch_save_atomic_round_trips(tmp_path) -> None:
    import torch

    torch_save_atomic({"w": torch.arange(3)}, tmp_path / "state.pt")
    assert torch.load(tmp_path / "state.pt")["w"].tolist() == [0, 1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["state.pt"]
