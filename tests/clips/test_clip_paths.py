"""Output paths named after clip ids stay in their folder (issue 18: ``dtccl augment`` wrote
outside ``--out`` for a clip id with ``../``)."""

from __future__ import annotations

import json

import pytest
from clip_files import with_clip_id

from dtccl.paths import UnsafeNameError, child_path
from dtccl_cli import main


@pytest.mark.parametrize("bad", ["", ".", "..", "../x", "a/b", "a\\b", "/etc/passwd", "a\x00b"])
def test_child_path_refuses_names_that_leave_the_folder(tmp_path, bad):
    with pytest.raises(UnsafeNameError, match="cannot name a file in"):
        child_path(tmp_path, bad, ".json")


def test_child_path_keeps_plain_names(tmp_path):
    assert child_path(tmp_path, "bus-07-s00001-f042", ".mcap") == tmp_path / (
        "bus-07-s00001-f042.mcap"
    )
    assert child_path(tmp_path, "a..b") == tmp_path / "a..b"


def test_augment_of_a_clip_whose_id_climbs_out_writes_nothing(clip_file, tmp_path, capsys):
    work = tmp_path / "work"
    work.mkdir()
    bad = with_clip_id(clip_file, work / "bad.mcap", "../../escaped")
    out = work / "out"
    before = sorted(p for p in tmp_path.rglob("*"))
    assert main(["augment", str(bad), "--out", str(out), "--json"]) == 1  # unusable clip
    doc = json.loads(capsys.readouterr().out)
    assert "not a valid id" in json.dumps(doc), doc
    assert doc["shard"] is None and doc["variants"] is None
    assert sorted(p for p in tmp_path.rglob("*")) == before  # nothing written anywhere
