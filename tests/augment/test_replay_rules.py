"""The replay filter's rules on hand-made clips: when a clip can be replayed, how runs become
a verdict, how the scene is perturbed, and one short real replay whose first failure frame is
checked against the simulator's own rollout. No fleet drive: this file is what the mutation
run of ``services/augment/replay_filter.py`` selects (seconds per mutant)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from fleet_setup import StandStillPlanner

from dtccl import TRAJECTORY_STEPS
from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF, ClipMetadata, ClipRecord
from dtccl.fleet.mining import MiningRule
from dtccl.fleet.safety_driver import SafetyDriverConfig
from dtccl.planners.expert import ExpertPlanner
from dtccl.planners.keep_heading import KeepHeadingPlanner
from dtccl.sim.planner_interface import Planner, PlannerInput
from dtccl.sim.simulator import Simulator
from dtccl.world.scenes.types import EGO_V, EGO_X, EGO_Y, EGO_YAW
from services.augment.replay_filter import (
    CASUAL,
    KEPT,
    REASONS,
    UNUSABLE,
    ReplayConfig,
    ReplayVerdict,
    RunOutcome,
    check_replayable,
    perturbed_scenarios,
    replay_verdicts,
    unusable,
    verdict_of,
)


@pytest.fixture(scope="module")
def scene():
    """A nominal corridor scene (171 frames, 20 of history, 16 agents)."""
    from dtccl.generation.generator import generate_scenarios, split_specs

    return generate_scenarios(split_specs("nominal", 1, seed=7, routes=["corridor-main"]))[0]


def clip(scene, takeover: int | None = None, clip_id: str = "replay-rule", **meta) -> ClipRecord:
    """``scene`` as a clip: cruise from the replay start (its history) to ``takeover``
    (default: 60 frames in), off after it. Plans are not read by the replay: NaN."""
    t = scene.num_frames
    k = takeover if takeover is not None else scene.history_steps + 60
    status = np.where(np.arange(t) < k, STATUS_CRUISE, STATUS_OFF).astype(np.uint8)
    fields = dict(
        clip_id=clip_id, bus_id="bus-test", route=scene.route, network=scene.network,
        place=scene.place, scenario_kind=scene.kind, scenario_id=scene.id,
        policy_version="test@0", takeover_frame=k, takeover_time_ns=k * 100_000_000,
        start_time_ns=0, trigger_reason="stall", software_version="test",
    )  # fmt: skip
    fields.update(meta)
    plans = np.full((t, TRAJECTORY_STEPS, 3), np.nan)
    return ClipRecord(
        metadata=ClipMetadata(**fields),
        scenario=scene,
        status=status,
        trigger=np.zeros(t, dtype=np.uint8),
        planner_plans=plans,
        human_plans=plans.copy(),
    )


# ---------------------------------------------------------------------------------------------
# Which clips can be replayed


def test_a_clean_clip_is_replayable(scene) -> None:
    assert check_replayable(clip(scene)) is None
    # The smallest window the rule allows: exactly min_cruise cruise frames, min_off off frames.
    rule = MiningRule()
    h, t = scene.history_steps, scene.num_frames
    assert check_replayable(clip(scene, takeover=h + rule.min_cruise)) is None
    assert check_replayable(clip(scene, takeover=t - rule.min_off)) is None


def test_each_reason_a_clip_cannot_be_replayed_is_named(scene) -> None:
    rule = MiningRule()
    h, t = scene.history_steps, scene.num_frames
    base = clip(scene)
    k = base.metadata.takeover_frame

    def why(record, rule=None):
        return check_replayable(record, rule)

    no_history = replace(base, scenario=replace(scene, history_steps=0))
    assert why(no_history) == "no history before the replay start"
    assert why(clip(scene, takeover=h)) == (
        f"the takeover (frame {h}) is not after the replay start (frame {h})"
    )
    assert why(clip(scene, takeover=t)).startswith("the takeover (frame 171)")
    assert why(clip(scene, takeover=h + rule.min_cruise - 1)) == (
        f"only {rule.min_cruise - 1} cruise frames before the takeover, the rule needs "
        f"{rule.min_cruise}"
    )
    # The rule passed is the one used: a stricter one refuses the default clip.
    assert "the rule needs 61" in why(base, MiningRule(min_cruise=61))
    assert why(base, MiningRule(min_cruise=60)) is None
    status = base.status.copy()
    status[k - 1] = STATUS_OFF
    assert why(replace(base, status=status)) == "the pre-takeover window holds off frames"
    status = base.status.copy()
    status[h] = STATUS_OFF  # the very first frame of the window counts
    assert why(replace(base, status=status)) == "the pre-takeover window holds off frames"
    status = base.status.copy()
    status[k + rule.min_off - 1] = STATUS_CRUISE  # the last of the required off frames
    assert (
        why(replace(base, status=status))
        == f"fewer than {rule.min_off} off frames after the takeover"
    )
    status = base.status.copy()
    status[k + rule.min_off] = STATUS_CRUISE  # after them: the bus may cruise again
    assert why(replace(base, status=status)) is None
    short = clip(scene, takeover=t - rule.min_off + 1)
    assert why(short) == f"fewer than {rule.min_off} off frames after the takeover"
    for frame in (0, h):  # the history and the replay start must be finite
        ego = scene.ego_log.copy()
        ego[frame, EGO_V] = np.nan
        bad = replace(base, scenario=replace(scene, ego_log=ego))
        assert why(bad) == "non-finite bus states before the replay start"
    ego = scene.ego_log.copy()
    ego[h + 1, EGO_V] = np.inf  # after the replay start the simulator drives: not read
    assert why(replace(base, scenario=replace(scene, ego_log=ego))) is None


# ---------------------------------------------------------------------------------------------
# Runs → verdict


def _runs(*reasons: tuple[str, ...]) -> list[RunOutcome]:
    return [RunOutcome(i, r, 30 + i if r else None) for i, r in enumerate(reasons)]


def test_a_clip_is_kept_from_the_configured_share_of_failed_runs(scene) -> None:
    record = clip(scene, trigger_reason="ttc")
    config = ReplayConfig(runs=5, keep_fraction=0.6)
    assert config.failures_to_keep == 3
    three = _runs(("ttc",), ("ttc", "collision"), (), ("stall",), ())
    v = verdict_of(record, three, config)
    assert v.verdict == KEPT and v.failures == 3 and v.runs == 5
    # Most frequent first; a tie goes in REASONS order (collision before stall).
    assert v.reasons == (("ttc", 2), ("collision", 1), ("stall", 1))
    assert v.detail == "planner failed in 3 of 5 replays: ttc (2), collision (1), stall (1)"
    assert v.clip_id == "replay-rule" and v.trigger_reason == "ttc"
    assert v.outcomes == tuple(three)
    two = _runs(("ttc",), (), ("stall",), (), ())
    v = verdict_of(record, two, config)
    assert v.verdict == CASUAL and v.failures == 2
    assert v.detail == "casual: the planner failed in only 2 of 5 replays"
    assert v.reasons == (("ttc", 1), ("stall", 1))
    none = _runs((), (), (), (), ())
    v = verdict_of(record, none, config)
    assert v.verdict == CASUAL and v.failures == 0 and v.reasons == ()
    assert v.detail == "casual: the planner drove all 5 replays without a failure"
    # keep_fraction = 1: every run must fail.
    assert verdict_of(record, three, ReplayConfig(runs=5, keep_fraction=1.0)).verdict == CASUAL
    assert ReplayConfig(runs=5, keep_fraction=0.5).failures_to_keep == 3  # ceil(2.5)
    assert ReplayConfig(runs=3, keep_fraction=1.0).failures_to_keep == 3


def test_a_run_has_failed_when_it_has_a_reason() -> None:
    assert RunOutcome(0, ("stall",), 40).failed is True
    assert RunOutcome(0, (), None).failed is False


def test_the_verdict_document_has_every_field(scene) -> None:
    config = ReplayConfig(runs=2, keep_fraction=0.5)
    v = verdict_of(clip(scene), _runs(("clearance", "stall"), ()), config)
    assert v.as_dict() == {
        "clip_id": "replay-rule",
        "verdict": KEPT,
        "reasons": {"clearance": 1, "stall": 1},
        "failures": 1,
        "runs": 2,
        "detail": "planner failed in 1 of 2 replays: clearance (1), stall (1)",
        "trigger_reason": "stall",
        "outcomes": [
            {"run": 0, "reasons": ["clearance", "stall"], "first_failure_frame": 30},
            {"run": 1, "reasons": [], "first_failure_frame": None},
        ],
    }


def test_unusable_names_the_clip_and_the_reason(scene) -> None:
    by_id = unusable("clip-x", "no map")
    assert by_id == ReplayVerdict("clip-x", UNUSABLE, (), 0, 0, "unusable: no map")
    by_record = unusable(clip(scene, clip_id="clip-y"), "bad window")
    assert by_record.clip_id == "clip-y" and by_record.detail == "unusable: bad window"
    assert by_record.as_dict()["outcomes"] == [] and by_record.trigger_reason == ""


def test_the_config_names_each_bad_field() -> None:
    for kwargs, message in (
        ({"runs": 0}, "runs must be >= 1, got 0"),
        ({"keep_fraction": 0.0}, r"keep_fraction must be in \(0, 1\], got 0.0"),
        ({"keep_fraction": 1.01}, r"keep_fraction must be in \(0, 1\], got 1.01"),
        ({"ego_noise": (0.1, 0.1, 0.1)}, r"ego_noise must be 4 values >= 0, got \(0.1, 0.1, 0.1\)"),
        ({"ego_noise": (0.1, -0.1, 0.1, 0.1)}, "ego_noise must be 4 values >= 0"),
        ({"agent_speed_noise": -0.01}, r"^ReplayConfig\.agent_speed_noise must be >= 0$"),
    ):
        with pytest.raises(ValueError, match=message):
            ReplayConfig(**kwargs)
    # The edges that are allowed.
    ReplayConfig(runs=1, keep_fraction=1.0, ego_noise=(0.0, 0.0, 0.0, 0.0), agent_speed_noise=0.0)
    # The replay's safety driver never takes over at whim; the mining rule is the default.
    config = ReplayConfig()
    assert config.safety.discretionary_per_km == 0.0
    assert replace(
        config.safety, discretionary_per_km=SafetyDriverConfig().discretionary_per_km
    ) == (SafetyDriverConfig())
    assert config.mining == MiningRule() and config.reactive is True


# ---------------------------------------------------------------------------------------------
# Perturbations


def test_each_perturbation_stays_in_its_bounds_and_spans_them(scene) -> None:
    record = clip(scene)
    h = scene.history_steps
    config = ReplayConfig(runs=200, ego_noise=(0.2, 0.3, 0.02, 0.4), agent_speed_noise=0.1)
    runs = perturbed_scenarios(record, config, seed=5)
    assert len(runs) == 200 and runs[0] is scene
    base = scene.ego_log[h]
    cols = [EGO_X, EGO_Y, EGO_YAW, EGO_V]
    d = np.array([sc.ego_log[h, cols] - base[cols] for sc in runs[1:]])
    noise = np.array(config.ego_noise)
    assert np.all(np.abs(d) <= noise + 1e-12)
    # Uniform in ±noise: over 199 draws both signs and most of the range appear per axis.
    assert np.all(d.max(0) > 0.8 * noise) and np.all(d.min(0) < -0.8 * noise)
    # Each axis draws on its own: not one draw scaled four ways.
    u = d / noise
    assert not np.allclose(u[:, 0], u[:, 1]) and not np.allclose(u[:, 2], u[:, 3])
    moving = scene.behavior.desired_speed > 0  # padding agents want 0 m/s
    assert moving.sum() >= 10
    want = scene.behavior.desired_speed[moving]
    scale = np.array([sc.behavior.desired_speed[moving] / want for sc in runs[1:]])
    assert np.all(np.abs(scale - 1.0) <= 0.1 + 1e-12)
    assert scale.max() > 1.08 and scale.min() < 0.92
    # Each agent draws its own scale, and only frame h of the bus is touched.
    assert np.ptp(scale[0]) > 1e-3
    for sc in runs[1:4]:
        changed = np.any(sc.ego_log != scene.ego_log, axis=1)
        assert changed.nonzero()[0].tolist() == [h]
        assert np.array_equal(sc.ego_log[:, 4:], scene.ego_log[:, 4:])
        assert sc.agents is scene.agents and sc.history_steps == h
    # Seeded: the same seed the same scenes, another seed others.
    again = perturbed_scenarios(record, config, seed=5)
    other = perturbed_scenarios(record, config, seed=6)
    assert all(np.array_equal(a.ego_log, b.ego_log) for a, b in zip(runs, again, strict=True))
    assert not np.array_equal(runs[1].ego_log, other[1].ego_log)
    # The recorded scene is never edited.
    assert np.isfinite(scene.ego_log[h]).all() and record.scenario is scene


def test_a_perturbed_speed_never_goes_below_standing(scene) -> None:
    h = scene.history_steps
    ego = scene.ego_log.copy()
    ego[h, EGO_V] = 0.05
    slow = replace(clip(scene), scenario=replace(scene, ego_log=ego))
    config = ReplayConfig(runs=40, ego_noise=(0.0, 0.0, 0.0, 1.0))
    speeds = np.array([sc.ego_log[h, EGO_V] for sc in perturbed_scenarios(slow, config, 0)[1:]])
    assert speeds.min() == 0.0 and np.all(speeds >= 0.0) and speeds.max() > 0.5


def test_one_run_is_the_clip_alone(scene) -> None:
    assert perturbed_scenarios(clip(scene), ReplayConfig(runs=1), seed=0) == [scene]


# ---------------------------------------------------------------------------------------------
# A short real replay


def _standing_since(scene) -> int:
    """The frame from which the stand-still planner's bus stands (``<= stall_speed``), read
    from a plain rollout of the same scene."""
    result = Simulator().rollout(StandStillPlanner(), [scene], reactive=True)
    speed = result.ego[0, :, EGO_V]
    standing = speed <= SafetyDriverConfig().stall_speed
    return result.start_frame + int(np.argmax(standing))


def test_a_stalling_planner_is_kept_from_the_frame_its_stall_shows(scene) -> None:
    record = clip(scene)
    config = ReplayConfig(runs=1)
    (v,) = replay_verdicts([record], StandStillPlanner(), ExpertPlanner(), config=config)
    assert v.verdict == KEPT and v.failures == 1
    assert v.reasons == (("stall", 1),)
    (run,) = v.outcomes
    assert run.reasons == ("stall",)
    # The stall rule fires once the bus has stood for stall_time_s (3 s = 30 frames).
    frames = round(SafetyDriverConfig().stall_time_s / scene.dt)
    since = _standing_since(scene)
    assert since + frames - 2 <= run.first_failure_frame <= since + frames
    # The expert drives the same clip without a failure.
    (ok,) = replay_verdicts([record], ExpertPlanner(), ExpertPlanner(), config=config)
    assert ok.verdict == CASUAL and ok.outcomes[0].first_failure_frame is None


def test_clips_keep_their_order_whatever_their_groups(scene) -> None:
    h = scene.history_steps
    cut = replace(scene, history_steps=h + 20)  # another group: another replay start
    records = [
        clip(scene, clip_id="a"),
        clip(scene, takeover=h + 5, clip_id="b"),  # unusable
        replace(clip(scene, takeover=h + 60, clip_id="c"), scenario=cut),
        clip(scene, clip_id="d"),
    ]
    verdicts = replay_verdicts(records, StandStillPlanner(), ExpertPlanner(),
                               config=ReplayConfig(runs=1), seed=3)  # fmt: skip
    assert [v.clip_id for v in verdicts] == ["a", "b", "c", "d"]
    assert [v.verdict for v in verdicts] == [KEPT, UNUSABLE, KEPT, KEPT]
    assert verdicts[1].detail.startswith("unusable: only 5 cruise frames")
    # Same clip, same group, same seed: the same outcome; the later start fails later.
    assert verdicts[0].outcomes == verdicts[3].outcomes
    assert verdicts[2].outcomes[0].first_failure_frame > verdicts[0].outcomes[0].first_failure_frame
    # Every reason is one the filter knows, in its order.
    for v in verdicts:
        for o in v.outcomes:
            assert list(o.reasons) == sorted(o.reasons, key=REASONS.index)


class RowsStandStill(Planner):
    """Stands still on the batch rows ``rows`` and drives as the expert on the others: runs
    of one replay batch that fail and runs that do not."""

    name = "rows-stand-still"

    def __init__(self, rows: tuple[int, ...]) -> None:
        super().__init__()
        self.rows, self.expert, self.still = list(rows), ExpertPlanner(), StandStillPlanner()

    def compute_planner_trajectories(self, inputs: PlannerInput):
        plans = self.expert.compute_planner_trajectories(inputs)
        plans[self.rows] = self.still.compute_planner_trajectories(inputs)[self.rows]
        return plans


class BrokenPlanner(Planner):
    name = "broken"

    def compute_planner_trajectories(self, inputs: PlannerInput):
        raise RuntimeError("the planner broke")


@pytest.fixture(scope="module")
def red_light():
    """A corridor red-light scene: a planner blind to the light runs it and hits the cross
    traffic."""
    from dtccl.generation.generator import generate_scenarios, split_specs

    return generate_scenarios(split_specs("red_light", 1, seed=11, routes=["corridor-main"]))[0]


def test_each_run_is_judged_on_its_own_row_of_the_batch(scene) -> None:
    # Two clips of one group, two runs each: rows 0, 1 (clip a), 2, 3 (clip b). Only row 1
    # (clip a's first perturbed run) stands still.
    records = [clip(scene, clip_id="a"), clip(scene, clip_id="b")]
    config = ReplayConfig(runs=2, keep_fraction=0.5)
    a, b = replay_verdicts(records, RowsStandStill((1,)), ExpertPlanner(), config=config)
    assert [o.run for o in a.outcomes] == [0, 1] == [o.run for o in b.outcomes]
    assert a.outcomes[0].reasons == () and "stall" in a.outcomes[1].reasons
    assert [o.reasons for o in b.outcomes] == [(), ()]
    assert a.outcomes[0].first_failure_frame is None
    assert scene.history_steps < a.outcomes[1].first_failure_frame < scene.num_frames
    assert (a.verdict, b.verdict) == (KEPT, CASUAL)


def test_a_clip_that_fails_to_replay_is_unusable_with_the_error(scene) -> None:
    cut = replace(scene, history_steps=scene.history_steps + 20)
    records = [
        clip(scene, clip_id="a"),
        replace(clip(scene, takeover=scene.history_steps + 60, clip_id="b"), scenario=cut),
    ]
    verdicts = replay_verdicts(
        records, BrokenPlanner(), ExpertPlanner(), config=ReplayConfig(runs=1)
    )
    assert [v.clip_id for v in verdicts] == ["a", "b"]  # both groups get their verdict
    for v in verdicts:
        assert v.verdict == UNUSABLE and v.runs == 0
        assert v.detail == "unusable: replay failed: RuntimeError: the planner broke"


def test_a_clip_of_an_unknown_network_does_not_take_its_group_down(scene) -> None:
    lost = replace(clip(scene, clip_id="lost"), scenario=replace(scene, network="no-such-network"))
    good = clip(scene, clip_id="good")
    verdicts = replay_verdicts([lost, good], StandStillPlanner(), ExpertPlanner(),
                               config=ReplayConfig(runs=1))  # fmt: skip
    assert [(v.clip_id, v.verdict) for v in verdicts] == [("lost", UNUSABLE), ("good", KEPT)]
    assert verdicts[0].detail.startswith("unusable: unknown network 'no-such-network'; valid")


def test_the_replay_uses_the_configured_mining_rule(scene) -> None:
    strict = ReplayConfig(runs=1, mining=MiningRule(min_cruise=61))
    (v,) = replay_verdicts([clip(scene)], StandStillPlanner(), ExpertPlanner(), config=strict)
    assert v.verdict == UNUSABLE and "the rule needs 61" in v.detail


def test_one_frame_of_history_is_enough(scene) -> None:
    short = replace(scene, history_steps=1)
    assert check_replayable(replace(clip(scene, takeover=40), scenario=short)) is None


def test_the_seed_draws_each_clips_perturbations(scene) -> None:
    records = [clip(scene, clip_id="a"), clip(scene, clip_id="b")]
    config = ReplayConfig(runs=4, ego_noise=(0.5, 0.5, 0.05, 2.0))

    def frames(**kw):
        verdicts = replay_verdicts(
            records, StandStillPlanner(), ExpertPlanner(), config=config, **kw
        )
        return [[o.first_failure_frame for o in v.outcomes] for v in verdicts]

    default = frames()
    assert default == frames(seed=0)  # the default seed is 0, and the same seed repeats
    assert default != frames(seed=1)
    # The same clip twice in one batch: the first run is the clip for both, the perturbed
    # runs are each clip's own draws.
    a, b = default
    assert a[0] == b[0] and a[1:] != b[1:]


def test_a_planner_that_runs_the_light_fails_every_rule_it_breaks(red_light) -> None:
    h = red_light.history_steps
    record = clip(red_light, takeover=h + 40, trigger_reason="red_light")
    (v,) = replay_verdicts([record], KeepHeadingPlanner(), ExpertPlanner(),
                           config=ReplayConfig(runs=1))  # fmt: skip
    (run,) = v.outcomes
    # Nobody takes over in a replay: the bus goes on into the junction, hits the cross
    # traffic and leaves the road; the metrics say so, dated at the replay start.
    assert {"collision", "drivable_area", "ttc"} <= set(run.reasons)
    assert run.first_failure_frame == h
    assert v.reasons[0] == ("collision", 1) and v.verdict == KEPT


def test_the_replay_traffic_reacts_only_when_configured(red_light) -> None:
    h = red_light.history_steps
    record = clip(red_light, takeover=h + 40)

    def outcome(reactive: bool):
        config = ReplayConfig(runs=1, reactive=reactive)
        (v,) = replay_verdicts([record], StandStillPlanner(), ExpertPlanner(), config=config)
        return v.outcomes

    # The bus stands at the light: with reactive traffic the expert would go on where the bus
    # stands (a stall); logged traffic, which ignores the bus, plays the scene out otherwise.
    assert outcome(True)[0].reasons == ("stall",)
    assert outcome(True) != outcome(False)
