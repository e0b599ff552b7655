"""The spool: durable before sending, removed only when told, recovered after a crash,
capped with a clear policy."""

from __future__ import annotations

import pytest
from link_testing import sha

from edge_agent.spool import Spool, SpoolFull


def _put(spool: Spool, clip_id: str, n: int = 100) -> list[str]:
    data = clip_id.encode().ljust(n, b".")
    return spool.put(clip_id, data, sha(data), "p@1")


def test_put_list_read_remove_and_survive_a_restart(tmp_path) -> None:
    s = Spool(tmp_path, 10_000)
    for i in range(3):
        _put(s, f"c{i}")
    assert [e.clip_id for e in s.entries()] == ["c0", "c1", "c2"]
    assert (s.depth, s.bytes) == (3, 300)
    assert s.read("c1").startswith(b"c1")
    assert s.remove("c1") and not s.remove("c1")
    again = Spool(tmp_path, 10_000)  # a restart
    assert [e.clip_id for e in again.entries()] == ["c0", "c2"]
    assert again.get("c2").policy_version == "p@1"
    _put(again, "c3")
    assert again.entries()[-1].seq > again.entries()[0].seq
    with pytest.raises(ValueError, match="already spooled"):
        _put(again, "c0")


def test_a_crash_mid_write_leaves_no_half_clip(tmp_path) -> None:
    s = Spool(tmp_path, 10_000)
    _put(s, "good")
    (tmp_path / ".x.mcap.123.tmp").write_bytes(b"half")  # died while writing
    (tmp_path / "orphan.mcap").write_bytes(b"no json: never committed")
    (tmp_path / "broken.json").write_text("{")
    (tmp_path / "short.mcap").write_bytes(b"ab")
    (tmp_path / "short.json").write_text(
        '{"clip_id": "short", "seq": 9, "length": 5, "sha256": "x", "policy_version": ""}'
    )
    again = Spool(tmp_path, 10_000)
    assert [e.clip_id for e in again.entries()] == ["good"]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != ".boot") == [
        "good.json",
        "good.mcap",
    ]


def test_drop_oldest_keeps_the_newest_clips(tmp_path) -> None:
    s = Spool(tmp_path, 350, "drop_oldest")
    for i in range(3):
        _put(s, f"c{i}")
    assert _put(s, "c3") == ["c0"]
    assert _put(s, "c4", 200) == ["c1", "c2"]
    assert [e.clip_id for e in s.entries()] == ["c3", "c4"] and s.dropped == 3
    with pytest.raises(SpoolFull, match="exceeds the spool cap"):
        _put(s, "huge", 351)


def test_reject_new_keeps_the_queue(tmp_path) -> None:
    s = Spool(tmp_path, 250, "reject_new")
    _put(s, "c0"), _put(s, "c1")
    with pytest.raises(SpoolFull, match=r"spool full .* clip c2 refused"):
        _put(s, "c2")
    assert [e.clip_id for e in s.entries()] == ["c0", "c1"] and s.dropped == 1


def test_bad_settings_are_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="max_bytes"):
        Spool(tmp_path, 0)
    with pytest.raises(ValueError, match="drop_oldest or reject_new"):
        Spool(tmp_path, 10, "drop_newest")


def test_removal_is_atomic_then_the_files_go_in_the_background(tmp_path) -> None:
    s = Spool(tmp_path, 10_000)
    _put(s, "c0"), _put(s, "c1")
    s.remove("c0")
    assert [e.clip_id for e in Spool(tmp_path, 10_000).entries()] == ["c1"]  # at once
    s.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c1.json", "c1.mcap"]
    (tmp_path / ".c1.gone").write_text("{}")  # a crash between the rename and the unlink
    Spool(tmp_path, 10_000)
    assert not (tmp_path / ".c1.gone").exists()


def test_a_restart_keeps_the_order_of_arrival_and_the_byte_count(tmp_path) -> None:
    s = Spool(tmp_path, 100_000)
    ids = [f"{chr(ord('z') - i)}-{i:02d}" for i in range(20)]  # names sort the other way
    for i, clip_id in enumerate(ids):
        _put(s, clip_id, 100 + i)
    s.remove(ids[3])
    s.close()
    again = Spool(tmp_path, 100_000)
    kept = [c for c in ids if c != ids[3]]
    assert [e.clip_id for e in again.entries()] == kept
    assert again.bytes == sum(100 + i for i, c in enumerate(ids) if c != ids[3])
    capped = Spool(tmp_path, again.bytes + 50, "drop_oldest")  # a smaller cap after the restart
    assert _put(capped, "new", 151) == kept[:2]  # 151 needs 101 bytes freed: 100 + 101
    assert capped.bytes == sum(e.length for e in capped.entries())
