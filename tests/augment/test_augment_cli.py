"""``dtccl augment CLIP`` and ``dtccl bench augment``: one JSON document, a picture, a shard."""

from __future__ import annotations

import json

from dtccl_cli import main


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_augment_renders_and_prints_one_json_document(fleet_clips, tmp_path, capsys) -> None:
    clip = fleet_clips[0][0]
    png = tmp_path / "triplet.png"
    code, out, err = run(
        capsys, "augment", str(clip), "--render", str(png), "--json", "--out", str(tmp_path / "o")
    )
    assert code == 0, err
    doc = json.loads(out)  # exactly one document on stdout
    assert doc["usable"] is True and doc["verdict"] == "usable"
    assert doc["triplets"] and {"anchor", "positive", "negative"} <= set(doc["triplets"][0])
    assert doc["render"] == str(png) and png.stat().st_size > 10_000
    from PIL import Image

    with Image.open(png) as img:
        assert img.width == 3 * img.height  # anchor | positive | negative
    from services.augment.triplets import read_shard

    shard = read_shard(doc["shard"])
    assert len(shard) == len(doc["triplets"])
    assert len(list((tmp_path / "o" / doc["clip_id"]).glob("*.json"))) == 3 * len(shard)


def test_augment_text_and_unusable_verdicts(fleet_clips, tmp_path, capsys) -> None:
    code, out, _ = run(capsys, "augment", str(fleet_clips[0][1]), "--seed", "3")
    assert code == 0 and "usable, " in out and "frame" in out
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a clip")
    code, out, _ = run(capsys, "augment", str(junk), "--json")
    doc = json.loads(out)
    assert code == 1 and doc["usable"] is False
    assert doc["verdict"].startswith("unusable: unreadable clip:")
    code, _, err = run(capsys, "augment", str(junk), "--render", str(tmp_path / "x.png"))
    assert code == 1 and "nothing to render" in err and not (tmp_path / "x.png").exists()


def test_bench_augment_reports_triplets_per_second(fleet_clips, capsys) -> None:
    from pathlib import Path

    folder = Path(fleet_clips[0][0]).parents[1]
    code, out, _ = run(capsys, "bench", "augment", "--clips", str(folder), "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["benchmark"] == "augment" and not doc["clips_made_by_drive"]
    assert doc["clips"] == len(fleet_clips[0]) and doc["triplets_per_s"] > 0
    assert doc["triplets_per_clip"] > 0 and doc["machine"]["cpus"] >= 1
