"""Registry operations on SQLite and PostgreSQL: buses and tokens, clip dedupe, verdicts,
lineage, aliases and the promotion log. Each failed operation leaves nothing behind."""

from __future__ import annotations

import pytest
from registry_setup import add_versions, new_clip

from services.registry import AuthError, ConflictError, NotFoundError


def test_bus_tokens(registry):
    bus, token = registry.register_bus("bus-07", description="line 7")
    assert bus.id == "bus-07" and not bus.disabled and len(token) >= 40
    assert registry.authenticate_bus("bus-07", token).id == "bus-07"
    with pytest.raises(AuthError, match="bad token for bus 'bus-07'"):
        registry.authenticate_bus("bus-07", token + "x")
    with pytest.raises(AuthError, match="unknown bus 'bus-99'"):
        registry.authenticate_bus("bus-99", token)
    with pytest.raises(ConflictError, match="registered already"):
        registry.register_bus("bus-07")
    with pytest.raises(ValueError, match="bus id"):
        registry.register_bus("bus/07")
    new = registry.rotate_bus_token("bus-07")
    with pytest.raises(AuthError):
        registry.authenticate_bus("bus-07", token)
    registry.set_bus_disabled("bus-07", True)
    with pytest.raises(AuthError, match="disabled") as err:
        registry.authenticate_bus("bus-07", new)
    assert err.value.forbidden


def test_fleet_reports(registry):
    registry.register_bus("bus-02")
    registry.register_bus("bus-01")
    registry.record_bus_report("bus-02", running_version="planner@3")
    fleet = registry.list_buses()
    assert [b.id for b in fleet] == ["bus-01", "bus-02"]
    assert fleet[1].running_version == "planner@3" and fleet[1].last_seen_at is not None
    assert fleet[1].last_seen_at.tzinfo is not None
    with pytest.raises(NotFoundError):
        registry.record_bus_report("bus-09", running_version="x")


def test_clip_dedupe(registry):
    registry.register_bus("bus-07")
    first = registry.add_clip(new_clip(1))
    assert first.created and first.clip.verdict is None and first.clip.enqueued_at is None
    again = registry.add_clip(new_clip(1))
    assert not again.created and again.clip == first.clip
    with pytest.raises(ConflictError, match="stored already with other content"):
        registry.add_clip(new_clip(1, sha="f" * 64))
    with pytest.raises(NotFoundError, match="unknown bus 'bus-08'"):
        registry.add_clip(new_clip(2, bus_id="bus-08"))
    assert registry.list_clips().total == 1
    assert registry.find_clip_by_sha256(f"{1:064x}").id == first.clip.id
    assert registry.find_clip_by_sha256("e" * 64) is None


def test_a_resend_committed_between_the_two_lookups_is_the_same_clip(registry, db_url):
    """Two ingest replicas take the same clip: the other commits it after this one's lookup
    by sha256 found nothing and before its lookup by id. Not a conflict: the same bytes.
    (Seen in CI on PostgreSQL, whose READ COMMITTED gives each statement a fresh snapshot.
    SQLite's writers take the database lock first, so the window does not exist there.)"""
    if not db_url.startswith("postgresql"):
        pytest.skip("SQLite serialises writers: the interleaving cannot happen")
    from sqlalchemy import event

    from services.registry import Registry

    registry.register_bus("bus-07")
    other = Registry(db_url)
    fired: list[str] = []

    def commit_the_other_copy(conn, cursor, statement, *args):
        if not fired and "sha256" in statement and statement.lstrip().upper().startswith("SELECT"):
            fired.append(statement)
            other.add_clip(new_clip(1))  # its own connection and transaction, committed

    event.listen(registry.engine, "after_cursor_execute", commit_the_other_copy)
    try:
        result = registry.add_clip(new_clip(1))
    finally:
        event.remove(registry.engine, "after_cursor_execute", commit_the_other_copy)
        other.dispose()
    assert fired, "the lookup by sha256 never ran"
    assert not result.created
    assert result.clip.sha256 == new_clip(1).sha256
    assert registry.list_clips().total == 1


def test_verdicts_and_clip_queries(registry):
    registry.register_bus("bus-07")
    registry.register_bus("bus-08")
    for n in range(4):
        registry.add_clip(new_clip(n, bus_id="bus-07" if n < 3 else "bus-08"))
    ids = [new_clip(n, bus_id="bus-07" if n < 3 else "bus-08").id for n in range(4)]
    registry.record_verdict(
        clip_id=ids[0],
        verdict="kept",
        reasons={"collision": 3, "ttc": 2},
        failures=4,
        runs=5,
        detail="planner failed in 4 of 5 replays",
        policy_version="base-0.1.0",
    )
    registry.record_verdict(
        clip_id=ids[1],
        verdict="casual",
        reasons={},
        failures=0,
        runs=5,
        detail="-",
        policy_version="base-0.1.0",
    )
    # a retried task replaces, not duplicates
    registry.record_verdict(
        clip_id=ids[1],
        verdict="unusable",
        reasons={},
        failures=0,
        runs=0,
        detail="why",
        policy_version="base-0.1.0",
    )
    clip = registry.get_clip(ids[0])
    assert clip.verdict.verdict == "kept" and clip.verdict.reasons == {"collision": 3, "ttc": 2}
    assert registry.get_clip(ids[1]).verdict.verdict == "unusable"
    assert {c.id for c in registry.list_clips(verdict="pending").items} == {ids[2], ids[3]}
    assert [c.id for c in registry.list_clips(verdict="kept").items] == [ids[0]]
    assert [c.id for c in registry.list_clips(bus_id="bus-08").items] == [ids[3]]
    page = registry.list_clips(limit=2, offset=1)
    assert page.total == 4 and len(page.items) == 2
    with pytest.raises(ValueError, match="verdict must be one of"):
        registry.record_verdict(
            clip_id=ids[0],
            verdict="maybe",
            reasons={},
            failures=0,
            runs=0,
            detail="",
            policy_version="x",
        )
    with pytest.raises(NotFoundError, match="no clip"):
        registry.get_clip("nope")
    with pytest.raises(ValueError, match="limit"):
        registry.list_clips(limit=0)


def test_replay_verdict_record(registry):
    from services.augment.replay_filter import ReplayVerdict

    registry.register_bus("bus-07")
    clip = registry.add_clip(new_clip(5)).clip
    v = ReplayVerdict(clip.id, "kept", (("drivable_area", 4),), 4, 5, "planner failed ...")
    entry = registry.record_replay_verdict(v, policy_version="base-0.1.0")
    assert entry.reasons == {"drivable_area": 4} and entry.failures == 4


def test_enqueue_bookkeeping(registry):
    registry.register_bus("bus-07")
    a, b = (registry.add_clip(new_clip(n)).clip for n in (1, 2))
    registry.mark_enqueued(a.id)
    assert [c.id for c in registry.clips_to_enqueue()] == [b.id]
    assert registry.get_clip(a.id).enqueued_at is not None


def test_versions_lineage_and_runs(registry):
    registry.register_bus("bus-07")
    clips = [registry.add_clip(new_clip(n)).clip.id for n in range(3)]
    v1, v2 = add_versions(registry, 2)
    assert (v1.version, v2.version, v2.parent_version, v2.parent_id) == (1, 2, 1, v1.id)
    other = add_versions(registry, 1, model_name="other")[0]
    assert other.version == 1  # numbered per model
    aug = registry.add_augmented_set(
        object_sha256="a" * 64, clip_ids=clips[:2], config={"k": 1}, counts={"positives": 4}
    )
    assert aug.clip_ids == tuple(sorted(clips[:2]))
    run = registry.start_training_run(
        model_name="planner",
        method="dtccl",
        config={"epochs": 2},
        parent_version_id=v2.id,
        augmented_set_id=aug.id,
    )
    v3 = registry.register_model_version(
        model_name="planner",
        artifact_sha256="b" * 64,
        config={"epochs": 2},
        metrics={"score": 0.7},
        parent_id=v2.id,
        clip_ids=clips[:2],
        training_run_id=run.id,
    )
    assert v3.version == 3 and v3.training_run_id == run.id and v3.clip_ids == aug.clip_ids
    done = registry.finish_training_run(run.id, status="succeeded", metrics={"loss": 0.1})
    assert done.output_version_id == v3.id and done.finished_at is not None
    with pytest.raises(ConflictError, match="finished already"):
        registry.finish_training_run(run.id, status="failed")
    assert [v.version for v in registry.lineage("planner", 3)] == [3, 2, 1]
    assert registry.list_model_versions(model_name="planner").total == 3
    assert registry.model_names() == ("other", "planner")
    # an unknown clip: refused, and no version number is used up
    with pytest.raises(NotFoundError, match="no clip 'nope'"):
        registry.register_model_version(
            model_name="planner",
            artifact_sha256="c" * 64,
            config={},
            metrics={},
            clip_ids=["nope"],
        )
    assert registry.list_model_versions(model_name="planner").total == 3
    with pytest.raises(NotFoundError, match="no version 9 of model 'planner'"):
        registry.get_model_version("planner", 9)


def test_aliases_and_promotion_log(registry):
    add_versions(registry, 3)
    first = registry.set_alias("planner", "champion", 1, actor="bootstrap", reason="base")
    assert (first.from_version, first.to_version) == (None, 1)
    assert registry.set_alias("planner", "champion", 1, actor="x", reason="again") is None
    registry.set_alias("planner", "candidate", 2, actor="trainer", reason="new")
    decision = {"promote": True, "reason": "gain 0.02", "checks": []}
    moves = registry.promote("planner", 2, actor="gate", reason="gain 0.02", decision=decision)
    assert [(m.alias, m.from_version, m.to_version) for m in moves] == [
        ("champion", 1, 2),
        ("candidate", 2, None),
    ]
    assert registry.get_alias("planner", "champion").version == 2
    assert registry.get_model_version("planner", 2).aliases == ("champion",)
    with pytest.raises(NotFoundError, match="no alias 'candidate'"):
        registry.get_alias("planner", "candidate")
    assert registry.remove_alias("planner", "candidate", actor="x", reason="y") is None
    with pytest.raises(NotFoundError):
        registry.set_alias("planner", "champion", 7, actor="x", reason="y")
    with pytest.raises(ValueError, match="alias"):
        registry.set_alias("planner", "Champion!", 1, actor="x", reason="y")
    log = registry.promotions()
    assert log.total == 4
    assert [(p.alias, p.to_version) for p in log.items] == [
        ("candidate", None),
        ("champion", 2),
        ("candidate", 2),
        ("champion", 1),
    ]
    assert log.items[1].decision == decision
    assert [(a.alias, a.version) for a in registry.list_aliases("planner")] == [("champion", 2)]


def test_nul_characters_find_nothing_and_are_refused_in_values(registry):
    """PostgreSQL text cannot hold NUL: a lookup with one finds nothing (no 5xx upstream), a
    value with one is refused before the database sees it."""
    registry.register_bus("bus-07")
    nul = "a\x00b"
    with pytest.raises(AuthError, match="unknown bus"):
        registry.authenticate_bus(nul, "t")
    for call in (
        lambda: registry.get_bus(nul),
        lambda: registry.get_clip(nul),
        lambda: registry.get_model_version(nul, 1),
        lambda: registry.get_alias("planner", nul),
        lambda: registry.remove_alias(nul, "champion", actor="x", reason="y"),
    ):
        with pytest.raises(NotFoundError):
            call()
    assert registry.find_clip_by_sha256(nul) is None
    assert registry.list_clips(bus_id=nul).total == 0
    assert registry.list_clips(route=nul).total == 0
    assert registry.list_model_versions(model_name=nul).total == 0
    assert registry.promotions(model_name=nul).total == 0
    assert registry.list_aliases(nul) == ()
    with pytest.raises(ValueError, match="NUL"):
        registry.add_clip(new_clip(1, clip_id=nul))
    with pytest.raises(ValueError, match="NUL"):
        registry.register_bus("bus-09", description=nul)
    with pytest.raises(NotFoundError, match="no clip"):
        registry.add_augmented_set(object_sha256="a" * 64, clip_ids=[nul], config={}, counts={})
    assert registry.list_clips().total == 0
