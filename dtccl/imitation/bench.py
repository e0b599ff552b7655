"""``dtccl bench policy``: the learned planner's speed, model alone and end to end.

- model: batch-1 inference latency on one thread (p50 / p95), batch-256 throughput, and
  training samples/s (forward + backward + AdamW at batch 128) on synthetic batches of the
  contract's shapes;
- planner: the same figures through ``LearnedPlanner.compute_trajectories`` on real
  ``PlannerInput`` s from generated scenarios, i.e. including the feature builder.

Figures on a shared 2-core machine are noisy: read them as ranges (docs/BENCHMARKS.md).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from dtccl.planners.learned import policy_bench
from dtccl.planners.learned.checkpoint import load_checkpoint
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.features import FeatureBuilder
from dtccl.planners.learned.model import PlutoModel
from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path


def _load(policy: str | Path | None) -> tuple[PlutoModel, FeatureConfig, str]:
    path = Path(policy) if policy else default_policy_path()
    if policy is None and not (path / "config.json").exists():
        # Speed does not depend on the weights: without a shipped policy, time a fresh one.
        torch.manual_seed(0)
        fc = FeatureConfig()
        return PlutoModel(fc, ModelConfig()), fc, "random-init (no shipped policy)"
    model, fc, _, _ = load_checkpoint(path)
    return model, fc, str(path)


def _percentiles(seconds: list[float]) -> dict[str, float]:
    ms = 1000.0 * np.asarray(seconds)
    return {"p50_ms": float(np.percentile(ms, 50)), "p95_ms": float(np.percentile(ms, 95))}


def _planner_inputs(scenarios: int, seed: int, batch: int):
    """A ``PlannerInput`` of ``batch`` real scenes (generated ones, tiled) at the start frame."""
    from dtccl.generation.generator import generate_scenarios, split_specs
    from dtccl.sim.simulator import Simulator

    made = generate_scenarios(split_specs("nominal", scenarios, seed), progress=True)
    tiled = [made[i % len(made)] for i in range(batch)]
    sim = Simulator()
    return sim.planner_input(sim.reset(tiled)), made


def bench_policy(
    policy: str | Path | None = None,
    *,
    scenarios: int = 32,
    seed: int = 0,
    repeats: int = 200,
    train_steps: int = 30,
) -> dict:
    from dtccl.benchmarks import machine

    model, fc, source = _load(policy)
    model.eval()
    doc: dict = {
        "policy": source,
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "machine": machine(),
    }
    lat = policy_bench.inference_latency(model, batch_size=1, repeats=repeats, threads=1)
    doc["model_latency_b1_1thread"] = lat
    doc["model_throughput_b256_samples_per_s"] = policy_bench.inference_throughput(
        model, batch_size=256
    )
    train_model = PlutoModel(fc, model.model_config)
    doc["training_samples_per_s_b128"] = policy_bench.training_samples_per_second(
        train_model, batch_size=128, steps=train_steps
    )

    # End to end through the planner interface (features + model + frame change).
    n_scen = max(1, min(scenarios, 256))
    inputs256, made = _planner_inputs(n_scen, seed, 256)
    planner = LearnedPlanner(model, FeatureBuilder(fc), device="cpu")
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        from dtccl.sim.simulator import Simulator

        sim = Simulator()
        singles = [sim.planner_input(sim.reset([sc])) for sc in made]
        for inp in singles[:5]:
            planner.compute_trajectories(inp)  # warm-up
        seconds = []
        for k in range(repeats):
            inp = singles[k % len(singles)]
            t0 = time.perf_counter()
            planner.compute_trajectories(inp)
            seconds.append(time.perf_counter() - t0)
        doc["planner_latency_b1_1thread"] = _percentiles(seconds)
    finally:
        torch.set_num_threads(prev)
    planner.compute_trajectories(inputs256)  # warm-up
    calls = []
    for _ in range(5):
        t0 = time.perf_counter()
        planner.compute_trajectories(inputs256)
        calls.append(time.perf_counter() - t0)
    per_call = float(np.median(calls))
    doc["planner_b256_ms_per_call"] = 1000.0 * per_call
    doc["planner_b256_scenes_per_s"] = 256.0 / per_call
    t0 = time.perf_counter()
    FeatureBuilder(fc).build(inputs256)
    doc["features_b256_ms"] = 1000.0 * (time.perf_counter() - t0)
    return doc
