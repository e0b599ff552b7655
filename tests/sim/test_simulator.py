"""The batched closed-loop simulator on generated corridor scenarios."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from dtccl.planners.expert import ExpertPlanner
from dtccl.sim.simulator import Simulator


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator()


@pytest.mark.parametrize("reactive", [False, True])
def test_batched_equals_one_at_a_time(sim, corridor_scenarios, reactive):
    # Three scenarios of different agent counts (so padding differs), over the last 5 s.
    scenarios = corridor_scenarios[1:4]
    start = scenarios[0].num_frames - 51
    batched = sim.rollout(ExpertPlanner(), scenarios, reactive=reactive, start_frame=start)
    for b, sc in enumerate(scenarios):
        single = sim.rollout(ExpertPlanner(), [sc], reactive=reactive, start_frame=start)
        a = sc.agents.num_agents
        np.testing.assert_allclose(single.ego[0], batched.ego[b], rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            single.agent_xy[0, :a], batched.agent_xy[b, :a], rtol=0, atol=1e-9
        )
        np.testing.assert_array_equal(single.agent_valid[0, :a], batched.agent_valid[b, :a])


@pytest.mark.parametrize("reactive", [False, True])
def test_expert_rerun_reproduces_its_log(sim, corridor_scenarios, reactive):
    """The log *is* the expert driving the scene: re-running the expert from "now" (log
    replay or IDM re-simulation from the logged state) must give the log back exactly."""
    scenarios = [s for s in corridor_scenarios if s.kind != "bus_stop_departure"]
    result = sim.rollout(ExpertPlanner(), scenarios, reactive=reactive)
    for b, sc in enumerate(scenarios):
        h = sc.history_steps
        np.testing.assert_allclose(result.ego[b], sc.ego_log[h:], rtol=0, atol=1e-6)
        a = sc.agents.num_agents
        valid = sc.agents.valid[:, h:]
        np.testing.assert_allclose(
            result.agent_xy[b, :a][valid], sc.agents.xy[:, h:][valid], rtol=0, atol=1e-6
        )


def test_step_is_pure(sim, corridor_scenarios):
    state = sim.reset(corridor_scenarios[:2])
    before = (state.ego.copy(), state.agent_xy.copy(), state.ego_history.copy(), state.frame)
    traj = ExpertPlanner().compute_trajectories(sim.planner_input(state))
    nxt = sim.step(state, traj)
    assert nxt is not state and nxt.frame == state.frame + 1
    np.testing.assert_array_equal(state.ego, before[0])
    np.testing.assert_array_equal(state.agent_xy, before[1])
    np.testing.assert_array_equal(state.ego_history, before[2])
    assert state.frame == before[3]
    # Same input, same output: the simulator keeps nothing between calls.
    again = sim.step(state, traj)
    np.testing.assert_array_equal(again.ego, nxt.ego)
    np.testing.assert_array_equal(nxt.ego_history[:, -1], nxt.ego)
    np.testing.assert_array_equal(nxt.ego_history[:, :-1], state.ego_history[:, 1:])


def test_reset_and_rollout_shapes(sim, corridor_scenarios):
    scenarios = corridor_scenarios[:3]
    state = sim.reset(scenarios)
    h = scenarios[0].history_steps
    a = max(s.agents.num_agents for s in scenarios)
    assert state.frame == h
    assert state.ego.shape == (3, 6)
    assert state.ego_history.shape == (3, h + 1, 6)
    assert state.agent_xy.shape == (3, a, 2)
    assert state.agent_history_xy.shape == (3, a, h + 1, 2)
    result = sim.rollout(ExpertPlanner(), scenarios, keep_plans=True)
    f = scenarios[0].num_frames - h
    assert result.ego.shape == (3, f, 6)
    assert result.agent_xy.shape == (3, a, f, 2)
    assert result.plans.shape == (3, f - 1, 80, 3)


def test_step_after_the_last_frame_is_refused(sim, corridor_scenarios):
    sc = corridor_scenarios[0]
    state = sim.reset([sc], start_frame=sc.num_frames - 2)
    traj = ExpertPlanner().compute_trajectories(sim.planner_input(state))
    last = sim.step(state, traj)
    assert last.done
    with pytest.raises(ValueError, match="last"):
        sim.step(last, traj)


def test_a_learned_planner_may_not_see_the_future(sim, corridor_scenarios):
    from dtccl.sim.planner_interface import Planner

    class Peeker(Planner):
        name = "peeker"

        def compute_planner_trajectories(self, inputs):
            return np.zeros((inputs.batch_size, 80, 3))

    state = sim.reset(corridor_scenarios[:1])
    with pytest.raises(PermissionError, match="future"):
        Peeker().compute_trajectories(sim.planner_input(state, with_future=True))
    assert sim.planner_input(state).future is None


def test_the_interface_checks_outputs_and_keeps_a_bounded_record_of_calls(corridor_scenarios):
    from dtccl.sim.planner_interface import Planner, PlannerOutputError

    class Still(Planner):
        CALLS_TIMED = 3

        def __init__(self, steps: int = 80) -> None:
            super().__init__()
            self.steps = steps

        def compute_planner_trajectories(self, inputs):
            return np.zeros((inputs.batch_size, self.steps, 3))

    sim = Simulator()
    inputs = sim.planner_input(sim.reset(corridor_scenarios[:2]))
    planner = Still()
    for _ in range(5):
        assert planner.compute_trajectories(inputs).shape == (2, 80, 3)
    assert len(planner.call_seconds) == 3  # the last three calls, not all of them
    with pytest.raises(PlannerOutputError, match=r"returned shape \(2, 79, 3\), want \(2, 80, 3\)"):
        Still(steps=79).compute_trajectories(inputs)


def test_nearest_path_point_is_the_brute_force_one():
    from dtccl.sim.simulator import nearest_path_point

    rng = np.random.default_rng(2)
    b, a, p = 3, 5, 40
    path_xy = np.cumsum(rng.normal(size=(b, a, p, 2)), axis=2)
    path_len = rng.integers(0, p + 1, (b, a))
    xy = rng.normal(scale=5.0, size=(b, a, 2))
    got = nearest_path_point(path_xy, path_len, xy)
    d = np.linalg.norm(path_xy - xy[:, :, None], axis=-1)
    d = np.where(np.arange(p) < path_len[..., None], d, np.inf)
    np.testing.assert_array_equal(got, np.argmin(d, axis=-1))


def test_batch_paths_are_padded_on_first_use(corridor_scenarios):
    from dtccl.sim.batch import batch_scenarios

    batch = batch_scenarios(corridor_scenarios[:3])
    assert "path_xy" not in vars(batch)  # log replay never builds them
    path_xy = batch.path_xy
    assert path_xy is batch.path_xy
    for i, sc in enumerate(corridor_scenarios[:3]):
        own = sc.behavior.path_xy
        n_a, n_p = own.shape[:2]
        np.testing.assert_array_equal(path_xy[i, :n_a, :n_p], own)
        np.testing.assert_array_equal(
            path_xy[i, :n_a, n_p:], np.repeat(own[:, -1:], path_xy.shape[2] - n_p, 1)
        )


def test_allocator_tuning_is_idempotent():
    from dtccl.allocator import keep_freed_memory

    first = keep_freed_memory()
    assert keep_freed_memory() == first  # once per process; the same answer after


def test_the_library_never_tunes_the_allocator(corridor_scenarios, monkeypatch):
    """A rollout leaves the process's malloc settings alone (no libc loaded to call
    ``mallopt``): only a program opts in, with ``dtccl.allocator.keep_freed_memory``."""
    import ctypes

    import dtccl.allocator as allocator

    loaded = []
    monkeypatch.setattr(allocator, "_ALLOCATOR_TUNED", False)
    monkeypatch.setattr(ctypes, "CDLL", lambda name, *a, **k: loaded.append(name))
    start = corridor_scenarios[0].num_frames - 3
    Simulator().rollout(ExpertPlanner(), corridor_scenarios[:1], start_frame=start)
    assert loaded == []
    if sys.platform.startswith("linux"):  # the recorder sees a program's opt-in
        monkeypatch.delenv("DTCCL_MALLOC_DEFAULT", raising=False)
        allocator.keep_freed_memory()
        assert loaded == ["libc.so.6"]
