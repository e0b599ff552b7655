"""``dtccl bench ingest`` end to end on two real clips: every path stores every clip once."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.timeout(120)


def test_bench_ingest_cli_prints_one_json_document(clip_files, capsys) -> None:
    from dtccl_cli import main

    (path,) = clip_files("bus-07", 1)
    argv = ["bench", "ingest", "--json", "--per-bus", "2", "--repeats", "1",
            "--clip-file", str(path)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["clips"] == 2 and doc["database"] == "sqlite"
    for way in ("direct", "zenoh", "rest"):
        run = doc[way]
        assert (run["rows"], run["objects"], run["enqueued"]) == (2, 2, 2), way
        assert doc[f"{way}_clips_per_s"] > 0
    assert doc["zenoh"]["acks"] == {"stored": 2}
    assert doc["rest"]["http_status"] == {"201": 2}
