"""The fine-tuning losses on hand-computed values and on the real model."""

from __future__ import annotations

import math

import pytest
import torch

from services.trainer.losses import (
    bc_loss,
    infonce_triplet,
    stability_loss,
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
    with pytest.raises(ValueError, match="empty"):
        infonce_triplet(torch.ones(0, 3), torch.ones(0, 3), torch.ones(0, 3))


def _replay_batch(tiny_dataset, n=6):
    from dtccl.imitation.dataset import load_dataset
    from dtccl.planners.learned.tensors import to_tensors

    data = load_dataset(tiny_dataset[0], "train")
    batch = next(data.batches(n, rng=None))
    return to_tensors(batch, torch.device("cpu"))


def test_stability_zero_when_unchanged(policy_dir, tiny_dataset):
    from dtccl.planners.learned.checkpoint import load_checkpoint

    student = load_checkpoint(policy_dir)[0].eval()
    teacher = load_checkpoint(policy_dir)[0].eval()
    batch = _replay_batch(tiny_dataset)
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


def test_bc_loss_is_the_model_loss(policy_dir, tiny_dataset):
    from dtccl.planners.learned.checkpoint import load_checkpoint

    model = load_checkpoint(policy_dir)[0].eval()
    batch = _replay_batch(tiny_dataset)
    loss, terms = bc_loss(model, batch)
    ref, _ = model(batch)
    assert loss.item() == pytest.approx(ref.item(), rel=1e-6)
    assert set(terms) >= {"loss", "reg", "cls", "ade"}
