"""The augmentation of clips: frames → anchors → positives and negatives → triplets.

``augment_clips(records, config, seed)`` turns disengagement clips into triplets, batched
over every frame of every clip: the variants of a round go through one
``Simulator.reset``, one expert call and one safety check, and the final 3N variants
through one feature build. Per clip:

1. **Frames**: every ``stride``-th clip frame of the pre-takeover window
   ``[τ_a, t_d)`` (``scenario.history_steps`` to ``metadata.takeover_frame``) that is a
   cruise frame with a human plan, enough history (``min_history``) and the checker's
   horizon inside the clip. Frames that fail are listed with the reason.
2. **Anchors**: the clip cropped around the frame (``scenes.crop``); label: the human's
   plan at the frame. The scene's roles (interactive / lead / priority agents) and red
   lights ahead are found on it.
3. **Operators**: one positive and one negative per frame, by a seeded rotation over the
   operators that apply there (light inversion only at a red with no lead, lead removal
   only with a lead, ...): the clip draws an offset, frame ``i`` takes applicable operator
   ``(offset + i) mod n`` first. An operator that fails (a
   positive that never passes the checker, a negative the checker does not confirm) hands
   over to the next in the rotation; a frame that runs out of operators is skipped.
4. **Triplets**: features of the three variants, targets of anchor and positive.

Every random choice comes from ``numpy.random.default_rng([seed, crc32(clip_id), frame])``:
the same seed gives the same triplets, whatever other clips share the batch.

Bad input never raises: a clip that cannot be used gets ``Verdict(usable=False, reason)``
("unusable: no cruise frames before the takeover", "unusable: cannot reconstruct the scene:
unknown network ..."); an unexpected error in a batch is retried clip by clip so that one
bad clip cannot take the others down with it.
"""

from __future__ import annotations

import itertools
import logging
import os
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import STATUS_CRUISE, ClipRecord
from dtccl.geometry import FloatArray
from dtccl.planners.expert import plan_expert
from dtccl.planners.interface import PlannerInput
from dtccl.planners.learned.config import FeatureConfig, ModelConfig
from dtccl.planners.learned.features import FeatureBuilder
from dtccl.planners.learned.targets import build_targets
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.batch import ScenarioBatch
from dtccl.sim.simulator import Simulator
from dtccl.vehicle import BUS
from dtccl.world.scenario import Scenario
from services.augment import negatives as neg
from services.augment import positives as pos
from services.augment.interaction import InteractionConfig, SceneRoles, route_path, scene_roles
from services.augment.safety_check import (
    CHECK_COLLISION,
    CHECK_DRIVABLE,
    AgentFutures,
    SafetyCheckConfig,
    SafetyReport,
    check_trajectories,
)
from services.augment.scenes import FUTURE_FRAMES, crop, moved_pose, transport, with_plan
from services.augment.triplets import (
    ANCHOR,
    NEGATIVE,
    POSITIVE,
    Triplet,
    TripletBatch,
    Variant,
)

log = logging.getLogger(__name__)

ANCHOR_OPERATOR = "none"
_DEFAULT_LON_EDGES = ModelConfig().lon_bin_edges


@dataclass(frozen=True)
class AugmentConfig:
    """Everything the augmentation does, in one validated object.

    ``stride``: every ``stride``-th frame of ``[τ_a, t_d)`` is used (5: six triplets from a
    30-frame window); ``min_history``: frames of history a used frame needs (the rest is
    padded as invalid, as the simulator does); ``feature_config`` / ``lon_bin_edges``: the
    policy's features and longitudinal modes (``config_for_policy`` reads them from a
    checkpoint).
    """

    stride: int = 5
    min_history: int = 10
    feature_config: FeatureConfig = field(default_factory=FeatureConfig)
    lon_bin_edges: tuple[float, ...] = _DEFAULT_LON_EDGES
    check: SafetyCheckConfig = field(default_factory=SafetyCheckConfig)
    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    positive: pos.PositiveConfig = field(default_factory=pos.PositiveConfig)
    negative: neg.NegativeConfig = field(default_factory=neg.NegativeConfig)

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ValueError(f"AugmentConfig.stride must be >= 1, got {self.stride}")
        if not 0 <= self.min_history <= self.feature_config.history_steps:
            raise ValueError(
                f"AugmentConfig.min_history must be in [0, {self.feature_config.history_steps}] "
                f"(the features' history), got {self.min_history}"
            )
        edges = self.lon_bin_edges
        if not edges or any(b <= a for a, b in itertools.pairwise(edges)):
            raise ValueError(f"AugmentConfig.lon_bin_edges must be increasing, got {edges}")
        small, large = self.positive.perturbation, self.negative.large_min
        overlap = [
            name for name, p, n in zip(("x", "y", "yaw", "v"), small, large, strict=True) if n <= p
        ]
        if overlap:
            raise ValueError(
                f"AugmentConfig: the negative ego perturbation's smallest magnitudes "
                f"{tuple(large)} must exceed the positive's ranges {tuple(small)} on every axis "
                f"(overlap in {overlap}): a variant cannot be both a positive and a negative"
            )

    @property
    def future_steps(self) -> int:
        """Frames of agent future the checker and the interaction test read (the checker's
        must lie inside the clip; the interaction test takes what there is)."""
        return max(self.check.steps, self.interaction.steps)


def config_for_policy(path: str | os.PathLike[str], **overrides: Any) -> AugmentConfig:
    """``AugmentConfig`` with the feature config and mode edges of the checkpoint at
    ``path`` (so the triplets fit that policy); ``overrides`` set other fields."""
    from dtccl.planners.learned.checkpoint import load_checkpoint

    _, features, model, _ = load_checkpoint(path)
    return AugmentConfig(feature_config=features, lon_bin_edges=model.lon_bin_edges, **overrides)


@dataclass(frozen=True)
class Verdict:
    """Whether a clip gave triplets; ``reason`` says why not."""

    usable: bool
    reason: str = ""

    def __str__(self) -> str:
        return "usable" if self.usable else f"unusable: {self.reason}"


@dataclass(frozen=True)
class SkippedFrame:
    frame: int
    reason: str


@dataclass(frozen=True)
class ClipAugmentation:
    """One clip's outcome: its verdict, its triplets (rows of the result's batch) and the
    window frames it could not use, with the reason."""

    clip_id: str
    verdict: Verdict
    triplets: tuple[Triplet, ...] = ()
    skipped: tuple[SkippedFrame, ...] = ()

    def summary(self) -> dict[str, Any]:
        return {
            "clip_id": self.clip_id,
            "verdict": str(self.verdict),
            "usable": self.verdict.usable,
            "triplets": [t.summary() for t in self.triplets],
            "skipped": [{"frame": s.frame, "reason": s.reason} for s in self.skipped],
        }


@dataclass(frozen=True)
class AugmentResult:
    """All clips' outcomes, in input order, and one ``TripletBatch`` of all their triplets
    (``Triplet.index`` is the row)."""

    clips: tuple[ClipAugmentation, ...]
    batch: TripletBatch

    @property
    def triplets(self) -> tuple[Triplet, ...]:
        return tuple(t for c in self.clips for t in c.triplets)


# ---------------------------------------------------------------------------------------------
# Public entry points


def augment_clips(
    records: Sequence[ClipRecord],
    config: AugmentConfig | None = None,
    seed: int = 0,
    *,
    builder: FeatureBuilder | None = None,
) -> AugmentResult:
    """Triplets of every usable frame of ``records``; never raises for a bad clip.

    ``seed`` (>= 0) drives every random choice; ``builder``: the feature builder (default
    ``FeatureBuilder(config.feature_config)``; pass one with ``maps`` / ``route_lanes`` for
    networks outside the registry, e.g. hand-made test maps).
    """
    cfg = config or AugmentConfig()
    if int(seed) != seed or seed < 0:
        raise ValueError(f"augment_clips: seed must be an integer >= 0, got {seed!r}")
    builder = builder or FeatureBuilder(cfg.feature_config)
    if builder.config != cfg.feature_config:
        raise ValueError("augment_clips: the builder's feature config is not config.feature_config")
    if not records:
        return AugmentResult((), TripletBatch.empty(cfg.feature_config, cfg.lon_bin_edges))
    try:
        return _augment(records, cfg, int(seed), builder)
    except Exception:  # a bug or a clip no check foresaw: isolate it, keep the others
        if len(records) == 1:
            log.exception("augmenting clip %s failed", _clip_id(records[0]))
            return _unusable_result(records[0], cfg, "internal error")
        log.warning("batched augmentation failed; retrying clip by clip", exc_info=True)
        parts = [augment_clips([r], cfg, seed, builder=builder) for r in records]
        return _merge(parts, cfg)


def augment_clip(
    record: ClipRecord,
    config: AugmentConfig | None = None,
    seed: int = 0,
    *,
    builder: FeatureBuilder | None = None,
) -> AugmentResult:
    return augment_clips([record], config, seed, builder=builder)


def augment_clip_file(
    path: str | os.PathLike[str], config: AugmentConfig | None = None, seed: int = 0
) -> AugmentResult:
    """Read and augment one clip file; an unreadable file is an unusable verdict."""
    from dtccl.clips import ClipError, read_clip

    cfg = config or AugmentConfig()
    try:
        record = read_clip(path)
    except (ClipError, OSError) as exc:
        clip = ClipAugmentation(Path(path).stem, Verdict(False, f"unreadable clip: {exc}"))
        return AugmentResult((clip,), TripletBatch.empty(cfg.feature_config, cfg.lon_bin_edges))
    return augment_clips([record], cfg, seed)


def _clip_id(record: Any) -> str:
    try:
        return str(record.metadata.clip_id)
    except AttributeError:
        return "?"


def _unusable_result(record: Any, cfg: AugmentConfig, why: str) -> AugmentResult:
    import sys

    exc = sys.exc_info()[1]
    reason = f"{why}: {type(exc).__name__}: {exc}" if exc is not None else why
    clip = ClipAugmentation(_clip_id(record), Verdict(False, reason))
    return AugmentResult((clip,), TripletBatch.empty(cfg.feature_config, cfg.lon_bin_edges))


def _merge(parts: Sequence[AugmentResult], cfg: AugmentConfig) -> AugmentResult:
    """Clip-by-clip results as one (re-indexing the triplets into the joint batch)."""
    from dataclasses import replace

    clips, offset = [], 0
    for part in parts:
        for c in part.clips:
            clips.append(
                replace(c, triplets=tuple(replace(t, index=t.index + offset) for t in c.triplets))
            )
        offset += len(part.batch)
    batch = (
        TripletBatch.concat([p.batch for p in parts])
        if parts
        else TripletBatch.empty(cfg.feature_config, cfg.lon_bin_edges)
    )
    return AugmentResult(tuple(clips), batch)


# ---------------------------------------------------------------------------------------------
# Working state (internal, mutable while a batch is built)


@dataclass
class _Item:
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
class _Observed:
    """Variant scenes as the planner and the checker see them at "now"."""

    batch: ScenarioBatch
    inputs: PlannerInput
    futures: AgentFutures
    frame: RouteFrame


def _observe(scenes: Sequence[Scenario], steps: int, frame: RouteFrame | None = None) -> _Observed:
    """Reset the simulator on ``scenes``; ``frame``: their route frame when known (a
    variant's route is its anchor's: ``_frame_rows`` of the anchors' frame), else built."""

    sim = Simulator()
    state = sim.reset(list(scenes))
    inputs = sim.planner_input(state)
    futures = AgentFutures.from_batch(state.batch, state.frame, steps)
    return _Observed(state.batch, inputs, futures, frame or RouteFrame.from_input(inputs))


def _frame_rows(frame: RouteFrame, rows: Sequence[int]) -> RouteFrame | None:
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


def _check(obs: _Observed, plans: FloatArray, cfg: AugmentConfig) -> SafetyReport:
    return check_trajectories(obs.inputs, plans, obs.futures, cfg.check, obs.frame)


def _rotation(ops: Sequence[str], offset: int, index: int) -> list[str]:
    """``ops`` (those that apply at a frame) starting at ``(offset + index) mod n``: frame
    ``index``'s order of preference. Rotating over the applicable ones (not over all, then
    skipping) keeps neighbouring frames from falling through to the same operator."""
    if not ops:
        return []
    start = (offset + index) % len(ops)
    return list(ops[start:]) + list(ops[:start])


# ---------------------------------------------------------------------------------------------
# The batched run


def _augment(
    records: Sequence[ClipRecord], cfg: AugmentConfig, seed: int, builder: FeatureBuilder
) -> AugmentResult:
    verdicts: list[Verdict | None] = []
    skipped: list[list[SkippedFrame]] = []
    items: list[_Item] = []
    for i, record in enumerate(records):
        verdict, frames, skips = _select_frames(record, cfg, builder)
        verdicts.append(verdict)
        skipped.append(skips)
        if verdict is None:
            items.extend(_anchor_items(i, record, frames, cfg, seed))
    if items:
        frame = _observe_anchors(items, cfg)
        _make_positives(items, cfg, frame)
        _make_negatives([it for it in items if it.positive is not None], cfg, frame)
    done = [it for it in items if it.positive is not None and it.negative is not None]
    for it in items:
        if it.positive is None or it.negative is None:
            role = "positive" if it.positive is None else "negative"
            why = "; ".join(it.failures) or "no operator applies"
            skipped[it.clip].append(SkippedFrame(it.frame, f"no {role}: {why}"))
    batch, triplets = _assemble(done, cfg, builder)
    by_clip: dict[int, list[Triplet]] = {}
    for it, t in zip(done, triplets, strict=True):
        by_clip.setdefault(it.clip, []).append(t)
    clips = []
    for i, record in enumerate(records):
        mine = tuple(by_clip.get(i, ()))
        skips = tuple(sorted(skipped[i], key=lambda s: s.frame))
        verdict = verdicts[i]
        if verdict is None:
            verdict = Verdict(True) if mine else Verdict(False, _no_frames_reason(skips))
        clips.append(ClipAugmentation(_clip_id(record), verdict, mine, skips))
    return AugmentResult(tuple(clips), batch)


def _no_frames_reason(skips: Sequence[SkippedFrame]) -> str:
    """One line for a clip none of whose frames could be used: the reasons without their
    per-frame details (those stay in ``skipped``), each with its frames."""
    by_reason: dict[str, list[int]] = {}
    for s in skips:
        by_reason.setdefault(s.reason.split(" (")[0], []).append(s.frame)
    parts = [
        f"{reason} (frame{'s' if len(fr) > 1 else ''} {', '.join(map(str, fr))})"
        for reason, fr in by_reason.items()
    ]
    return "no usable frame before the takeover: " + "; ".join(parts)


def _select_frames(
    record: ClipRecord, cfg: AugmentConfig, builder: FeatureBuilder
) -> tuple[Verdict | None, list[int], list[SkippedFrame]]:
    """The frames of ``[τ_a, t_d)`` this clip can use, or the verdict why it cannot."""
    try:
        record.validate()
    except (ValueError, AttributeError, TypeError) as exc:
        return Verdict(False, f"invalid clip: {exc}"), [], []
    sc = record.scenario
    start, takeover = sc.history_steps, record.metadata.takeover_frame
    if takeover <= start:
        return (
            Verdict(
                False,
                f"no cruise frames before the takeover (replay start {start}, "
                f"takeover at frame {takeover})",
            ),
            [],
            [],
        )
    try:  # the scene is rebuilt on its network and route: both must be known here
        builder.road_map(sc.network)
        builder.route_lane_ids(sc.route)
    except Exception as exc:  # unknown names raise the registries' own errors
        return Verdict(False, f"cannot reconstruct the scene: {exc}"), [], []
    frames, skips = [], []
    last = record.num_frames - 1
    for f in range(start, takeover, cfg.stride):
        if record.status[f] != STATUS_CRUISE:
            reason = "not a cruise frame (the planner did not drive)"
        elif f < cfg.min_history:
            reason = f"history too short ({f} frames, need {cfg.min_history})"
        elif not np.all(np.isfinite(record.human_plans[f])):
            reason = "no human plan at this frame"
        elif f + cfg.check.steps > last:
            reason = (
                f"the clip ends {last - f} frames after it, the checker needs {cfg.check.steps}"
            )
        else:
            frames.append(f)
            continue
        skips.append(SkippedFrame(f, reason))
    if not frames:
        return Verdict(False, _no_frames_reason(skips)), [], skips
    return None, frames, skips


def _anchor_items(
    clip: int, record: ClipRecord, frames: Sequence[int], cfg: AugmentConfig, seed: int
) -> list[_Item]:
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
            _Item(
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


def _observe_anchors(items: list[_Item], cfg: AugmentConfig) -> RouteFrame:
    """Roles, red lights, insertion places and the anchors' own check; operator orders.
    Returns the anchors' route frame (row ``it.row``)."""
    obs = _observe([it.anchor for it in items], cfg.future_steps)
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
    report = _check(obs, plans, cfg)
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
        it.pos_ops = _rotation(
            [op for op in cfg.positive.operators if pos_ok[op]], it.pos_offset, it.index
        )
        it.neg_ops = _rotation(
            [op for op in cfg.negative.operators if neg_ok[op]], it.neg_offset, it.index
        )
    return obs.frame


def _make_positives(items: list[_Item], cfg: AugmentConfig, frame: RouteFrame) -> None:
    """Rounds of (variants, expert recovery, check) until each frame has a positive or has
    run out of operators and tries."""
    pcfg = cfg.positive
    pending = [it for it in items if it.pos_ops]
    for it in pending:
        it.attempt = 0
    while pending:
        scenes, params = [], []
        for it in pending:
            op = it.pos_ops[0]
            if op == pos.EGO_PERTURBATION:
                delta = pos.perturbation(it.pos_unit, pcfg, it.attempt)
                scenes.append(pos.perturbed(it.anchor, delta))
                params.append({"delta": [round(float(x), 4) for x in delta]})
            else:
                valid_now = it.anchor.agents.valid[:, it.anchor.history_steps]
                drop = pos.dropout_mask(it.drop_u, valid_now & ~it.keep, pcfg)
                scenes.append(pos.dropped(it.anchor, drop))
                params.append(
                    {"dropped": [a for a, d in zip(it.anchor.agents.ids, drop, strict=True) if d]}
                )
        rows = _frame_rows(frame, [it.row for it in pending])
        obs = _observe(scenes, cfg.future_steps, rows)
        plans = plan_expert(obs.inputs).poses
        report = _check(obs, plans, cfg)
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
                scene = with_plan(_renamed(scenes[b], it, name, op), plans[b], vehicle)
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


def _make_negatives(items: list[_Item], cfg: AugmentConfig, frame: RouteFrame) -> None:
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
        rows = _frame_rows(frame, [it.row for it in pending])
        obs = _observe(scenes, cfg.future_steps, rows)
        plans_arr = np.stack(plans)
        report = _check(obs, plans_arr, cfg)
        # What each negative scene asks for: the expert's plan there, judged by the checker.
        expert = plan_expert(obs.inputs).poses
        expert_report = _check(obs, expert, cfg)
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
                scene = with_plan(_renamed(scenes[b], it, NEGATIVE, op), plans_arr[b], vehicle)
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


def _ids(scene: Scenario, mask: np.ndarray) -> list[str]:
    return [a for a, m in zip(scene.agents.ids, mask, strict=True) if m]


def _renamed(scene: Scenario, it: _Item, role: str, op: str) -> Scenario:
    from dataclasses import replace

    return replace(scene, id=f"{it.clip_id}@f{it.frame:03d}/{role}:{op}")


def _assemble(
    items: Sequence[_Item], cfg: AugmentConfig, builder: FeatureBuilder
) -> tuple[TripletBatch, list[Triplet]]:
    """Features of all 3N variants in one build, targets of anchors and positives."""
    n = len(items)
    if n == 0:
        return TripletBatch.empty(cfg.feature_config, cfg.lon_bin_edges), []
    anchors = [
        Variant(ANCHOR, ANCHOR_OPERATOR, it.anchor, it.plan, it.anchor_check or {}) for it in items
    ]
    variants = (anchors, [it.positive for it in items], [it.negative for it in items])
    scenes = [v.scenario for group in variants for v in group]
    sim = Simulator()
    inputs = sim.planner_input(sim.reset(scenes))  # no route frame needed: features only
    feats = builder.build(inputs)
    ego = np.asarray(inputs.ego)
    parts = [{k: v[i * n : (i + 1) * n] for k, v in feats.items()} for i in range(3)]
    targets = []
    for i in range(2):
        plans = np.stack([v.plan for v in variants[i]])
        targets.append(build_targets(plans, ego[i * n : (i + 1) * n], parts[i], cfg.lon_bin_edges))
    # The negatives' action labels: the expert's plan in each negative scene.
    expert_plans = np.stack(
        [it.negative_expert if it.negative_expert is not None else it.plan for it in items]
    )
    targets.append(build_targets(expert_plans, ego[2 * n :], parts[2], cfg.lon_bin_edges))
    batch = TripletBatch(
        feature_config=cfg.feature_config,
        lon_bin_edges=tuple(cfg.lon_bin_edges),
        anchor=parts[0],
        positive=parts[1],
        negative=parts[2],
        anchor_targets=targets[0],
        positive_targets=targets[1],
        frames=np.asarray([it.frame for it in items], dtype=np.int64),
        clip_ids=tuple(it.clip_id for it in items),
        positive_ops=tuple(v.operator for v in variants[1]),
        negative_ops=tuple(v.operator for v in variants[2]),
        negative_targets=targets[2],
        negative_labeled=np.asarray([it.negative_labeled for it in items], dtype=bool),
        negative_distinct=np.asarray([it.negative_distinct for it in items], dtype=bool),
    )
    triplets = [
        Triplet(it.clip_id, it.frame, i, anchors[i], variants[1][i], variants[2][i])
        for i, it in enumerate(items)
    ]
    return batch, triplets


__all__ = [
    "ANCHOR_OPERATOR",
    "AugmentConfig",
    "AugmentResult",
    "ClipAugmentation",
    "SkippedFrame",
    "Verdict",
    "augment_clip",
    "augment_clip_file",
    "augment_clips",
    "config_for_policy",
]
