"""The variants of every used frame, batched over the frames of all clips: anchors observed once
(their roles, lead and red light ahead), then positives and negatives operator by operator in
a seeded rotation, each try through one ``Simulator.reset``, one expert call and one safety
check for the whole batch (``services.augment.pipeline``'s steps 2 and 3)."""

from __future__ import annotations

import logging
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dtccl.clips.record import ClipRecord
from dtccl.geometry import FloatArray
from dtccl.planners.expert import plan_expert
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.batch import ScenarioBatch
from dtccl.sim.planner_interface import PlannerInput
from dtccl.sim.simulator import Simulator
from dtccl.vehicle import BUS
from dtccl.world.scenes.types import Scenario
from services.augment import negatives as neg
from services.augment import positives as pos
from services.augment.config import AugmentConfig
from services.augment.interaction import SceneRoles, route_path, scene_roles
from services.augment.safety_check import (
    CHECK_COLLISION,
    CHECK_DRIVABLE,
    AgentFutures,
    SafetyReport,
    check_trajectories,
)
from services.augment.scenes import FUTURE_FRAMES, crop, moved_pose, transport, with_plan
from services.augment.triplets import (
    NEGATIVE,
    POSITIVE,
    Variant,
)

log = logging.getLogger(__name__)


@dataclass
class FrameItem:
    """One used frame while its triplet is being made."""

    clip: int
    clip_id: str
    frame: int
    anchor: Scenario
    plan: FloatArray  # the anchor's label: the human's plan at the frame
    drive: FloatArray  # (80, 3): what the bus really drove after the frame
    pos_unit: FloatArray
    drop_u: FloatArray  # (A,) uniforms for the agent dropout
    neg_draws: neg.NegativeDraws
    pos_offset: int
    neg_offset: int
    index: int  # among the clip's used frames
    row: int = -1  # in the anchors' batch (and route frame)
    # Filled from the anchors' observation:
    keep: np.ndarray | None = None
    interactive: np.ndarray | None = None
    lead: int = -1
    lead_gap: float = np.inf
    red_row: int = -1
    red_gap: float = np.inf
    insertion: tuple | None = None
    anchor_check: dict | None = None
    # Operators still to try, and the current try:
    pos_ops: list[str] = field(default_factory=list)
    neg_ops: list[str] = field(default_factory=list)
    attempt: int = 0
    failures: list[str] = field(default_factory=list)
    positive: Variant | None = None
    negative: Variant | None = None
    # The expert's plan in the negative scene, whether it passed the checker (an action
    # label) and whether it differs from the anchor's label (a distinct action).
    negative_expert: FloatArray | None = None
    negative_labeled: bool = False
    negative_distinct: bool = True


@dataclass(frozen=True)
class Observed:
    """Variant scenes as the planner and the checker see them at "now"."""

    batch: ScenarioBatch
    inputs: PlannerInput
    futures: AgentFutures
    frame: RouteFrame


def observe_scenes(
    scenes: Sequence[Scenario], steps: int, frame: RouteFrame | None = None
) -> Observed:
    """Reset the simulator on ``scenes``; ``frame``: their route frame when known (a
    variant's route is its anchor's: ``frame_rows`` of the anchors' frame), else built."""

    sim = Simulator()
    state = sim.reset(list(scenes))
    inputs = sim.planner_input(state)
    futures = AgentFutures.from_batch(state.batch, state.frame, steps)
    return Observed(state.batch, inputs, futures, frame or RouteFrame.from_input(inputs))


def frame_rows(frame: RouteFrame, rows: Sequence[int]) -> RouteFrame | None:
    """Rows of a route frame (its lazily built tables are rebuilt for the subset); ``None``
    when a row is a fallback road, which depends on the ego's pose, not on the route."""
    idx = np.asarray(rows, dtype=np.int64)
    if frame.fallback[idx].any():
        return None
    return RouteFrame(
        s=frame.s[idx],
        xy=frame.xy[idx],
        yaw=frame.yaw[idx],
        speed_limit=frame.speed_limit[idx],
        left_clearance=frame.left_clearance[idx],
        right_clearance=frame.right_clearance[idx],
        n_valid=frame.n_valid[idx],
        fallback=frame.fallback[idx],
        extra=tuple(x[idx] for x in frame.extra),
    )


def check_plans(obs: Observed, plans: FloatArray, cfg: AugmentConfig) -> SafetyReport:
    return check_trajectories(obs.inputs, plans, obs.futures, cfg.check, obs.frame)


def rotation(ops: Sequence[str], offset: int, index: int) -> list[str]:
    """``ops`` (those that apply at a frame) starting at ``(offset + index) mod n``: frame
    ``index``'s order of preference. Rotating over the applicable ones (not over all, then
    skipping) keeps neighbouring frames from falling through to the same operator."""
    if not ops:
        return []
    start = (offset + index) % len(ops)
    return list(ops[start:]) + list(ops[:start])


def anchor_items(
    clip: int, record: ClipRecord, frames: Sequence[int], cfg: AugmentConfig, seed: int
) -> list[FrameItem]:
    sc = record.scenario
    clip_id = record.metadata.clip_id
    key = zlib.crc32(clip_id.encode("utf-8"))
    clip_rng = np.random.default_rng([seed, key])
    pos_offset = int(clip_rng.integers(len(cfg.positive.operators)))
    neg_offset = int(clip_rng.integers(len(cfg.negative.operators)))
    h = cfg.feature_config.history_steps
    items = []
    for i, f in enumerate(frames):
        rng = np.random.default_rng([seed, key, f])
        plan = np.asarray(record.human_plans[f], dtype=np.float64)
        anchor = with_plan(crop(sc, f, h, f"{clip_id}@f{f:03d}/anchor"), plan, BUS)
        idx = np.minimum(np.arange(f + 1, f + 1 + FUTURE_FRAMES), sc.num_frames - 1)
        items.append(
            FrameItem(
                clip=clip,
                clip_id=clip_id,
                frame=f,
                anchor=anchor,
                plan=plan,
                drive=sc.ego_log[idx, :3],
                pos_unit=pos.draw_unit(rng),
                drop_u=rng.random(sc.agents.num_agents),
                neg_draws=neg.draw(rng, cfg.negative),
                pos_offset=pos_offset,
                neg_offset=neg_offset,
                index=i,
            )
        )
    return items


def observe_anchors(items: list[FrameItem], cfg: AugmentConfig) -> RouteFrame:
    """Roles, red lights, insertion places and the anchors' own check; operator orders.
    Returns the anchors' route frame (row ``it.row``)."""
    obs = observe_scenes([it.anchor for it in items], cfg.future_steps)
    plans = np.stack([it.plan for it in items])
    expert = plan_expert(obs.inputs)
    icfg = cfg.interaction
    ahead = route_path(obs.inputs, obs.frame, FUTURE_FRAMES, icfg.route_speed, icfg.dt)
    paths = np.stack([plans, np.stack([it.drive for it in items]), ahead], 1)  # (B, 3, 80, 3)
    roles: SceneRoles = scene_roles(
        obs.inputs, obs.futures, paths, cfg.interaction, obs.frame, expert
    )
    red_row, red_gap = neg.red_stops(
        obs.inputs, obs.batch.stop_light_route, obs.frame, plans, roles.lead_gap, cfg.negative
    )
    report = check_plans(obs, plans, cfg)
    keep = roles.keep
    vehicle = obs.inputs.vehicle
    for b, it in enumerate(items):
        it.row = b
        a = it.anchor.agents.num_agents
        it.keep = keep[b, :a].copy()
        it.interactive = (roles.interactive[b, :a] | roles.priority[b, :a]).copy()
        it.lead, it.lead_gap = int(roles.lead[b]), float(roles.lead_gap[b])
        it.red_row, it.red_gap = int(red_row[b]), float(red_gap[b])
        it.anchor_check = report.row(b)
        it.insertion = neg.insertion_track(
            it.anchor,
            it.plan,
            it.neg_draws,
            cfg.negative,
            vehicle,
            cfg.check.horizon_s,
            it.lead_gap,
        )
        valid_now = it.anchor.agents.valid[:, it.anchor.history_steps]
        droppable = valid_now & ~it.keep
        pos_ok = {pos.EGO_PERTURBATION: True, pos.AGENT_DROPOUT: bool(droppable.any())}
        neg_ok = {
            neg.LEAD_INSERTION: it.insertion is not None,
            neg.LEAD_REMOVAL: it.lead >= 0,
            neg.INTERACTIVE_DROPOUT: bool((it.interactive & valid_now).any()),
            neg.EGO_PERTURBATION: True,
            neg.LIGHT_INVERSION: it.red_row >= 0,
        }
        it.pos_ops = rotation(
            [op for op in cfg.positive.operators if pos_ok[op]], it.pos_offset, it.index
        )
        it.neg_ops = rotation(
            [op for op in cfg.negative.operators if neg_ok[op]], it.neg_offset, it.index
        )
    return obs.frame


def make_positives(items: list[FrameItem], cfg: AugmentConfig, frame: RouteFrame) -> None:
    """Rounds of (variants, expert recovery, check) until each frame has a positive or has
    run out of operators and tries."""
    pcfg = cfg.positive
    pending = [it for it in items if it.pos_ops]
    for it in pending:
        it.attempt = 0
    while pending:
        scenes: list[Scenario] = []
        params: list[dict[str, Any]] = []
        for it in pending:
            op = it.pos_ops[0]
            if op == pos.EGO_PERTURBATION:
                delta = pos.perturbation(it.pos_unit, pcfg, it.attempt)
                scenes.append(pos.perturbed(it.anchor, delta))
                params.append({"delta": [round(float(x), 4) for x in delta]})
            else:
                valid_now = it.anchor.agents.valid[:, it.anchor.history_steps]
                assert it.keep is not None  # set by observe_anchors
                drop = pos.dropout_mask(it.drop_u, valid_now & ~it.keep, pcfg)
                scenes.append(pos.dropped(it.anchor, drop))
                params.append(
                    {"dropped": [a for a, d in zip(it.anchor.agents.ids, drop, strict=True) if d]}
                )
        rows = frame_rows(frame, [it.row for it in pending])
        obs = observe_scenes(scenes, cfg.future_steps, rows)
        plans = plan_expert(obs.inputs).poses
        report = check_plans(obs, plans, cfg)
        still = []
        vehicle = obs.inputs.vehicle
        for b, it in enumerate(pending):
            op = it.pos_ops[0]
            change = (
                pos.plan_change(plans[b], it.plan, cfg.interaction.steps)
                if op == pos.AGENT_DROPOUT
                else 0.0
            )
            if report.passed[b] and change <= pcfg.dropout_plan_tolerance:
                name = POSITIVE
                scene = with_plan(renamed(scenes[b], it, name, op), plans[b], vehicle)
                it.positive = Variant(
                    POSITIVE, op, scene, plans[b].copy(), report.row(b), params[b], it.attempt + 1
                )
                continue
            if op == pos.EGO_PERTURBATION and it.attempt + 1 < pcfg.max_tries:
                it.attempt += 1
                still.append(it)
                continue
            if report.passed[b]:
                why = f"changed the expert's plan by {change:.1f} m (a dropped agent mattered)"
            else:
                why = f"failed {'+'.join(report.names(b))} after {it.attempt + 1} tries"
            it.failures.append(f"{op} {why}")
            it.pos_ops.pop(0)
            it.attempt = 0
            if it.pos_ops:
                still.append(it)
        pending = still


def make_negatives(items: list[FrameItem], cfg: AugmentConfig, frame: RouteFrame) -> None:
    """Rounds of (variant, check of the anchor's plan in it) until each frame has a
    confirmed negative or has run out of operators."""
    ncfg = cfg.negative
    pending = [it for it in items if it.neg_ops]
    for it in pending:
        it.attempt = 0
        it.failures = []
    while pending:
        scenes, plans, params = [], [], []
        for it in pending:
            op = it.neg_ops[0]
            plan, extra = it.plan, {}
            if op == neg.LEAD_INSERTION:
                assert it.insertion is not None  # the operator is offered only with a track
                xy, yaw, speed, extra = it.insertion
                scene = neg.inserted(it.anchor, (xy, yaw, speed), ncfg)
                extra = {**extra, "inserted": neg.INSERTED_ID}
            elif op in (neg.LEAD_REMOVAL, neg.INTERACTIVE_DROPOUT):
                drop = np.zeros(it.anchor.agents.num_agents, dtype=bool)
                if op == neg.LEAD_REMOVAL:
                    drop[it.lead] = True
                else:
                    drop = it.interactive & it.anchor.agents.valid[:, it.anchor.history_steps]
                scene = neg.removed(it.anchor, drop)
                extra = {
                    "removed": [a for a, d in zip(it.anchor.agents.ids, drop, strict=True) if d]
                }
            elif op == neg.EGO_PERTURBATION:
                delta = neg.large_perturbation(it.neg_draws, ncfg, it.attempt)
                scene = neg.perturbed(it.anchor, delta)
                h = it.anchor.history_steps
                old = it.anchor.ego_log[h, :3]
                plan = transport(it.plan, old, moved_pose(old, delta))
                extra = {"delta": [round(float(x), 4) for x in delta]}
            else:  # LIGHT_INVERSION
                scene = neg.light_inverted(it.anchor, it.red_row)
                extra = {
                    "light_lane": it.anchor.light_lane_ids[it.red_row],
                    "stop_gap_m": round(it.red_gap, 3),
                }
            scenes.append(scene)
            plans.append(plan)
            params.append(extra)
        rows = frame_rows(frame, [it.row for it in pending])
        obs = observe_scenes(scenes, cfg.future_steps, rows)
        plans_arr = np.stack(plans)
        report = check_plans(obs, plans_arr, cfg)
        # What each negative scene asks for: the expert's plan there, judged by the checker.
        expert = plan_expert(obs.inputs).poses
        expert_report = check_plans(obs, expert, cfg)
        still = []
        vehicle = obs.inputs.vehicle
        for b, it in enumerate(pending):
            op = it.neg_ops[0]
            bits = int(report.failed[b])
            if op == neg.LEAD_INSERTION:
                confirmed = bool(bits & CHECK_COLLISION)
            elif op == neg.EGO_PERTURBATION:
                confirmed = bool(bits & (CHECK_COLLISION | CHECK_DRIVABLE))
            else:  # the cue is gone by construction
                confirmed = True
            if confirmed:
                change = pos.plan_change(expert[b], plans_arr[b], cfg.interaction.steps)
                it.negative_expert = expert[b].copy()
                it.negative_labeled = bool(expert_report.passed[b])
                it.negative_distinct = change > ncfg.same_action_tolerance
                params[b] = {
                    **params[b],
                    "expert_change_m": round(change, 3),
                    "labeled": it.negative_labeled,
                    "distinct": it.negative_distinct,
                }
                scene = with_plan(renamed(scenes[b], it, NEGATIVE, op), plans_arr[b], vehicle)
                it.negative = Variant(
                    NEGATIVE,
                    op,
                    scene,
                    plans_arr[b].copy(),
                    report.row(b),
                    params[b],
                    it.attempt + 1,
                )
                continue
            if op == neg.EGO_PERTURBATION and it.attempt + 1 < ncfg.max_tries:
                it.attempt += 1
                still.append(it)
                continue
            it.failures.append(f"{op} not confirmed by the checker after {it.attempt + 1} tries")
            it.neg_ops.pop(0)
            it.attempt = 0
            if it.neg_ops:
                still.append(it)
        pending = still


def renamed(scene: Scenario, it: FrameItem, role: str, op: str) -> Scenario:
    from dataclasses import replace

    return replace(scene, id=f"{it.clip_id}@f{it.frame:03d}/{role}:{op}")
