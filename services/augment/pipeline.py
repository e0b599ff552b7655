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

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import STATUS_CRUISE, ClipRecord
from dtccl.planners.learned.features import FeatureBuilder
from dtccl.planners.learned.targets import build_targets
from dtccl.sim.simulator import Simulator
from services.augment.config import ANCHOR_OPERATOR, AugmentConfig
from services.augment.config import config_for_policy as config_for_policy
from services.augment.frame_variants import (
    FrameItem,
    anchor_items,
    make_negatives,
    make_positives,
    observe_anchors,
)
from services.augment.triplets import (
    ANCHOR,
    Triplet,
    TripletBatch,
    Variant,
)

log = logging.getLogger(__name__)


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
# The batched run


def _augment(
    records: Sequence[ClipRecord], cfg: AugmentConfig, seed: int, builder: FeatureBuilder
) -> AugmentResult:
    verdicts: list[Verdict | None] = []
    skipped: list[list[SkippedFrame]] = []
    items: list[FrameItem] = []
    for i, record in enumerate(records):
        verdict, frames, skips = _select_frames(record, cfg, builder)
        verdicts.append(verdict)
        skipped.append(skips)
        if verdict is None:
            items.extend(anchor_items(i, record, frames, cfg, seed))
    if items:
        frame = observe_anchors(items, cfg)
        make_positives(items, cfg, frame)
        make_negatives([it for it in items if it.positive is not None], cfg, frame)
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
        clip_skips = tuple(sorted(skipped[i], key=lambda s: s.frame))
        verdict = verdicts[i]
        if verdict is None:
            verdict = Verdict(True) if mine else Verdict(False, _no_frames_reason(clip_skips))
        clips.append(ClipAugmentation(_clip_id(record), verdict, mine, clip_skips))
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


def _assemble(
    items: Sequence[FrameItem], cfg: AugmentConfig, builder: FeatureBuilder
) -> tuple[TripletBatch, list[Triplet]]:
    """Features of all 3N variants in one build, targets of anchors and positives."""
    n = len(items)
    if n == 0:
        return TripletBatch.empty(cfg.feature_config, cfg.lon_bin_edges), []
    anchors = [
        Variant(ANCHOR, ANCHOR_OPERATOR, it.anchor, it.plan, it.anchor_check or {}) for it in items
    ]
    positives, negatives = [], []
    for it in items:
        assert it.positive is not None and it.negative is not None  # only finished items
        positives.append(it.positive)
        negatives.append(it.negative)
    variants = (anchors, positives, negatives)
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
