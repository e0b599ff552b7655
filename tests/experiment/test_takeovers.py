"""Per-scene outcomes of the gate's harness: at-fault collisions and would-be takeovers."""

from __future__ import annotations

import numpy as np
from fleet_setup import StandStillPlanner

from dtccl.planners.expert import ExpertPlanner
from dtccl.sim.planner_interface import Planner, PlannerInput
from services.gate.harness import (
    DISENGAGEMENT,
    NOMINAL,
    evaluate_policy,
    evaluate_split,
    run_split,
)
from services.gate.takeovers import TakeoverWatch


def test_per_scene_outcomes_line_up_with_the_split(tiny_policy, held_out):
    from dtccl.planners.learned.planner import LearnedPlanner

    ev = evaluate_policy(LearnedPlanner.from_checkpoint(tiny_policy), held_out)
    for split in (DISENGAGEMENT, NOMINAL):
        n = len(held_out.split(split))
        assert len(ev.at_fault[split]) == n and len(ev.takeovers[split]) == n
        assert sum(ev.at_fault[split]) == ev.collisions[split]
        assert all(isinstance(t, int) and t >= 0 for t in ev.takeovers[split])
        mean = ev.as_dict()[split]["takeovers_per_scene"]
        assert mean == sum(ev.takeovers[split]) / n
    # The disengagement scenes are where the safety driver took this policy over on the road.
    assert sum(ev.takeovers[DISENGAGEMENT]) >= 1


def test_the_watch_changes_no_score_and_counts_a_bus_that_will_not_move(held_out):
    scenes = list(held_out.nominal)
    plain = [s.score for s in run_split(ExpertPlanner(), scenes)]
    expert = evaluate_split(ExpertPlanner(), scenes)
    assert list(expert.scores) == plain  # the watch never touches the plans
    still = evaluate_split(StandStillPlanner(), scenes)
    # It stops and stands while the expert would go: the stall rule fires (3 s standing),
    # the driver takes the wheel in every scene, which the expert never needs as often.
    assert all(t >= 1 for t in still.takeovers)
    assert sum(expert.takeovers) < sum(still.takeovers)


def test_the_watch_refuses_a_planner_that_sees_the_future():
    import pytest

    class Oracle(StandStillPlanner):
        may_see_future = True

    with pytest.raises(ValueError, match="sees the future"):
        TakeoverWatch(Oracle(), 2)


def test_the_cache_keeps_the_per_scene_outcomes(held_out):
    from services.gate.eval_cache import EvaluationCache

    cache = EvaluationCache(4)
    first = evaluate_policy(StandStillPlanner(), held_out, cache=cache, policy_key="still")
    again = evaluate_policy(StandStillPlanner(), held_out, cache=cache, policy_key="still")
    assert again.cached == (DISENGAGEMENT, NOMINAL)
    assert again.takeovers == first.takeovers and again.at_fault == first.at_fault
    assert again.as_dict() == first.as_dict()


def test_the_expert_plans_a_scene_alone_as_in_its_batch(held_out):
    from dtccl.evaluation import evaluate_planner
    from services.gate.takeovers import rows_of

    class RowCheck(Planner):
        def __init__(self) -> None:
            super().__init__()
            self.expert, self.worst, self.calls = ExpertPlanner(), 0.0, 0

        def compute_planner_trajectories(self, inputs: PlannerInput):
            full = self.expert.compute_trajectories(inputs)
            if self.calls < 8:
                last = np.array([inputs.batch_size - 1])
                one = self.expert.compute_trajectories(rows_of(inputs, last))
                self.worst = max(self.worst, float(np.max(np.abs(one[0] - full[-1]))))
            self.calls += 1
            return full

    check = RowCheck()
    scenes = list(held_out.nominal)
    assert len(scenes) >= 2
    evaluate_planner(check, scenes, reactive=True)
    assert check.calls >= 8 and check.worst < 1e-9
