"""PlutoModel: shapes, masking, losses, training signal, determinism; the bench helpers."""

from __future__ import annotations

import math
from typing import Any

import pytest
import torch
from torch import nn

from dtccl.planners.learned import batch_keys as bk
from dtccl.planners.learned.config import ConfigError, FeatureConfig, ModelConfig
from dtccl.planners.learned.frenet import frenet_to_ego, reference_geometry
from dtccl.planners.learned.model import INVALID_SCORE, PlanOutput, PlutoModel
from dtccl.planners.learned.policy_bench import (
    inference_latency,
    inference_throughput,
    synthetic_batch,
    training_samples_per_second,
)

FC = FeatureConfig()
MC = ModelConfig()
R, M, T = FC.num_refs, MC.num_lon_modes, MC.trajectory_steps
FRAMES = ("reference", "ego")


def _model(seed: int = 0, **model_kwargs: Any) -> PlutoModel:
    torch.manual_seed(seed)
    mc = ModelConfig(**model_kwargs) if model_kwargs else MC
    return PlutoModel(FC, mc)


def _clone(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {key: value.clone() for key, value in batch.items()}


@pytest.mark.parametrize("frame", FRAMES)
def test_output_shapes_and_loss_terms(frame: str) -> None:
    model = _model(trajectory_frame=frame).eval()
    batch = synthetic_batch(FC, MC, 5, seed=1)
    out = model.plan(batch)
    assert isinstance(out, PlanOutput)
    assert out.trajectory.shape == (5, T, 4)
    assert out.all_trajectories.shape == (5, R, M, T, 4)
    assert out.scores.shape == (5, R * M)
    assert out.best_mode.shape == (5,)
    torch.testing.assert_close(out.scores.sum(-1), torch.ones(5))
    heading_norm = torch.linalg.vector_norm(out.all_trajectories[..., 2:4], dim=-1)
    torch.testing.assert_close(heading_norm, torch.ones_like(heading_norm))
    encoding = model.encode(batch)
    assert encoding.tokens.shape == (5, 1 + FC.max_agents + FC.max_polylines, MC.d_model)
    assert encoding.ego.shape == (5, MC.d_model)
    assert not encoding.padding_mask[:, 0].any()  # the ego token is never masked

    loss, terms = model(batch)
    assert loss.shape == () and loss.requires_grad
    assert set(terms) == {"loss", "reg", "cls", "ade", "fde"}
    assert all(isinstance(v, float) and math.isfinite(v) for v in terms.values())
    assert terms["loss"] == pytest.approx(terms["reg"] + MC.cls_weight * terms["cls"], rel=1e-5)


def test_invalid_reference_lines_are_never_selected() -> None:
    model = _model().eval()
    batch = synthetic_batch(FC, MC, 64, seed=2)
    batch[bk.REF_MASK][::2, 1:] = False  # half the scenes: only the centre line
    # Make invalid lines look attractive: their raw score would otherwise be high.
    score_out = model.score_head[-1]
    assert isinstance(score_out, nn.Linear)
    with torch.no_grad():
        score_out.bias.fill_(50.0)
    out = model.plan(batch)
    valid = batch[bk.REF_MASK][:, :, None].expand(-1, R, M).flatten(1)
    assert torch.all(out.scores[~valid] == 0.0)
    assert torch.all(valid.gather(1, out.best_mode[:, None]))
    logits = model.decode(batch, model.encode(batch)).logits
    assert torch.all(logits[~batch[bk.REF_MASK]] == INVALID_SCORE)
    chosen = out.all_trajectories.flatten(1, 2)[torch.arange(64), out.best_mode]
    assert torch.equal(chosen, out.trajectory)


@pytest.mark.parametrize("frame", FRAMES)
def test_padded_agents_polylines_and_invalid_refs_do_not_change_the_plan(frame: str) -> None:
    model = _model(trajectory_frame=frame).eval()
    batch = synthetic_batch(FC, MC, 6, seed=3)
    batch[bk.AGENT_MASK][:, 5:] = False
    batch[bk.MAP_MASK][:, 25:] = False
    batch[bk.REF_MASK][:, 2] = False
    batch[bk.AGENT_FEATURES][:, 0, :3, 8] = 0.0  # a real agent first seen at frame 3
    reference = model.plan(batch)

    noisy = _clone(batch)
    gen = torch.Generator().manual_seed(0)
    pad_a, pad_m = ~noisy[bk.AGENT_MASK], ~noisy[bk.MAP_MASK]
    noisy[bk.AGENT_FEATURES][pad_a] = 100 * torch.randn(
        int(pad_a.sum()), FC.history_steps + 1, bk.AGENT_CHANNELS, generator=gen
    )
    noisy[bk.AGENT_FEATURES][pad_a, 0, 0] = float("nan")
    noisy[bk.AGENT_KIND][pad_a] = 3
    noisy[bk.MAP_POINTS][pad_m] = 50 * torch.randn(
        int(pad_m.sum()), FC.polyline_points, bk.MAP_CHANNELS, generator=gen
    )
    noisy[bk.MAP_POINTS][pad_m, 3, 1] = float("inf")
    noisy[bk.MAP_TYPE][pad_m] = 4
    noisy[bk.MAP_ON_ROUTE][pad_m] = 1
    noisy[bk.MAP_LIGHT][pad_m] = 2
    noisy[bk.MAP_SPEED_LIMIT][pad_m] = 99.0
    noisy[bk.REF_POINTS][:, 2] = 7 * torch.randn(6, FC.ref_points, bk.REF_CHANNELS, generator=gen)
    noisy[bk.AGENT_FEATURES][:, 0, :3, :8] = float("nan")  # its frames not valid yet
    out = model.plan(noisy)
    assert torch.equal(out.trajectory, reference.trajectory)
    assert torch.equal(out.scores, reference.scores)
    valid_refs = out.all_trajectories[:, :2]
    assert torch.equal(valid_refs, reference.all_trajectories[:, :2])
    assert torch.equal(model.embed(noisy), model.embed(batch))


@pytest.mark.parametrize("frame", FRAMES)
def test_overfitting_a_small_batch_lowers_loss_and_ade(frame: str) -> None:
    model = _model(dropout=0.0, trajectory_frame=frame)
    batch = synthetic_batch(FC, MC, 16, seed=4)
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=1e-4)
    model.train()
    history = []
    for _ in range(50):
        optimizer.zero_grad()
        loss, terms = model(batch)
        loss.backward()
        optimizer.step()
        history.append(terms)
    first, last = history[0], history[-1]
    assert last["loss"] < 0.3 * first["loss"]
    assert last["ade"] < 0.3 * first["ade"]
    assert last["cls"] < first["cls"]


@pytest.mark.parametrize("key", [bk.EGO_STATE, bk.TARGET_TRAJECTORY])
def test_nan_input_raises_floating_point_error(key: str) -> None:
    model = _model()
    batch = synthetic_batch(FC, MC, 3, seed=5)
    batch[key].view(-1)[0] = float("nan")
    with pytest.raises(FloatingPointError, match="'reg' loss"):
        model(batch)


def test_target_on_an_invalid_reference_line_is_refused() -> None:
    batch = synthetic_batch(FC, MC, 3, seed=6)
    batch[bk.REF_MASK][0, 1] = False
    batch[bk.TARGET_REF][0] = 1
    with pytest.raises(ValueError, match="REF_MASK"):
        _model()(batch)


def test_wrong_feature_shape_names_the_key() -> None:
    batch = synthetic_batch(FC, MC, 2, seed=7)
    batch[bk.MAP_POINTS] = batch[bk.MAP_POINTS][:, :-1]
    with pytest.raises(ValueError, match=bk.MAP_POINTS):
        _model().plan(batch)


def test_embedding_is_unit_norm() -> None:
    model = _model().eval()
    z = model.embed(synthetic_batch(FC, MC, 7, seed=8))
    assert z.shape == (7, MC.projection_dim)
    torch.testing.assert_close(torch.linalg.vector_norm(z, dim=-1), torch.ones(7))


def test_deterministic_under_manual_seed() -> None:
    batch = synthetic_batch(FC, MC, 4, seed=9)
    assert all(torch.equal(batch[k], v) for k, v in synthetic_batch(FC, MC, 4, seed=9).items())
    a, b = _model(seed=11), _model(seed=11)
    torch.manual_seed(0)
    loss_a, _ = a.train()(batch)
    torch.manual_seed(0)
    loss_b, _ = b.train()(batch)
    assert torch.equal(loss_a, loss_b)
    assert torch.equal(a.eval().plan(batch).all_trajectories, b.eval().plan(batch).all_trajectories)
    assert not torch.equal(_model(seed=12).eval().plan(batch).scores, a.plan(batch).scores)


def test_state_dropout_hides_acceleration_and_steer_in_training() -> None:
    torch.manual_seed(0)
    model = PlutoModel(FeatureConfig(state_dropout=1.0), ModelConfig(dropout=0.0)).train()
    batch = synthetic_batch(model.feature_config, model.model_config, 4, seed=10)
    changed = _clone(batch)
    changed[bk.EGO_STATE][:, 1:] += 5.0
    assert model(batch)[1]["loss"] == model(changed)[1]["loss"]
    model.eval()  # no state dropout at inference
    assert not torch.equal(model.plan(batch).all_trajectories, model.plan(changed).all_trajectories)


def test_synthetic_targets_follow_the_contract() -> None:
    batch = synthetic_batch(FC, MC, 32, seed=13)
    assert set(batch) == set(bk.FEATURE_KEYS) | set(bk.TARGET_KEYS)
    assert batch[bk.REF_MASK][:, 0].all()
    assert batch[bk.REF_MASK].gather(1, batch[bk.TARGET_REF][:, None]).all()
    xy = batch[bk.TARGET_TRAJECTORY][..., :2]
    travelled = torch.linalg.vector_norm(torch.diff(xy, dim=1), dim=-1).sum(-1)
    travelled += torch.linalg.vector_norm(xy[:, 0], dim=-1)
    edges = torch.tensor(MC.lon_bin_edges)
    expected = torch.bucketize(travelled, edges, right=True)
    assert (expected == batch[bk.TARGET_LON]).float().mean() > 0.9  # arc vs chord at edges


def test_bench_helpers_leave_model_and_threads_alone() -> None:
    model = _model(d_model=32, num_heads=2, encoder_layers=1, decoder_layers=1).eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    threads = torch.get_num_threads()
    rng = torch.get_rng_state()
    assert training_samples_per_second(model, batch_size=4, steps=1, warmup=0, threads=1) > 0
    assert torch.equal(torch.get_rng_state(), rng)
    latency = inference_latency(model, repeats=3, warmup=0)
    assert set(latency) == {"p50_ms", "p95_ms"} and latency["p50_ms"] > 0
    assert inference_throughput(model, batch_size=8, repeats=1) > 0
    assert torch.get_num_threads() == threads
    assert not model.training
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


# ------------------------------------------------------------ reference-frame trajectories
def _line(xy: torch.Tensor, theta: torch.Tensor | None = None) -> torch.Tensor:
    """REF_POINTS-like ``(NR, 8)`` from points ``(NR, 2)`` and headings (default: chords)."""
    if theta is None:
        seg = torch.diff(xy, dim=0)
        seg = torch.cat([seg, seg[-1:]], dim=0)
        theta = torch.atan2(seg[:, 1], seg[:, 0])
    points = torch.zeros(len(xy), bk.REF_CHANNELS, dtype=xy.dtype)
    points[:, 0:2] = xy
    points[:, 2], points[:, 3] = theta.cos(), theta.sin()
    return points


def _identity_heading(*shape: int) -> torch.Tensor:
    residual = torch.zeros(*shape, 2)
    residual[..., 0] = 1.0
    return residual


def test_straight_reference_line_with_zero_lateral_offset_stays_on_it() -> None:
    model = _model(trajectory_frame="reference").eval()
    head = model.trajectory_head[-1]
    assert isinstance(head, nn.Linear)
    with torch.no_grad():  # lateral channel (1) ≡ 0, whatever the query
        head.weight.view(T, 4, -1)[:, 1] = 0.0
        head.bias.view(T, 4)[:, 1] = 0.0
    s = FC.ref_spacing * torch.arange(FC.ref_points, dtype=torch.float32) - FC.ref_back
    ref = _line(torch.stack([s, torch.zeros_like(s)], dim=-1))  # the ego-frame x axis
    traj = model.trajectories(torch.randn(5, MC.d_model), ref)
    assert traj.shape == (5, T, 4)
    assert torch.all(traj[..., 1] == 0.0)
    assert torch.all(traj[..., 2] > 0.99)  # heading ≈ the line's (small initial residual)
    assert torch.all(torch.diff(traj[..., 0], dim=-1) >= 0)  # progress is non-negative
    assert torch.all(traj[:, 0, 0] > 0)  # starts at the rear axle's own arc length (0 m)


@pytest.mark.parametrize("radius", [50.0, -120.0])  # left and right turns
def test_frenet_on_a_circular_arc_matches_the_analytic_point(radius: float) -> None:
    spacing, back = 1.0, 10.0
    arc = spacing * torch.arange(80, dtype=torch.float64) - back  # arc length from the axle
    theta = arc / radius
    xy = torch.stack([radius * theta.sin(), radius * (1 - theta.cos())], dim=-1)
    table, s0 = reference_geometry(_line(xy, theta))
    assert float(s0) == pytest.approx(back, abs=1e-3)  # chords vs arc
    s = torch.linspace(-5.0, 60.0, 131, dtype=torch.float64) + back  # s on the line
    lateral = torch.linspace(-3.25, 3.25, 131, dtype=torch.float64)
    out = frenet_to_ego(table, s, lateral, _identity_heading(131).double())
    phi = (s - back) / radius
    expected = torch.stack(
        [
            radius * phi.sin() - lateral * phi.sin(),
            radius * (1 - phi.cos()) + lateral * phi.cos(),
        ],
        dim=-1,
    )
    assert torch.linalg.vector_norm(out[:, 0:2] - expected, dim=-1).max() < 0.01  # 1 cm
    heading_err = torch.atan2(out[:, 3], out[:, 2]) - phi
    assert heading_err.abs().max() < 0.01  # rad


def test_padded_reference_points_give_finite_output_and_gradients() -> None:
    # Lines end after 12 samples; padding repeats the last point (zero-length segments).
    batch = synthetic_batch(FC, MC, 8, seed=20)
    pts = batch[bk.REF_POINTS]
    pts[:, :, 12:] = pts[:, :, 11:12]
    pts[0, 1, :] = pts[0, 1, :1]  # a degenerate valid line: a single point
    model = _model(trajectory_frame="reference", dropout=0.0)
    loss, _ = model(batch)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    traj = model.eval().plan(batch).all_trajectories
    assert torch.isfinite(traj).all()
    # Beyond its end, a line extrapolates along its last non-degenerate segment.
    table, _ = reference_geometry(pts[1, 0])
    end, prev = pts[1, 0, 11, 0:2], pts[1, 0, 10, 0:2]
    direction = (end - prev) / torch.linalg.vector_norm(end - prev)
    far = table[-1, 2] + torch.tensor([0.0, 7.0, 30.0])  # arc length of the end, then beyond
    out = frenet_to_ego(table, far, torch.zeros(3), _identity_heading(3))
    expected = end + torch.tensor([0.0, 7.0, 30.0])[:, None] * direction
    torch.testing.assert_close(out[:, 0:2], expected, atol=1e-3, rtol=0)


def test_trajectory_frame_config_and_old_configs_load_as_ego() -> None:
    assert ModelConfig().trajectory_frame == "reference"
    with pytest.raises(ConfigError, match="trajectory_frame"):
        ModelConfig(trajectory_frame="frenet")
    old = ModelConfig().to_dict()
    del old["trajectory_frame"]  # a config written before the field existed
    assert ModelConfig.from_dict(old).trajectory_frame == "ego"
    for frame in FRAMES:
        assert ModelConfig.from_dict(ModelConfig(trajectory_frame=frame).to_dict()) == (
            ModelConfig(trajectory_frame=frame)
        )
    del old["d_model"]  # other fields stay required
    with pytest.raises(ConfigError, match="missing"):
        ModelConfig.from_dict(old)
