"""Scene edits and operator pieces on the tiny hand-made scene (tests/conftest.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dtccl import TRAJECTORY_STEPS
from dtccl.sim.planner_interface import TRAJECTORY_TIMES
from dtccl.vehicle import BUS
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED
from services.augment import negatives as neg
from services.augment import positives as pos
from services.augment.scenes import (
    append_agent,
    crop,
    moved_pose,
    perturb_ego,
    select_agents,
    states_from_poses,
    transport,
    with_plan,
)


@pytest.fixture(scope="module")
def anchor(tiny_scenario):
    """The tiny scene at frame 40, its plan: straight on at 8 m/s."""
    sc = crop(tiny_scenario, 40, 20, "tiny@40")
    h = sc.history_steps
    plan = np.stack(
        [
            sc.ego_log[h, 0] + 8.0 * TRAJECTORY_TIMES,
            np.zeros(TRAJECTORY_STEPS),
            np.zeros(TRAJECTORY_STEPS),
        ],
        -1,
    )
    return with_plan(sc, plan, BUS), plan


def test_crop_puts_now_at_history_steps_and_pads_past_the_log(tiny_scenario) -> None:
    sc = crop(tiny_scenario, 100, 20, "x")
    sc.validate()
    assert sc.num_frames == 20 + 1 + 80 and sc.history_steps == 20
    np.testing.assert_array_equal(sc.ego_log[20], tiny_scenario.ego_log[100])
    # 100 + 80 runs past the 171-frame log: agents are invalid there, lights held.
    assert not sc.agents.valid[:, 20 + 71 :].any()
    assert (sc.light_states[:, -1] == tiny_scenario.light_states[:, -1]).all()
    early = crop(tiny_scenario, 5, 20, "y")
    assert not early.agents.valid[:, :15].any()


def test_with_plan_writes_the_plan_after_now_only(anchor) -> None:
    sc, plan = anchor
    h = sc.history_steps
    np.testing.assert_allclose(sc.ego_log[h + 1 :, :3], plan[: sc.num_frames - h - 1])
    np.testing.assert_allclose(sc.ego_log[h + 1 :, 3], 8.0, atol=1e-9)
    states = states_from_poses(sc.ego_log[h], plan, BUS)
    assert np.allclose(states[:, 4], 0.0, atol=1e-9) and np.allclose(states[:, 5], 0.0)


def test_perturbation_moves_now_in_the_ego_frame_and_carries_the_history(anchor) -> None:
    sc, _ = anchor
    h = sc.history_steps
    delta = np.array([1.0, 0.4, 0.05, -1.0])
    moved = perturb_ego(sc, delta)
    np.testing.assert_allclose(moved.ego_log[h, :3], moved_pose(sc.ego_log[h, :3], delta))
    assert moved.ego_log[h, 3] == pytest.approx(sc.ego_log[h, 3] - 1.0)
    # The history arrives at the new pose the way the old one arrived at the old pose.
    back = transport(moved.ego_log[: h + 1, :3], moved.ego_log[h, :3], sc.ego_log[h, :3])
    np.testing.assert_allclose(back, sc.ego_log[: h + 1, :3], atol=1e-9)
    np.testing.assert_array_equal(moved.ego_log[h + 1 :], sc.ego_log[h + 1 :])


def test_agent_rows_are_removed_and_added_consistently(anchor) -> None:
    sc, _ = anchor
    keep = np.array([True, False, True])
    fewer = select_agents(sc, keep)
    fewer.validate()
    assert fewer.agents.ids == ("car_0", "cone_0")
    np.testing.assert_array_equal(fewer.agents.xy[1], sc.agents.xy[2], strict=True)
    t = sc.num_frames
    more = append_agent(sc, "new", 0, (4.6, 1.9), np.zeros((t, 2)), np.zeros(t), np.full(t, 2.0))
    more.validate()
    assert more.agents.ids[-1] == "new" and more.agents.valid[-1].all()
    assert not more.behavior.reactive[-1] and more.behavior.path_len[-1] == 0


def test_dropout_drops_at_least_one_and_only_droppable_agents() -> None:
    cfg = pos.PositiveConfig()
    droppable = np.array([True, False, True, True])
    mask = pos.dropout_mask(np.array([0.9, 0.0, 0.8, 0.7]), droppable, cfg)
    assert mask.tolist() == [False, False, False, True]  # none below 0.5: the smallest one
    assert not pos.dropout_mask(np.zeros(4), np.zeros(4, bool), cfg).any()
    assert not (
        pos.dropout_mask(np.random.default_rng(0).random(4), droppable, cfg) & ~droppable
    ).any()


def test_positive_backoff_halves_the_same_draw() -> None:
    cfg = pos.PositiveConfig()
    unit = pos.draw_unit(np.random.default_rng(3))
    first, third = pos.perturbation(unit, cfg, 0), pos.perturbation(unit, cfg, 2)
    np.testing.assert_allclose(third, first / 4)
    assert np.all(np.abs(first) <= np.asarray(cfg.perturbation))


def test_inserted_lead_is_ahead_now_and_met_by_the_plan(anchor) -> None:
    sc, plan = anchor
    cfg = neg.NegativeConfig()
    draws = neg.NegativeDraws(0.5, True, 2.0, 0.5, np.zeros(4), np.ones(4))
    track = neg.insertion_track(sc, plan, draws, cfg, BUS, 3.0, np.inf)
    assert track is not None
    xy, yaw, speed, params = track
    h = sc.history_steps
    rear_gap = xy[h, 0] - cfg.insert_size[0] / 2 - (sc.ego_log[h, 0] + BUS.front_offset)
    assert rear_gap == pytest.approx(params["gap_m"], abs=1e-3) and rear_gap >= cfg.insert_min_gap
    assert speed[h] == pytest.approx(4.0, abs=0.2) and speed[-1] == 0.0  # braking to a stand
    assert np.allclose(xy[:, 1], 0.0) and np.allclose(yaw, 0.0)
    # A real lead 5 m ahead leaves no room for a 4.6 m car 3 m ahead of the bus.
    assert neg.insertion_track(sc, plan, draws, cfg, BUS, 3.0, 5.0) is None
    # A bus that stands cannot be made to run into anything.
    slow = perturb_ego(sc, np.array([0.0, 0.0, 0.0, -8.0]))
    assert neg.insertion_track(slow, plan, draws, cfg, BUS, 3.0, np.inf) is None


def test_large_perturbation_grows_per_try() -> None:
    cfg = neg.NegativeConfig()
    draws = neg.draw(np.random.default_rng(1), cfg)
    a, b = neg.large_perturbation(draws, cfg, 0), neg.large_perturbation(draws, cfg, 1)
    np.testing.assert_allclose(b, a * cfg.growth)
    assert np.all(np.abs(a) >= np.asarray(cfg.large_min) - 1e-12)


def test_light_inversion_turns_the_red_green_only(tiny_scenario) -> None:
    sc = neg.light_inverted(tiny_scenario, 0)
    was_red = tiny_scenario.light_states[0] == LIGHT_RED
    assert (sc.light_states[0][was_red] == LIGHT_GREEN).all()
    np.testing.assert_array_equal(
        sc.light_states[0][~was_red], tiny_scenario.light_states[0][~was_red]
    )


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: pos.PositiveConfig(operators=("teleport",)), "unknown"),
        (lambda: pos.PositiveConfig(max_tries=0), "max_tries"),
        (lambda: pos.PositiveConfig(backoff=1.0), "backoff"),
        (lambda: neg.NegativeConfig(speed_fraction=(0.9, 0.1)), "speed_fraction"),
        (lambda: neg.NegativeConfig(growth=0.5), "growth"),
        (lambda: neg.NegativeConfig(operators=()), "operators"),
    ],
)
def test_operator_configs_check_themselves(make, match) -> None:
    with pytest.raises(ValueError, match=match):
        make()
