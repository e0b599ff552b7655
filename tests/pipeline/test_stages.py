"""The stages in-process on real parts (SQLite registry, filesystem store, the tiny policy,
its real clips): idempotency by id and every bad input ending in a recorded outcome."""

from __future__ import annotations

import hashlib

from services.pipeline import queries
from services.pipeline.stages import is_held_out
from services.pipeline.stages.augment import augment
from services.pipeline.stages.gate import REJECTED, gate
from services.pipeline.stages.replay import replay_filter
from services.pipeline.stages.train import train
from services.registry import CANDIDATE, CHAMPION, NewClip


def _kept(p) -> list[str]:
    return queries.kept_clip_ids(p.ctx.registry)


def _trainable(p) -> list[str]:
    m = p.settings.holdout_modulus
    return [c for c in _kept(p) if not is_held_out(c, m)]


def test_replay_filter_twice_gives_one_verdict(pipeline):
    reg = pipeline.ctx.registry
    clip_id = _kept(pipeline)[0]
    before = reg.get_clip(clip_id).verdict
    again = replay_filter(pipeline.ctx, clip_id)
    assert again.reused and again.ok and again.data["verdict"] == "kept"
    assert reg.get_clip(clip_id).verdict == before  # not replayed, not rewritten
    # The policy that drove the clip was found by its weights hash (the bus's version string).
    assert before.policy_version.endswith(pipeline.ctx.resolver.base_hash()[:12])


def _bogus_clip(p, clip_id: str, data: bytes, policy_version: str) -> str:
    template = p.ctx.registry.get_clip(_kept(p)[0])
    key = p.ctx.store.put_bytes(data)
    fields = {f: getattr(template, f) for f in NewClip.__dataclass_fields__}
    fields.update(id=clip_id, sha256=key, size_bytes=len(data), policy_version=policy_version)
    p.ctx.registry.add_clip(NewClip(**fields))
    return clip_id


def test_an_unreadable_clip_is_unusable_not_a_crash(pipeline):
    version = pipeline.ctx.registry.get_clip(_kept(pipeline)[0]).policy_version
    clip_id = _bogus_clip(pipeline, "clip-garbage-1", b"not an mcap file" * 10, version)
    result = replay_filter(pipeline.ctx, clip_id)
    verdict = pipeline.ctx.registry.get_clip(clip_id).verdict
    assert not result.ok and verdict.verdict == "unusable"
    assert verdict.detail.startswith("unusable: ClipError")
    assert not augment(pipeline.ctx, clip_id).ok  # not kept: never augmented


def test_an_unknown_policy_version_is_unusable(pipeline):
    data = b"x" * 64
    clip_id = _bogus_clip(pipeline, "clip-unknown-policy", data, "mystery@0123456789ab")
    replay_filter(pipeline.ctx, clip_id)
    verdict = pipeline.ctx.registry.get_clip(clip_id).verdict
    assert verdict.verdict == "unusable" and "unknown policy version" in verdict.detail


def test_augment_twice_gives_one_set_and_held_out_clips_are_not_augmented(pipeline):
    reg, m = pipeline.ctx.registry, pipeline.settings.holdout_modulus
    clip_id = _trainable(pipeline)[0]
    again = augment(pipeline.ctx, clip_id)
    assert again.ok and again.reused and again.data["triplets"] > 0
    assert len(queries.augmented_sets_of_clip(reg, clip_id)) == 1
    stored = reg.get_augmented_set(again.data["augmented_set_id"])
    assert pipeline.ctx.store.exists(stored.object_sha256) and stored.clip_ids == (clip_id,)
    held = [c for c in _kept(pipeline) if is_held_out(c, m)]
    assert held and not augment(pipeline.ctx, held[0]).ok
    assert queries.augmented_sets_of_clip(reg, held[0]) == []
    assert hashlib.sha256(held[0].encode()).digest()  # the rule needs no table


def test_train_then_gate_each_twice_one_version_one_decision(pipeline):
    ctx, reg, name = pipeline.ctx, pipeline.ctx.registry, pipeline.settings.model_name
    first = train(ctx, "req-1")
    assert first.ok and not first.reused, first.reason
    v = reg.get_model_version(name, first.data["version"])
    champion = reg.get_alias(name, CHAMPION)
    assert v.parent_id == champion.id and v.version == champion.version + 1
    assert set(v.clip_ids) == set(_trainable(pipeline))  # the held-out clips never train
    assert v.config["request_id"] == "req-1" and v.config["method"] == "dtccl"
    assert v.metrics["final"] and reg.get_alias(name, CANDIDATE).version == v.version
    run = reg.get_training_run(first.data["run_id"])
    assert run.status == "succeeded" and run.output_version_id == v.id
    assert set(reg.get_augmented_set(run.augmented_set_id).clip_ids) == set(v.clip_ids)

    again = train(ctx, "req-1")
    assert again.reused and again.data["version"] == v.version
    assert reg.list_model_versions(model_name=name).total == 2  # base + one candidate

    log_before = reg.promotions(model_name=name).total
    decided = gate(ctx, v.version)
    moves = [e for e in reg.promotions(model_name=name).items if e.actor == "gate"]
    entry = next(e for e in moves if e.alias in (CHAMPION, REJECTED))
    assert entry.to_version == v.version and entry.alias == (CHAMPION if decided.ok else REJECTED)
    assert entry.reason == decided.reason
    assert {e.alias for e in moves} == {entry.alias, CANDIDATE}  # the candidate alias is gone
    assert entry.decision["incumbent_version"] == champion.version
    assert {"checks", "candidate", "incumbent", "sets"} <= set(entry.decision)
    assert entry.decision["sets"]["disengagement_ids"]  # judged on held-out clips
    after = reg.promotions(model_name=name).total
    assert after > log_before
    twice = gate(ctx, v.version)
    assert twice.reused and twice.ok == decided.ok and twice.reason == decided.reason
    assert reg.promotions(model_name=name).total == after  # logged once
    if not decided.ok:
        assert reg.get_alias(name, CHAMPION).version == champion.version


def test_too_few_triplets_is_a_recorded_reason_and_the_champion_stays(pipeline):
    p = pipeline.with_settings(finetune_min_triplets=10_000)
    reg, name = p.ctx.registry, p.settings.model_name
    result = train(p.ctx, "req-few")
    assert not result.ok and "FinetuneError" in result.reason and "10000" in result.reason
    run = reg.get_training_run(result.data["run_id"])
    assert run.status == "failed" and run.error == result.reason and run.output_version_id is None
    assert reg.get_alias(name, CHAMPION).version == 1
    assert reg.list_model_versions(model_name=name).total == 1
    again = train(p.ctx, "req-few")
    assert again.reused and again.reason == result.reason
    assert len(queries.training_runs(reg, name)) == 1


def test_a_diverging_loss_is_a_recorded_reason(pipeline):
    p = pipeline.with_settings(
        finetune_lr=1e12, finetune_steps=6, finetune_grad_clip=1e30, finetune_warmup_fraction=0.0
    )  # as tests/experiment/test_round.py makes the loss blow up
    result = train(p.ctx, "req-nan")
    reg, name = p.ctx.registry, p.settings.model_name
    assert not result.ok and result.reason.startswith("fine-tuning stopped: FloatingPointError")
    assert reg.get_training_run(result.data["run_id"]).status == "failed"
    assert reg.get_alias(name, CHAMPION).version == 1
    assert reg.list_model_versions(model_name=name).total == 1


class RecordingPublisher:
    def __init__(self) -> None:
        self.calls: list[tuple[int, str]] = []

    def publish(self, version, artifact_path) -> None:
        self.calls.append((version.version, str(artifact_path)))


def test_a_promotion_moves_the_champion_and_calls_the_publish_hook(pipeline):
    p = pipeline.with_settings(gate_min_gain=0.0)  # no gain needed: the rule passes ties
    ctx, reg, name = p.ctx, p.ctx.registry, p.settings.model_name
    ctx.publisher = RecordingPublisher()
    v = train(ctx, "req-promote").data["version"]
    result = gate(ctx, v)
    assert result.ok, result.reason
    assert reg.get_alias(name, CHAMPION).version == v
    artifact = ctx.store.path_of(reg.get_alias(name, CHAMPION).artifact_sha256)
    assert ctx.publisher.calls == [(v, str(artifact))]
    logged = [e for e in reg.promotions(model_name=name).items if e.actor == "gate"]
    assert {e.alias for e in logged} == {CHAMPION, CANDIDATE}
    assert gate(ctx, v).reused and len(ctx.publisher.calls) == 2  # published again: idempotent
    # The new champion replays its own clips: the resolver finds it by its weights hash.
    version = reg.get_model_version(name, v)
    found = ctx.resolver.for_policy_version(f"candidate@{version.config['checkpoint_sha256'][:12]}")
    assert found == ctx.resolver.materialize(version)


def test_the_signed_release_publisher_writes_a_release_a_bus_accepts(tmp_path, pipeline):
    from dtccl.protocol.artifact import pack_checkpoint
    from dtccl.protocol.manifest import (
        SignedManifest,
        generate_keypair,
        load_trusted_keys,
        verify_signature,
    )
    from services.pipeline.publish import ARTIFACT_FILE, MANIFEST_FILE, SignedReleasePublisher

    key, pub = generate_keypair(tmp_path / "keys", "release")
    publisher = SignedReleasePublisher(
        key, tmp_path / "releases", vehicle_class="ebus-12m", lifetime_days=30
    )
    ctx = pipeline.ctx
    artifact = pack_checkpoint(ctx.resolver.base_dir)
    sha = ctx.store.put_bytes(artifact)
    version = ctx.registry.register_model_version(
        model_name="planner", artifact_sha256=sha, config={}, metrics={}
    )
    publisher.publish(version, ctx.store.path_of(sha))
    publisher.publish(version, ctx.store.path_of(sha))  # idempotent
    out = publisher.target(version)
    signed = SignedManifest.model_validate_json((out / MANIFEST_FILE).read_text())
    manifest = verify_signature(signed, load_trusted_keys([pub]))
    assert manifest.sha256 == sha and manifest.length == len(artifact)
    assert manifest.version == str(version.version) and manifest.release_counter == version.version
    assert (out / ARTIFACT_FILE).read_bytes() == artifact


def test_two_deliveries_of_one_request_at_once_give_one_version(pipeline, monkeypatch):
    """A visibility timeout shorter than the run hands the request out again while the first
    delivery still trains: the second closes the first run as interrupted and registers; the
    first, when its fine-tuning ends, sees that and drops its result."""
    import services.pipeline.stages.train as stage

    ctx, reg, name = pipeline.ctx, pipeline.ctx.registry, pipeline.settings.model_name
    real = stage.run_finetune
    inner: list = []

    def finetune_with_a_second_delivery(*args, **kwargs):
        if not inner:  # the outer delivery: the inner one runs while it "trains"
            inner.append(None)
            inner[0] = stage.train(ctx, "req-twice")
        return real(*args, **kwargs)

    monkeypatch.setattr(stage, "run_finetune", finetune_with_a_second_delivery)
    outer = stage.train(ctx, "req-twice")
    assert inner[0].ok and outer.ok and outer.reused
    assert outer.data["version"] == inner[0].data["version"]
    runs = queries.runs_of_request(reg, name, "req-twice")
    assert [r.status for r in runs] == ["failed", "succeeded"]
    assert runs[0].error.startswith("interrupted") and runs[0].output_version_id is None
    versions = [v for v in reg.list_model_versions(model_name=name).items
                if v.config.get("request_id") == "req-twice"]  # fmt: skip
    assert len(versions) == 1


def test_a_second_gate_call_reuses_the_champions_figures(pipeline):
    """Two candidates in a row against the same champion, on the same held-out sets: the
    second gate call drives only the candidate, and records the same incumbent figures."""
    p = pipeline.with_settings(gate_min_gain=1.0)  # an unreachable gain: both are rejected
    ctx, reg, name = p.ctx, p.ctx.registry, p.settings.model_name
    first = train(ctx, "req-a")
    assert first.ok, first.reason
    clips = list(reg.get_model_version(name, first.data["version"]).clip_ids)
    assert not gate(ctx, first.data["version"]).ok
    second = train(ctx, "req-b", clips)  # the same clips: the same held-out sets
    assert second.ok and second.data["version"] != first.data["version"], second.reason
    assert not gate(ctx, second.data["version"]).ok

    decisions = {
        e.to_version: e.decision
        for e in reg.promotions(model_name=name).items
        if e.actor == "gate" and e.alias == REJECTED
    }
    a, b = decisions[first.data["version"]], decisions[second.data["version"]]
    assert a["reused_evaluations"] == {"incumbent": [], "candidate": []}
    assert b["reused_evaluations"]["incumbent"] == ["disengagement", "nominal"]
    assert b["incumbent"] == a["incumbent"] and b["incumbent_version"] == a["incumbent_version"]
    assert b["sets"] == a["sets"]
    # Training is deterministic: the same clips give the same weights, and then the second
    # candidate's figures are the first's as well (the key is the artifact, not the version).
    same = {reg.get_model_version(name, r.data["version"]).artifact_sha256 for r in (first, second)}
    reused = ["disengagement", "nominal"] if len(same) == 1 else []
    assert b["reused_evaluations"]["candidate"] == reused
    if reused:
        assert b["candidate"] == a["candidate"]
    assert ctx.evaluations is not None and ctx.evaluations.hits == 2 + len(reused)


def test_without_the_cache_every_gate_call_drives_the_champion(pipeline):
    p = pipeline.with_settings(gate_min_gain=1.0, gate_cache_entries=0)
    ctx = p.ctx
    assert ctx.evaluations is None
    v = train(ctx, "req-a").data["version"]
    gate(ctx, v)
    entry = next(e for e in ctx.registry.promotions(model_name=p.settings.model_name).items
                 if e.actor == "gate" and e.alias == REJECTED)  # fmt: skip
    assert entry.decision["reused_evaluations"] == {"incumbent": [], "candidate": []}
