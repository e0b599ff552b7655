"""One round of the continual loop: every way it can end, with π_t kept unless promoted."""

from __future__ import annotations

import pytest

from dtccl.planners.learned.checkpoint import checkpoint_sha256
from services.trainer.finetune import FinetuneConfig
from services.trainer.round import RoundConfig, build_triplets, filter_clips, run_update

FAST = {"steps": 2, "batch_size": 8, "min_triplets": 1}


@pytest.fixture(scope="module")
def incumbent(tiny_policy, held_out):
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.gate.harness import evaluate_policy

    return evaluate_policy(LearnedPlanner.from_checkpoint(tiny_policy), held_out)


@pytest.fixture(scope="module")
def clips(corridor_passes):
    return corridor_passes.clips[2:4] or corridor_passes.clips[:2]


def _round(clips, tiny_policy, incumbent, held_out, tiny_dataset, work, **ft):
    config = RoundConfig(finetune=FinetuneConfig(**{**FAST, **ft}))
    return run_update(
        clips, tiny_policy, incumbent, held_out, [tiny_dataset[0]], work, config, seed=0
    )


def test_filter_and_triplets(clips, tiny_policy):
    filtered = filter_clips(clips, tiny_policy)
    assert sum(filtered.counts().values()) == len(clips)
    assert filtered.kept, "the tiny policy's takeovers should replay as its failures"
    batch = build_triplets(filtered.kept, tiny_policy, seed=0)
    assert len(batch) > 0 and set(batch.clip_ids) <= {c.metadata.clip_id for c in filtered.kept}
    only = build_triplets(
        filtered.kept, tiny_policy, seed=0, negative_operators=["ego_perturbation"]
    )
    assert set(only.negative_ops) <= {"ego_perturbation"}


def test_a_round_ends_with_a_gate_decision(
    clips, tiny_policy, incumbent, held_out, tiny_dataset, tmp_path
):
    """The round's decision is the gate's rule applied to the candidate's own figures: the
    candidate, evaluated again here from its checkpoint, scores every held-out scene as the
    round says, and ``decide`` on those figures gives the round's promote and reason."""
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.gate.harness import evaluate_policy
    from services.gate.rules import decide

    before = checkpoint_sha256(tiny_policy)
    r = _round(clips, tiny_policy, incumbent, held_out, tiny_dataset, tmp_path / "w")
    assert r.gate is not None and r.gate.candidate is not None and r.finetune is not None
    # What went in: the filter's counts and the triplets of the kept clips, as run alone.
    filtered = filter_clips(clips, tiny_policy)
    assert r.filter_counts == filtered.counts() and r.clips == len(clips)
    assert r.triplets == len(build_triplets(filtered.kept, tiny_policy, seed=0)) > 0
    # The candidate is a new checkpoint; π_t is never touched.
    candidate = r.finetune["candidate"]
    assert checkpoint_sha256(candidate) != before and checkpoint_sha256(tiny_policy) == before
    # Its figures are its own: one score per held-out scene, the same when evaluated again.
    again = evaluate_policy(LearnedPlanner.from_checkpoint(candidate), held_out)
    assert {s: len(v) for s, v in r.gate.candidate.scores.items()} == {
        "disengagement": len(held_out.disengagement),
        "nominal": len(held_out.nominal),
    }
    assert again.scores == r.gate.candidate.scores
    # The decision is the rule on those figures against π_t's, and the round follows it.
    expected = decide(again.means(), incumbent.means())
    assert r.gate.decision == expected
    assert (r.promoted, r.reason) == (expected.promote, expected.reason)
    assert r.deployed == (candidate if expected.promote else str(tiny_policy))
    assert r.incumbent == str(tiny_policy)
    doc = r.as_dict()
    assert doc["promoted"] is expected.promote and doc["gate"]["reason"] == expected.reason
    assert [c["name"] for c in doc["gate"]["checks"]] == [c.name for c in expected.checks]


def test_no_clips_keeps_the_policy(tiny_policy, incumbent, held_out, tiny_dataset, tmp_path):
    r = _round([], tiny_policy, incumbent, held_out, tiny_dataset, tmp_path / "w")
    assert not r.promoted and r.deployed == str(tiny_policy)
    assert r.reason == "retained: no disengagement clips"


def test_too_few_kept_clips_or_triplets(
    clips, tiny_policy, incumbent, held_out, tiny_dataset, tmp_path
):
    config = RoundConfig(finetune=FinetuneConfig(**FAST), min_kept_clips=10_000)
    r = run_update(clips, tiny_policy, incumbent, held_out, [tiny_dataset[0]], tmp_path / "a",
                   config)  # fmt: skip
    assert not r.promoted and "kept by the replay filter, the round needs 10000" in r.reason
    r = _round(clips, tiny_policy, incumbent, held_out, tiny_dataset, tmp_path / "b",
               min_triplets=10_000)  # fmt: skip
    assert not r.promoted and "fine-tuning needs 10000" in r.reason
    assert not (tmp_path / "b" / "finetune").exists()


def test_diverging_loss_keeps_the_policy(
    clips, tiny_policy, incumbent, held_out, tiny_dataset, tmp_path
):
    # A learning rate no one should use makes the loss blow up for real within a few steps.
    r = _round(clips, tiny_policy, incumbent, held_out, tiny_dataset, tmp_path / "w",
               lr=1e12, steps=6, grad_clip=1e30, warmup_fraction=0.0)  # fmt: skip
    assert not r.promoted and r.deployed == str(tiny_policy)
    assert r.reason.startswith("retained: fine-tuning stopped")
    assert not (tmp_path / "w" / "finetune" / "candidate").exists()
