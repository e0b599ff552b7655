"""The shipped base policy: intact, loadable, and it drives through the planner interface."""

from __future__ import annotations

import hashlib
import json

import numpy as np

from dtccl.planners.learned.checkpoint import checkpoint_sha256, load_checkpoint
from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path


def test_base_policy_is_the_recorded_one():
    path = default_policy_path()
    provenance = json.loads((path / "provenance.json").read_text())
    weights = (path / "model.safetensors").read_bytes()
    assert hashlib.sha256(weights).hexdigest() == provenance["weights_sha256"]
    assert checkpoint_sha256(path) == provenance["weights_sha256"]
    assert provenance["command"].startswith("dtccl pretrain")
    _, fc, mc, meta = load_checkpoint(path)
    assert meta["num_parameters"] < 1_000_000  # small enough to ship in the repo
    assert mc.trajectory_frame == provenance["model_config"]["trajectory_frame"]
    assert json.loads(json.dumps(fc.to_dict())) == provenance["feature_config"]


def test_base_policy_drives_a_corridor_scenario(corridor_scenarios):
    from dtccl.sim.simulator import Simulator

    planner = LearnedPlanner.from_checkpoint(device="cpu")
    result = Simulator().rollout(planner, corridor_scenarios[:1])
    ego = result.ego[0]
    assert np.all(np.isfinite(ego))
    # It moves the bus forward along its route (nominal corridor scenario, free road ahead).
    travelled = np.sum(np.linalg.norm(np.diff(ego[:, :2], axis=0), axis=-1))
    assert travelled > 20.0
