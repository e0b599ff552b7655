"""Properties of the triplets made from real clips (fleet clips and a red-light clip).

Positives pass the checker and keep the route; negatives fail it or lose the cue they
target; the label never reaches the features; the same seed gives the same triplets; the
shard round-trips exactly.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dtccl.planners.learned.batch_keys import FEATURE_KEYS, TARGET_KEYS, TARGET_TRAJECTORY
from dtccl.planners.learned.features import FeatureBuilder, world_to_ego
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.simulator import Simulator
from dtccl.world.map.types import LIGHT_RED
from services.augment import negatives as neg
from services.augment import positives as pos
from services.augment.interaction import InteractionConfig, find_lead
from services.augment.pipeline import AugmentConfig, augment_clips
from services.augment.safety_check import (
    CHECK_COLLISION,
    CHECK_DRIVABLE,
    AgentFutures,
    check_trajectories,
)
from services.augment.triplets import ROLES, ShardError, read_shard, write_shard

CFG = AugmentConfig()


def observe(scenario):
    sim = Simulator()
    state = sim.reset([scenario])
    inputs = sim.planner_input(state)
    return inputs, AgentFutures.from_batch(state.batch, state.frame, CFG.future_steps)


def test_every_used_frame_gives_one_triplet_with_model_ready_arrays(augmented, records) -> None:
    assert [c.clip_id for c in augmented.clips] == [r.metadata.clip_id for r in records]
    assert all(c.verdict.usable for c in augmented.clips)
    n = len(augmented.batch)
    assert n == len(augmented.triplets) >= 12
    for clip, record in zip(augmented.clips, records, strict=True):
        window = range(record.scenario.history_steps, record.metadata.takeover_frame, CFG.stride)
        used = [t.frame for t in clip.triplets] + [s.frame for s in clip.skipped]
        assert sorted(used) == list(window)  # every selected frame is used or explained
    b = augmented.batch
    for role in ROLES:
        assert set(b.features(role)) == set(FEATURE_KEYS)
        assert all(len(a) == n for a in b.features(role).values())
    for targets in (b.anchor_targets, b.positive_targets):
        assert set(targets) == set(TARGET_KEYS) and targets[TARGET_TRAJECTORY].shape == (n, 80, 4)
    assert [t.index for t in augmented.triplets] == list(range(n))


def test_features_are_those_of_each_variant_scene_alone(augmented) -> None:
    """The batched build equals the builder on the variant's own scene at its "now"."""
    builder = FeatureBuilder(CFG.feature_config)
    for t in augmented.triplets[::4]:
        for v in t.variants():
            inputs, _ = observe(v.scenario)
            alone = builder.build(inputs)
            for key in FEATURE_KEYS:
                np.testing.assert_array_equal(
                    alone[key][0], augmented.batch.features(v.role)[key][t.index], err_msg=key
                )


def test_targets_are_the_labels_in_the_variant_s_ego_frame(augmented) -> None:
    b = augmented.batch
    for t in augmented.triplets[::3]:
        for v, targets in ((t.anchor, b.anchor_targets), (t.positive, b.positive_targets)):
            ego = v.scenario.ego_log[v.scenario.history_steps][None]
            want = world_to_ego(v.plan[None], ego)[0].astype(np.float32)
            np.testing.assert_allclose(targets[TARGET_TRAJECTORY][t.index], want, atol=1e-5)


def test_positives_pass_the_checker_and_keep_the_route(augmented) -> None:
    for t in augmented.triplets:
        p, a = t.positive, t.anchor
        assert p.check["failed"] == []
        inputs, futures = observe(p.scenario)
        report = check_trajectories(inputs, p.plan[None], futures, CFG.check)
        assert report.passed[0], (t.clip_id, t.frame, report.row(0))
        assert p.scenario.reference is a.scenario.reference and p.scenario.route == a.scenario.route
        # On the route now and at the plan's end: within its drivable clearances.
        frame = RouteFrame.from_input(inputs)
        s, d = frame.project_ego(inputs.ego)
        left, right = frame.sample_fields(s, ("left_clearance", "right_clearance"))
        assert -right[0] < d[0] < left[0]
        if p.operator == pos.EGO_PERTURBATION:
            assert not np.allclose(p.plan, a.plan)  # the expert's recovery, not the anchor's
            assert p.params["delta"] != [0.0, 0.0, 0.0, 0.0]
        else:
            dropped = set(p.params["dropped"])
            assert dropped and not dropped & set(p.scenario.agents.ids)
            assert pos.plan_change(p.plan, a.plan, CFG.interaction.steps) <= 0.5


def test_negatives_fail_the_checker_or_lose_their_cue(augmented) -> None:
    seen = set()
    for t in augmented.triplets:
        n, a = t.negative, t.anchor
        seen.add(n.operator)
        inputs, futures = observe(n.scenario)
        bits = int(check_trajectories(inputs, n.plan[None], futures, CFG.check).failed[0])
        if n.operator == neg.LEAD_INSERTION:
            assert bits & CHECK_COLLISION and neg.INSERTED_ID in n.scenario.agents.ids
            lead, _ = find_lead(inputs, RouteFrame.from_input(inputs), InteractionConfig())
            assert n.scenario.agents.ids[lead[0]] == neg.INSERTED_ID  # it is the lead now
        elif n.operator == neg.EGO_PERTURBATION:
            assert bits & (CHECK_COLLISION | CHECK_DRIVABLE)
        elif n.operator in (neg.LEAD_REMOVAL, neg.INTERACTIVE_DROPOUT):
            removed = set(n.params["removed"])
            assert removed and not removed & set(n.scenario.agents.ids)
            assert removed <= set(a.scenario.agents.ids)
        else:
            assert n.operator == neg.LIGHT_INVERSION
            a_inputs, _ = observe(a.scenario)
            assert (a_inputs.stop_state == LIGHT_RED).any()
            assert not (inputs.stop_state == LIGHT_RED).any()  # the red is gone
    # The clips hold several situations: more than two kinds of negative, the light among them.
    assert neg.LIGHT_INVERSION in seen and len(seen) >= 4, seen


def test_operators_rotate_over_the_frames(augmented) -> None:
    for clip in augmented.clips:
        assert len({t.positive.operator for t in clip.triplets}) >= 1
    negs = [t.negative.operator for t in augmented.triplets]
    assert len(set(negs)) >= 3
    # Frames next to each other rarely repeat the first choice: count changes.
    changes = sum(
        x != y
        for c in augmented.clips
        for x, y in zip(
            [t.negative.operator for t in c.triplets],
            [t.negative.operator for t in c.triplets][1:],
            strict=False,
        )
    )
    assert changes >= len(augmented.clips)


def test_the_label_never_reaches_the_features(records) -> None:
    """Scramble the human's plans and everything after each frame: the anchor features
    (and every variant's, rebuilt from its scene) stay the same."""
    record = records[0]
    base = augment_clips([record], seed=0)
    sc = record.scenario
    rng = np.random.default_rng(0)
    human = record.human_plans + rng.normal(0.0, 2.0, record.human_plans.shape)
    # The future of the scene after the last used frame's "now" changes too.
    last = max(t.frame for t in base.triplets)
    ego = sc.ego_log.copy()
    ego[last + 1 :, :2] += 3.0
    agents = replace(sc.agents, xy=sc.agents.xy.copy())
    agents.xy[:, last + 1 :] += 5.0
    scrambled = replace(record, human_plans=human, scenario=replace(sc, ego_log=ego, agents=agents))
    other = augment_clips([scrambled], seed=0)
    assert [t.frame for t in other.triplets] == [t.frame for t in base.triplets]
    for key in FEATURE_KEYS:
        np.testing.assert_array_equal(other.batch.anchor[key], base.batch.anchor[key], err_msg=key)
    assert not np.allclose(
        other.batch.anchor_targets[TARGET_TRAJECTORY], base.batch.anchor_targets[TARGET_TRAJECTORY]
    )
    # Every variant's features come from its scene up to "now": scramble the rest, same.
    builder = FeatureBuilder(CFG.feature_config)
    for t in base.triplets[:2]:
        for v in t.variants():
            h = v.scenario.history_steps
            log = v.scenario.ego_log.copy()
            log[h + 1 :, :3] += 7.0
            ag = replace(v.scenario.agents, xy=v.scenario.agents.xy.copy())
            ag.xy[:, h + 1 :] += 7.0
            inputs, _ = observe(replace(v.scenario, ego_log=log, agents=ag))
            feats = builder.build(inputs)
            for key in FEATURE_KEYS:
                np.testing.assert_array_equal(
                    feats[key][0], base.batch.features(v.role)[key][t.index]
                )


def test_same_seed_same_triplets_other_seed_other_draws(records, augmented) -> None:
    again = augment_clips(records, seed=0)
    for role in ("anchor", "positive", "negative", "anchor_targets", "positive_targets"):
        for key, value in getattr(augmented.batch, role).items():
            np.testing.assert_array_equal(getattr(again.batch, role)[key], value, err_msg=key)
    assert again.batch.negative_ops == augmented.batch.negative_ops
    assert [t.summary() for t in again.triplets] == [t.summary() for t in augmented.triplets]
    # One clip alone draws what it drew in company.
    alone = augment_clips(records[1:2], seed=0)
    mine = [t for t in augmented.triplets if t.clip_id == records[1].metadata.clip_id]
    assert [t.summary()["positive"] for t in alone.triplets] == [
        t.summary()["positive"] for t in mine
    ]
    other = augment_clips(records, seed=1)
    assert [t.summary() for t in other.triplets] != [t.summary() for t in augmented.triplets]


def test_the_shard_round_trips_exactly_and_atomically(augmented, tmp_path) -> None:
    path = write_shard(augmented.batch, tmp_path / "round" / "triplets.safetensors")
    assert [p.name for p in path.parent.iterdir()] == ["triplets.safetensors"]  # no temp left
    back = read_shard(path)
    assert back.feature_config == augmented.batch.feature_config
    assert back.clip_ids == augmented.batch.clip_ids
    assert back.positive_ops == augmented.batch.positive_ops
    np.testing.assert_array_equal(back.frames, augmented.batch.frames)
    for role in ("anchor", "positive", "negative", "anchor_targets", "positive_targets"):
        for key, value in getattr(augmented.batch, role).items():
            got = getattr(back, role)[key]
            assert got.dtype == value.dtype
            np.testing.assert_array_equal(got, value)
    (tmp_path / "junk.safetensors").write_bytes(b"not a shard")
    with pytest.raises(ShardError, match="junk"):
        read_shard(tmp_path / "junk.safetensors")


def test_variant_scenes_save_and_render(augmented, tmp_path) -> None:
    from dtccl.world.scenes.serialization import load_scenario
    from services.augment.render import render_triplet
    from services.augment.triplets import save_variants

    t = next(x for x in augmented.triplets if x.negative.operator == neg.LEAD_INSERTION)
    paths = save_variants([t], tmp_path / "variants")
    assert len(paths) == 3
    loaded = load_scenario(paths[2])
    assert neg.INSERTED_ID in loaded.agents.ids
    out = render_triplet(t, tmp_path / "triplet.png", panel_px=300)
    from PIL import Image

    with Image.open(out) as img:
        assert img.size == (900, 300)
