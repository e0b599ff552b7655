"""DAgger data: states the learned policy visits, labelled with the expert's plan there.

Imitation from logs alone never shows the policy how to recover from its own small errors
(a bus 0.4 m off the lane centre, a little too fast behind a lead car): the expert never
was there. DAgger (Ross et al., 2011) closes the gap: roll the current policy out in closed
loop, and at sampled frames record the features it saw together with the trajectory the
expert plans from that very state. The expert is stateless and sees only the
``PlannerInput`` (no future), so it can label any state. The scenario mix is the dataset's
(hotspots rare), so the policy still meets the hotspots with thin data.

Shards and manifest have the same format as ``dataset.py`` (so ``load_dataset`` and
``pretrain`` read them unchanged); the manifest adds the labelling policy's sha256.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.imitation.dataset import (
    DatasetConfig,
    DatasetError,
    chunk_specs,
    manifest_header,
    plan_specs,
    run_shards,
    write_shard,
)
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.sim.planner_interface import Planner, PlannerInput


class ExpertLabelledRollout(Planner):
    """Drives with ``policy``; at frames in ``record_frames`` stores features + the expert's
    plan from the same input as the target."""

    name = "dagger-recorder"

    def __init__(
        self,
        policy: Planner,
        expert: Planner,
        record_frames: set[int],
        feature_config: FeatureConfig,
        lon_bin_edges: tuple[float, ...],
        dt: float,
    ) -> None:
        from dtccl.planners.learned.features import FeatureBuilder

        super().__init__()
        self.policy, self.expert = policy, expert
        self.record_frames, self.dt = record_frames, dt
        self.builder = FeatureBuilder(feature_config)
        self.lon_bin_edges = lon_bin_edges
        self.samples: list[dict[str, np.ndarray]] = []
        self.frames: list[int] = []

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        from dtccl.planners.learned.targets import build_targets

        frame = round(inputs.time_s / self.dt)
        if frame in self.record_frames:
            feats = self.builder.build(inputs)
            label = self.expert.compute_trajectories(inputs)
            targets = build_targets(label, inputs.ego, feats, self.lon_bin_edges)
            self.samples.append({**feats, **targets})
            self.frames.append(frame)
        return self.policy.compute_trajectories(inputs)


def _dagger_shard(job: tuple) -> dict:
    from dtccl.generation.generator import generate_scenarios
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner
    from dtccl.sim.simulator import Simulator

    out, i, chunk, config, feature_config, model_config, frames, policy = job
    import torch

    torch.set_num_threads(1)  # one process per core
    scenarios = generate_scenarios(chunk, batch_size=len(chunk))
    recorder = ExpertLabelledRollout(
        LearnedPlanner.from_checkpoint(policy, device="cpu"),
        ExpertPlanner(),
        {int(f) for f in frames},
        feature_config,
        tuple(model_config.lon_bin_edges),
        scenarios[0].dt,
    )
    Simulator().rollout(recorder, scenarios, reactive=False)
    arrays = {k: np.concatenate([s[k] for s in recorder.samples]) for k in recorder.samples[0]}
    return write_shard(out, i, config, scenarios, arrays, recorder.frames)


def dagger_frames(num_frames: int, history_steps: int, stride: int) -> np.ndarray:
    """Every ``stride``-th closed-loop frame: the expert's plan needs no logged future."""
    return np.arange(history_steps, num_frames - 1, stride)


def build_dagger_dataset(
    out: str | Path,
    policy: str | Path,
    config: DatasetConfig = DatasetConfig(),
    feature_config: FeatureConfig | None = None,
    model_config: ModelConfig = ModelConfig(),
    *,
    workers: int = 1,
    progress: bool = False,
) -> dict:
    """Roll ``policy`` out on scenarios of ``config`` and write expert-labelled shards.

    Resumable like ``build_dataset``; the policy's sha256 is part of the configuration.
    """
    from dtccl.generation.generator import GeneratorConfig
    from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint

    _, policy_features, _, _ = load_checkpoint(policy)
    if feature_config is not None and feature_config != policy_features:
        raise DatasetError("the policy's feature config differs from the requested one")
    feature_config = policy_features
    gen = GeneratorConfig()
    frames = dagger_frames(gen.num_frames, gen.history_steps, config.frame_stride)
    specs = plan_specs(config, len(frames))
    chunks = chunk_specs(specs, config)
    header = manifest_header(config, feature_config, model_config, len(chunks))
    header["labels"] = "expert plan at states visited by the policy (DAgger)"
    header["policy_sha256"] = checkpoint_sha256(policy)
    return run_shards(
        Path(out),
        header,
        chunks,
        _dagger_shard,
        (config, feature_config, model_config, frames, str(policy)),
        workers=workers,
        desc="dagger (scenarios)" if progress else None,
    )
