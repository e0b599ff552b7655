"""DTCCL-plus: the contrast where the plan is decided, negatives with actions, the same
replay ratio and stability options for every method, checkpoint selection."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint
from dtccl.planners.learned.model import grow_ego_query_residual
from dtccl.planners.learned.tensors import to_tensors
from services.trainer import losses
from services.trainer.finetune import FinetuneConfig, FinetuneError, Selection, finetune
from services.trainer.step_loss import contrastive_term, joint_forward, step_plan

FAST = dict(steps=4, batch_size=6, replay_ratio=1.0, lr=1e-3, seed=2, threads=1)


def _parts(batch, rows=slice(0, 6)):
    tensors = {
        "anchor": to_tensors({**batch.anchor, **batch.anchor_targets}, "cpu"),
        "positive": to_tensors({**batch.positive, **batch.positive_targets}, "cpu"),
        "negative": {
            **to_tensors({**batch.negative, **batch.negative_targets}, "cpu"),
            "labeled": torch.as_tensor(batch.negative_labeled),
            "distinct": torch.as_tensor(batch.negative_distinct),
        },
    }
    return {r: {k: v[rows] for k, v in t.items()} for r, t in tensors.items()}


def test_grown_policy_plans_exactly_as_before(policy_dir, triplet_shard):
    model, *_ = load_checkpoint(policy_dir)
    model.eval()
    grown = grow_ego_query_residual(model)
    assert grown.model_config.ego_query_residual and not model.model_config.ego_query_residual
    feats = to_tensors(dict(triplet_shard[1].anchor), "cpu")
    a, b = model.plan(feats), grown.plan(feats)
    assert torch.equal(a.trajectory, b.trajectory) and torch.equal(a.scores, b.scores)
    assert grow_ego_query_residual(grown) is grown


def test_plan_contrast_reaches_the_decoder_the_ego_contrast_does_not(policy_dir, triplet_shard):
    """The review's finding 1, as a test: the paper's L_CL (on the encoded ego token) leaves
    the decoder and the ego → query path without gradient; DTCCL-plus's reaches both, and
    so the queries the trajectory and score heads read."""
    model, *_ = load_checkpoint(policy_dir)
    model = grow_ego_query_residual(model).train()
    parts = _parts(triplet_shard[1])
    grads = {}
    for method, contrast_on in (("dtccl", "ego"), ("dtccl-plus", "plan")):
        cfg = FinetuneConfig(method=method, contrast_on=contrast_on, **FAST)
        plan = step_plan(cfg)
        model.zero_grad(set_to_none=True)
        bounds, _, encoding, modes = joint_forward(model, parts, None)
        modes.queries.retain_grad()
        l_cl, _ = contrastive_term(model, parts, bounds, encoding, modes, plan, cfg.tau)
        l_cl.backward()
        decoder = [p.grad for p in model.decoder_layers.parameters()]
        grads[contrast_on] = (
            sum(float(g.abs().sum()) for g in decoder if g is not None),
            model.ego_to_query.weight.grad,
            modes.queries.grad,
        )
    dec, path, queries = grads["ego"]
    assert dec == 0.0 and path is None and queries is None
    dec, path, queries = grads["plan"]
    assert dec > 0 and float(path.abs().sum()) > 0 and float(queries.abs().sum()) > 0


def test_infonce_multi_with_only_the_own_negative_is_the_triplet_loss():
    g = torch.Generator().manual_seed(0)
    za, zp, zn = (torch.randn(5, 8, generator=g) for _ in range(3))
    mask = torch.eye(5, dtype=torch.bool)
    multi, terms = losses.infonce_multi(za, zp, zn, mask, 0.1)
    assert torch.allclose(multi, losses.infonce_triplet(za, zp, zn, 0.1), atol=1e-6)
    assert terms["negatives"] == 1.0
    # An anchor without any negative adds 0 (and still counts in the mean).
    none = torch.zeros(5, 5, dtype=torch.bool)
    assert float(losses.infonce_multi(za, zp, zn, none, 0.1)[0]) == 0.0


def test_in_batch_negatives_only_between_other_modes():
    modes = torch.tensor([3, 3, 7, 1])
    got = losses.different_modes(modes, modes)
    want = torch.tensor(
        [[0, 0, 1, 1], [0, 0, 1, 1], [1, 1, 0, 1], [1, 1, 1, 0]], dtype=torch.bool
    )  # same mode (and the triplet itself) is never a negative
    assert torch.equal(got, want)


def test_dtccl_plus_grows_the_path_and_imitates_labelled_negatives(
    policy_dir, triplet_shard, tiny_dataset, tmp_path
):
    batch = triplet_shard[1]
    assert batch.negative_labeled.any(), "the fixture's negatives should have some action labels"
    cfg = FinetuneConfig(method="dtccl-plus", g_warmup_steps=3, **FAST)
    res = finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft", cfg)
    _, _, model_config, _ = load_checkpoint(res.candidate)
    assert model_config.ego_query_residual and res.metrics["grown_ego_path"]
    m = res.metrics
    assert m["finetune"]["contrast_on"] == "plan" and m["finetune"]["in_batch_negatives"]
    assert m["w2_grad_ratio"]["ratio"] > 0 and m["w2_effective"] > 0
    assert m["g_warmup"] is not None
    assert m["negatives_labeled"] == int(batch.negative_labeled.sum())
    row = m["steps"][0]
    assert {"cl", "negatives", "stab", "imitated"} <= set(row)
    # anchors + positives + the labelled negatives of the step's rows are imitated
    assert row["imitated"] > 12


def test_plus_refuses_a_policy_without_the_path_when_growing_is_off(
    policy_dir, triplet_shard, tiny_dataset, tmp_path
):
    cfg = FinetuneConfig(method="dtccl-plus", grow_ego_path=False, **FAST)
    with pytest.raises(FinetuneError, match="ego → query path"):
        finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft", cfg)
    assert not (tmp_path / "ft").exists()


def test_direct_il_with_l_stab(policy_dir, triplet_shard, tiny_dataset, tmp_path):
    cfg = FinetuneConfig(method="direct-il", w3=1.0, **FAST)
    res = finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft", cfg)
    assert "stab" in res.metrics["steps"][0] and res.metrics["finetune"]["w3"] == 1.0


def test_selector_picks_the_checkpoint(policy_dir, triplet_shard, tiny_dataset, tmp_path):
    seen = []

    def selector(step, path):
        seen.append((step, checkpoint_sha256(path)))
        return Selection(eligible=step == 2, value=-step, detail={"why": "test"})

    cfg = FinetuneConfig(method="direct-il", select_every=2, **FAST)
    res = finetune(
        policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "ft", cfg, selector=selector
    )
    assert [s for s, _ in seen] == [2, 4]
    assert res.metrics["selected_step"] == 2
    assert checkpoint_sha256(res.candidate) == seen[0][1]  # the weights of step 2
    assert not (tmp_path / "ft" / ".selection").exists()
    with pytest.raises(FinetuneError, match="selector"):
        finetune(policy_dir, [triplet_shard[0]], [tiny_dataset[0]], tmp_path / "x", cfg)


def test_eval_mode_student_is_zero_at_step_zero(policy_dir, triplet_shard, tiny_dataset):
    """With the student in eval mode (as the teacher), L_stab of π_t against itself is 0."""
    from dtccl.imitation.dataset import load_dataset
    from services.trainer.step_loss import stability_term

    model, *_ = load_checkpoint(policy_dir)
    teacher, *_ = load_checkpoint(policy_dir)
    teacher.eval()
    data = load_dataset(tiny_dataset[0], "train")
    rows = to_tensors({k: data.arrays[k][:8] for k in bk.FEATURE_KEYS}, "cpu")
    reference = {n: p.detach().clone() for n, p in teacher.named_parameters()}
    model.train()
    cfg = FinetuneConfig(method="direct-il", w3=1.0)
    loss, _ = stability_term(model, teacher, reference, cfg, rows)
    assert abs(float(loss)) < 1e-6  # KL of equal distributions: 0 up to float rounding
    assert model.training  # back in training mode for the rest of the step
    loss.backward()  # the eval-mode forward still carries the gradient
    assert any(p.grad is not None for p in model.parameters())


def test_version_one_shards_read_as_unlabelled(triplet_shard, tmp_path):
    from safetensors import safe_open
    from safetensors.numpy import save_file

    from services.augment.triplets import read_shard

    with safe_open(str(triplet_shard[0]), framework="numpy") as f:
        meta = dict(f.metadata())
        tensors = {
            k: f.get_tensor(k)
            for k in f.keys()  # noqa: SIM118
            if not k.startswith("negative_targets/")
            and k not in ("negative_labeled", "negative_distinct")
        }
    meta["format_version"] = "1"
    old = tmp_path / "v1.safetensors"
    save_file(tensors, str(old), metadata=meta)
    batch = read_shard(old)
    assert not batch.negative_labeled.any() and batch.negative_distinct.all()
    assert np.array_equal(batch.anchor[bk.EGO_STATE], triplet_shard[1].anchor[bk.EGO_STATE])
