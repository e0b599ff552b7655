"""``dtccl clips inspect | render``: one JSON document, a PNG, clear one-line errors."""

from __future__ import annotations

import json

from dtccl_cli import EXIT_USER_ERROR, main


def test_inspect_json_is_one_document(clip_file, clip_record, capsys):
    assert main(["clips", "inspect", str(clip_file), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["format_version"] == "dtccl.clip/1"
    assert doc["frames"] == doc["declared_frames"] == 131
    assert doc["duration_s"] == 13.0 and doc["takeover_frame"] == 50
    assert doc["status_counts"] == {"cruise": 50, "off": 81}
    assert doc["triggers"] == ["ttc"] and doc["salvaged"] is False and doc["problem"] is None
    assert doc["file_bytes"] == clip_file.stat().st_size
    assert doc["metadata"]["bus_id"] == "bus-07"
    assert doc["metadata"]["policy_version"] == clip_record.metadata.policy_version
    counts = {c["topic"]: c["messages"] for c in doc["channels"]}
    assert counts == {
        "/dtccl/scene": 1,
        "/dtccl/frame": 131,
        "/map": 1,
        "/objects": 131,
        "/plan/planner": 131,
        "/plan/human": 131,
        "/tf": 131,
    }


def test_inspect_text_and_salvage(clip_file, tmp_path, capsys):
    assert main(["clips", "inspect", str(clip_file)]) == 0
    out = capsys.readouterr().out
    assert "takeover  frame 50" in out and "foxglove.SceneUpdate" in out
    cut = tmp_path / "cut.mcap"
    data = clip_file.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.7)])
    assert main(["clips", "inspect", str(cut)]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert err.startswith(f"error: {cut}: truncated after frame") and err.count("\n") == 1
    assert main(["clips", "inspect", str(cut), "--salvage", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["salvaged"] is True and 80 < doc["frames"] < 131


def test_render_writes_a_png(clip_file, tmp_path, capsys):
    out = tmp_path / "takeover.png"
    assert main(["clips", "render", str(clip_file), str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 15_000
    assert "wrote" in capsys.readouterr().err
    assert main(["clips", "render", str(clip_file), str(out), "--frame", "500"]) == EXIT_USER_ERROR
    assert "--frame 500" in capsys.readouterr().err


def test_bad_files_are_user_errors(tmp_path, capsys):
    missing = tmp_path / "nope.mcap"
    assert main(["clips", "inspect", str(missing)]) == EXIT_USER_ERROR
    assert capsys.readouterr().err == f"error: {missing}: no such file\n"
    junk = tmp_path / "junk.mcap"
    junk.write_text("hello")
    assert main(["clips", "render", str(junk), str(tmp_path / "x.png")]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not an MCAP file" in err and "Traceback" not in err
