"""The fine-tuning losses on hand-computed values and on a small random-init model (no dataset,
no training: milliseconds), so that every function of the module has tests of its own (the
mutation run selects only this file)."""

from __future__ import annotations

import math

import pytest
import torch

from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.model import ModeOutput, PlutoModel, SceneEncoding
from dtccl.planners.learned.policy_bench import synthetic_batch
from services.trainer.losses import (
    bc_loss,
    check_tau,
    different_modes,
    distillation_loss,
    infonce_multi,
    infonce_triplet,
    select_modes,
    slice_encoding,
    slice_modes,
    stability_loss,
    triplet_similarities,
    weight_penalty,
)


def test_infonce_hand_computed():
    a = torch.tensor([[1.0, 0.0], [0.0, 2.0]])
    p = a.clone() * 3.0  # same direction: s+ = 1
    n = torch.tensor([[0.0, 1.0], [5.0, 0.0]])  # orthogonal: s- = 0
    for tau in (0.1, 0.5, 1.0):
        want = math.log(1.0 + math.exp(-1.0 / tau))
        assert infonce_triplet(a, p, n, tau).item() == pytest.approx(want, rel=1e-6, abs=1e-9)
    # Negative identical to the anchor, positive opposite: s+ = -1, s- = 1.
    got = infonce_triplet(a, -a, a, 0.5).item()
    assert got == pytest.approx(math.log(1.0 + math.exp(4.0)), rel=1e-6)
    # Mean over the batch, PLUTO's cross-entropy form.
    g = torch.Generator().manual_seed(0)
    za, zp, zn = (torch.randn(5, 8, generator=g) for _ in range(3))
    na, npos, nneg = (torch.nn.functional.normalize(z, dim=-1) for z in (za, zp, zn))
    logits = torch.stack([(na * npos).sum(-1), (na * nneg).sum(-1)], -1) / 0.1
    ce = torch.nn.functional.cross_entropy(logits, torch.zeros(5, dtype=torch.long))
    assert infonce_triplet(za, zp, zn).item() == pytest.approx(ce.item(), rel=1e-5)


def test_infonce_gradient_pulls_positive_closer():
    g = torch.Generator().manual_seed(1)
    a = torch.randn(4, 6, generator=g)
    p = torch.randn(4, 6, generator=g, requires_grad=True)
    n = torch.randn(4, 6, generator=g, requires_grad=True)
    loss = infonce_triplet(a, p, n, 0.1)
    loss.backward()
    cos = torch.nn.functional.cosine_similarity
    with torch.no_grad():
        p2, n2 = p - 0.01 * p.grad, n - 0.01 * n.grad
        assert (cos(a, p2) > cos(a, p)).all()  # positives move towards the anchor
        assert (cos(a, n2) < cos(a, n)).all()  # negatives move away
        assert infonce_triplet(a, p2, n2, 0.1) < loss


@pytest.mark.parametrize("tau", [0.0, -0.1, float("nan"), float("inf")])
def test_infonce_rejects_bad_tau(tau):
    z = torch.ones(2, 3)
    with pytest.raises(ValueError, match="tau"):
        infonce_triplet(z, z, z, tau)


def test_infonce_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        infonce_triplet(torch.ones(2, 3), torch.ones(3, 3), torch.ones(2, 3))
    with pytest.raises(ValueError, match=r"^infonce_triplet: empty batch \(N = 0\)$"):
        infonce_triplet(torch.ones(0, 3), torch.ones(0, 3), torch.ones(0, 3))


SMALL = ModelConfig(
    d_model=16, num_heads=2, encoder_layers=1, decoder_layers=1, projection_dim=8, cls_weight=0.5
)


def _small_model(seed: int) -> PlutoModel:
    torch.manual_seed(seed)
    return PlutoModel(FeatureConfig(), SMALL).eval()


def _small_batch(n: int = 4, seed: int = 3) -> dict[str, torch.Tensor]:
    return synthetic_batch(FeatureConfig(), SMALL, n, seed=seed)


def test_check_tau_returns_a_float_and_names_the_temperature():
    assert check_tau(1) == 1.0 and type(check_tau(1)) is float
    assert check_tau(0.07) == 0.07
    with pytest.raises(ValueError, match=r"tau must be finite and > 0, got -1\.0"):
        check_tau(-1)


def test_triplet_similarities_are_cosines_whatever_the_lengths():
    a = torch.tensor([[3.0, 0.0], [0.0, 0.5]])
    p = torch.tensor([[1.0, 1.0], [0.0, 7.0]])
    n = torch.tensor([[-2.0, 0.0], [1.0, 0.0]])
    s_pos, s_neg = triplet_similarities(a, p, n)
    torch.testing.assert_close(s_pos, torch.tensor([math.sqrt(0.5), 1.0]))
    torch.testing.assert_close(s_neg, torch.tensor([-1.0, 0.0]))
    # A zero vector stays finite (eps), its similarity is 0.
    s_pos, _ = triplet_similarities(torch.zeros(1, 2), torch.ones(1, 2), torch.ones(1, 2))
    assert s_pos.item() == 0.0
    # A vector shorter than eps = 1e-8 is divided by eps, not by its length: a 1e-10 anchor
    # is 1 % of a unit vector (so a near-zero projection cannot blow up the gradient).
    tiny = torch.tensor([[1e-10, 0.0]])
    s_pos, s_neg = triplet_similarities(
        tiny, torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]])
    )
    assert s_pos.item() == pytest.approx(0.01, rel=1e-4) and s_neg.item() == 0.0
    with pytest.raises(ValueError, match=r"one \(N, D\) shape, got \(3,\), \(3,\), \(3,\)"):
        triplet_similarities(torch.ones(3), torch.ones(3), torch.ones(3))
    with pytest.raises(ValueError, match="got"):
        triplet_similarities(torch.ones(2, 3), torch.ones(2, 3), torch.ones(2, 4))


def test_infonce_multi_on_hand_values():
    tau = 0.5
    a = torch.tensor([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    p = torch.tensor([[2.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])  # s+ = 1, 1, -1
    c = torch.tensor([[0.0, 1.0], [1.0, 0.0], [-3.0, 3.0]])
    mask = torch.tensor([[True, False, True], [True, True, False], [False, False, False]])
    loss, terms = infonce_multi(a, p, c, mask, tau)
    # Anchor 0: negatives cos = 0 (c0) and -√½ (c2); anchor 1: 1 (c0) and 0 (c1); anchor 2: none.
    h = math.sqrt(0.5)
    e = math.exp
    l0 = -math.log(e(1 / tau) / (e(1 / tau) + e(0) + e(-h / tau)))
    l1 = -math.log(e(1 / tau) / (e(1 / tau) + e(1 / tau) + e(0)))
    assert loss.item() == pytest.approx((l0 + l1 + 0.0) / 3, rel=1e-6)
    # Anchor 0 beats its negatives, anchor 1 ties with c0 (not a win), anchor 2 has none.
    assert terms["cl_accuracy"] == pytest.approx(2 / 3)
    assert terms["negatives"] == pytest.approx(4 / 3)
    assert terms["sim_pos"] == pytest.approx((1 + 1 - 1) / 3, rel=1e-6)
    assert terms["sim_neg"] == pytest.approx((0 - h + 1 + 0) / 4, rel=1e-6)
    assert set(terms) == {"cl_accuracy", "negatives", "sim_pos", "sim_neg"}
    # The loss falls as the positive gets closer and is exactly the triplet loss for one
    # negative each.
    zn = torch.tensor([[0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    eye = torch.eye(3, dtype=torch.bool)
    one, _ = infonce_multi(a, p, zn, eye, tau)
    assert one.item() == pytest.approx(infonce_triplet(a, p, zn, tau).item(), rel=1e-6)
    # The default temperature is 0.1, as for the triplet loss.
    default, _ = infonce_multi(a, p, zn, eye)
    assert default.item() == pytest.approx(infonce_triplet(a, p, zn, 0.1).item(), rel=1e-6)


def test_infonce_multi_reads_only_the_masked_candidates():
    # One anchor, one negative at 45°; the other candidate (the anchor itself) is not one.
    a = torch.tensor([[1.0, 0.0]])
    c = torch.tensor([[1.0, 1.0], [2.0, 0.0]])
    loss, terms = infonce_multi(a, a, c, torch.tensor([[True, False]]), tau=1.0)
    s = math.sqrt(0.5)
    assert loss.item() == pytest.approx(math.log(1.0 + math.exp(s - 1.0)), rel=1e-6)
    assert terms["cl_accuracy"] == 1.0  # 1 > cos 45°; the unmasked twin (cos 1) is ignored
    assert terms["negatives"] == 1.0 and terms["sim_neg"] == pytest.approx(s, rel=1e-6)
    # A near-zero anchor is divided by eps = 1e-8 (1 % of a unit vector at 1e-10).
    tiny = torch.tensor([[1e-10, 0.0]])
    _, terms = infonce_multi(tiny, a, c, torch.tensor([[True, False]]), tau=1.0)
    assert terms["sim_pos"] == pytest.approx(0.01, rel=1e-4)


def test_infonce_multi_with_no_negatives_at_all_is_zero_and_accurate():
    z = torch.randn(3, 4, generator=torch.Generator().manual_seed(0))
    loss, terms = infonce_multi(z, z, z, torch.zeros(3, 3, dtype=torch.bool))
    assert loss.item() == 0.0
    assert terms == {"cl_accuracy": 1.0, "negatives": 0.0, "sim_pos": pytest.approx(1.0),
                     "sim_neg": 0.0}  # fmt: skip


def test_infonce_multi_names_its_bad_inputs():
    z = torch.ones(2, 3)
    with pytest.raises(ValueError, match=r"z_cand \(C, D\), got \(2, 3\), \(2, 3\), \(3,\)"):
        infonce_multi(z, z, torch.ones(3), torch.ones(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="infonce_multi"):
        infonce_multi(torch.ones(3), torch.ones(3), z, torch.ones(1, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="infonce_multi"):
        infonce_multi(z, torch.ones(3, 3), z, torch.ones(2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"mask has shape \(2, 3\), want \(N, C\)"):
        infonce_multi(z, z, z, torch.ones(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="tau"):
        infonce_multi(z, z, z, torch.ones(2, 2, dtype=torch.bool), tau=0.0)


def test_different_modes_are_other_triplets_asking_for_another_mode():
    mask = different_modes(torch.tensor([0, 1, 0, 2]), torch.tensor([0, 1, 2, 2]))
    want = torch.tensor(
        [
            [False, True, True, True],
            [True, False, True, True],
            [False, True, False, True],
            [True, True, False, False],
        ]
    )
    assert torch.equal(mask, want)
    with pytest.raises(ValueError, match=r"\(3,\) candidate modes for 4 anchors"):
        different_modes(torch.zeros(4), torch.zeros(3))


def test_bc_loss_reuses_the_modes_it_is_given():
    model = _small_model(0)
    batch = _small_batch()
    loss, terms = bc_loss(model, batch)
    modes = model.decode(batch, model.encode(batch))
    again, terms_again = bc_loss(model, batch, modes)
    assert again.item() == pytest.approx(loss.item(), rel=1e-6) and terms_again == terms
    # Modes of another scene give another loss: they are really used.
    other = model.decode(_small_batch(seed=4), model.encode(_small_batch(seed=4)))
    assert abs(bc_loss(model, batch, other)[0].item() - loss.item()) > 1e-4


def _hand_distillation(student, teacher, batch):
    """The distillation loss written out: the student's trajectory of the teacher's best mode
    against the teacher's best trajectory, and KL(p_t ‖ p_s) of the mode scores."""
    t_plan, s_plan = teacher.plan(batch), student.plan(batch)
    rows = torch.arange(t_plan.best_mode.shape[0])
    mine = s_plan.all_trajectories.flatten(1, 2)[rows, t_plan.best_mode]
    traj = torch.nn.functional.smooth_l1_loss(mine, t_plan.trajectory)
    with torch.no_grad():
        log_q = torch.log_softmax(
            student.decode(batch, student.encode(batch)).logits.flatten(1), -1
        )
    p = t_plan.scores
    kl = (torch.xlogy(p, p) - p * log_q).sum() / p.shape[0]
    return traj.item(), kl.item()


def test_distillation_is_the_teachers_best_mode_and_scores():
    student, teacher = _small_model(0), _small_model(1)
    batch = _small_batch(6)
    assert not torch.equal(student.plan(batch).best_mode, teacher.plan(batch).best_mode)
    loss, terms = distillation_loss(student, teacher, batch)
    traj, kl = _hand_distillation(student, teacher, batch)
    assert terms["distill_traj"] == pytest.approx(traj, rel=1e-5)
    assert terms["distill_kl"] == pytest.approx(kl, rel=1e-5)
    assert kl > 0 and traj > 0
    assert loss.item() == pytest.approx(traj + SMALL.cls_weight * kl, rel=1e-5)
    # The student's own decoder output for these rows, if given, is what is used.
    modes = student.decode(batch, student.encode(batch))
    again, _ = distillation_loss(student, teacher, batch, modes)
    assert again.item() == pytest.approx(loss.item(), rel=1e-6)
    other = student.decode(_small_batch(6, seed=9), student.encode(_small_batch(6, seed=9)))
    assert abs(distillation_loss(student, teacher, batch, other)[0].item() - loss.item()) > 1e-4
    # Gradients reach the student only.
    loss.backward()
    assert student.trajectory_head[0].weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in teacher.parameters())


def test_weight_penalty_is_the_squared_distance_of_the_trainable_weights():
    model = _small_model(0)
    reference = {n: p.detach().clone() for n, p in model.named_parameters()}
    assert weight_penalty(model, reference).item() == 0.0
    head = model.trajectory_head[0].weight
    with torch.no_grad():
        head.add_(0.1)
        model.score_head[-1].bias.sub_(0.2)
    want = 0.01 * head.numel() + 0.04 * model.score_head[-1].bias.numel()
    assert weight_penalty(model, reference).item() == pytest.approx(want, rel=1e-4)
    # Frozen weights do not count, and need no reference.
    model.trajectory_head.requires_grad_(False)
    frozen = {n: p for n, p in reference.items() if not n.startswith("trajectory_head")}
    assert weight_penalty(model, frozen).item() == pytest.approx(
        0.04 * model.score_head[-1].bias.numel(), rel=1e-4
    )
    name = next(n for n, p in model.named_parameters() if p.requires_grad)
    with pytest.raises(KeyError, match=rf"reference lacks parameter '{name}'"):
        weight_penalty(model, {k: v for k, v in frozen.items() if k != name})
    model.requires_grad_(False)
    nothing = weight_penalty(model, {})
    assert nothing.shape == () and nothing.item() == 0.0


def test_stability_loss_adds_its_terms_and_says_each():
    student, teacher = _small_model(0), _small_model(1)
    batch = _small_batch()
    own = {n: p.detach().clone() for n, p in student.named_parameters()}
    # No batch and no penalty: nothing to keep, all terms 0.
    loss, terms = stability_loss(student, teacher, None)
    assert loss.item() == 0.0 and loss.shape == ()
    assert terms == {"distill_traj": 0.0, "distill_kl": 0.0, "l2": 0.0, "stab": 0.0}
    # The penalty alone, against π_t's weights by default or the reference given.
    penalty = weight_penalty(student, dict(teacher.named_parameters())).item()
    loss, terms = stability_loss(student, teacher, None, l2=0.5)
    assert terms["l2"] == pytest.approx(penalty, rel=1e-5)
    assert loss.item() == pytest.approx(0.5 * penalty, rel=1e-5) == terms["stab"]
    loss, terms = stability_loss(student, teacher, None, l2=0.5, reference=own)
    assert loss.item() == 0.0 and terms["l2"] == 0.0
    # Both: the distillation's own terms, plus l2 times the penalty.
    distill, parts = distillation_loss(student, teacher, batch)
    loss, terms = stability_loss(student, teacher, batch, l2=0.25)
    assert terms["distill_traj"] == pytest.approx(parts["distill_traj"], rel=1e-6)
    assert terms["distill_kl"] == pytest.approx(parts["distill_kl"], rel=1e-6)
    assert loss.item() == pytest.approx(distill.item() + 0.25 * penalty, rel=1e-5)
    assert terms["stab"] == pytest.approx(loss.item(), rel=1e-6)
    modes = student.decode(batch, student.encode(batch))
    again, _ = stability_loss(student, teacher, batch, student_modes=modes, l2=0.25)
    assert again.item() == pytest.approx(loss.item(), rel=1e-6)
    other_batch = _small_batch(seed=8)
    other = student.decode(other_batch, student.encode(other_batch))
    moved, _ = stability_loss(student, teacher, batch, student_modes=other, l2=0.25)
    assert abs(moved.item() - loss.item()) > 1e-4  # the modes given are the ones used


@pytest.mark.parametrize("l2", [-0.1, float("nan"), float("inf")])
def test_stability_loss_refuses_a_bad_l2(l2):
    model = _small_model(0)
    with pytest.raises(ValueError, match=rf"l2 must be finite and >= 0, got {l2}"):
        stability_loss(model, model, None, l2=l2)


def test_slices_and_selections_keep_the_rows_asked_for():
    model = _small_model(0)
    batch = _small_batch(5)
    encoding = model.encode(batch)
    modes = model.decode(batch, encoding)
    part = slice_encoding(encoding, 1, 3)
    assert isinstance(part, SceneEncoding)
    for got, full in zip(
        (part.tokens, part.padding_mask, part.ego),
        (encoding.tokens, encoding.padding_mask, encoding.ego),
        strict=True,
    ):
        assert torch.equal(got, full[1:3])
    cut = slice_modes(modes, 2, 5)
    assert isinstance(cut, ModeOutput)
    assert torch.equal(cut.queries, modes.queries[2:5]) and torch.equal(
        cut.logits, modes.logits[2:5]
    )
    rows = torch.tensor([4, 0, 4])
    chosen = select_modes(modes, rows)
    assert torch.equal(chosen.queries, modes.queries[rows])
    assert torch.equal(chosen.logits, modes.logits[rows])


def test_stability_zero_when_unchanged():
    student, teacher = _small_model(0), _small_model(0)
    batch = _small_batch(6)
    loss, terms = stability_loss(student, teacher, batch, l2=1.0)
    assert loss.item() == pytest.approx(0.0, abs=1e-6)
    assert terms["l2"] == 0.0
    # A changed student: both terms grow, and the loss has gradients.
    with torch.no_grad():
        for p in student.trajectory_head.parameters():
            p.add_(0.05)
    loss, terms = stability_loss(student, teacher, batch, l2=1.0)
    assert terms["distill_traj"] > 1e-4 and terms["l2"] > 0
    loss.backward()
    assert student.trajectory_head[0].weight.grad.abs().sum() > 0
    assert weight_penalty(teacher, dict(teacher.named_parameters())).item() == 0.0


def test_bc_loss_is_the_model_loss():
    model = _small_model(0)
    batch = _small_batch(6)
    loss, terms = bc_loss(model, batch)
    ref, _ = model(batch)
    assert loss.item() == pytest.approx(ref.item(), rel=1e-6)
    assert set(terms) >= {"loss", "reg", "cls", "ade"}
