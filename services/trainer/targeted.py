"""Targeted hotspot passes: drive one hotspot kind in rounds until enough clips are kept.

``drive_passes`` (``dtccl.fleet.passes``) drives whatever specs it is given; the experiment
needs, per hotspot kind, at least ``min_kept`` clips that the replay filter keeps, and some
kinds fail rarely (π_0 runs a red light in ~3 % of passes, against ~54 % for the guardrail
kind). ``targeted_passes`` drives rounds of ``round_size`` fresh passes of one kind
(``split_specs(kind, ...)``, a new seed per round), filters each round's clips, and stops
when ``min_kept`` are kept or ``max_passes`` are spent (then the kind is *capped*). The
templates have no difficulty knob to raise for a rare kind, so a rare kind is capped and
reported, never padded.

Everything is seeded by ``(seed, round)``; a kind's rounds do not depend on the other kinds,
so the kinds may run in separate processes with the same result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.clips.record import ClipRecord


@dataclass(frozen=True)
class KindPasses:
    """One kind's targeted passes: its kept clips (in pass order) and what it took.

    ``passes``: scenes driven; ``events``: disengagement clips cut; ``kept``: clips the
    replay filter kept; ``rounds``: rounds driven; ``capped``: ``max_passes`` were spent
    before ``min_kept`` were kept; ``filter``: the filter's verdict counts."""

    kind: str
    clips: tuple[ClipRecord, ...]
    passes: int
    events: int
    rounds: int
    capped: bool
    filter: dict[str, int]
    seconds: float = 0.0

    @property
    def kept(self) -> int:
        return len(self.clips)

    def as_dict(self) -> dict[str, Any]:
        return {
            "passes": self.passes,
            "events": self.events,
            "kept": self.kept,
            "rounds": self.rounds,
            "capped": self.capped,
            "filter": dict(self.filter),
            "seconds": self.seconds,
        }


def round_seed(seed: int, round_index: int) -> int:
    """The seed of a round's passes (specs and safety driver), from the kind's seed."""
    state = np.random.SeedSequence([seed, round_index, 17]).generate_state(1)[0]
    return int(state % 2**31)


def targeted_passes(
    policy_dir: str | Path,
    kind: str,
    label: str,
    *,
    min_kept: int,
    max_passes: int,
    round_size: int,
    seed: int,
    routes: Sequence[str] | None = None,
    progress: bool = False,
) -> KindPasses:
    """Rounds of ``round_size`` passes of ``kind`` (the last one shorter, to stay within
    ``max_passes``) until ``min_kept`` clips are kept. Clip ids are
    ``<label>-r<round>-<index>-f<takeover>``: unique across kinds and rounds when each kind
    has its own ``label``."""
    import time

    from dtccl.fleet.fleet import policy_version
    from dtccl.fleet.passes import drive_passes
    from dtccl.generation.generator import split_specs
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.trainer.round import filter_clips

    if min_kept < 0 or max_passes < 0 or round_size < 1:
        raise ValueError(
            f"targeted_passes: min_kept >= 0, max_passes >= 0 and round_size >= 1 required, "
            f"got {min_kept}, {max_passes}, {round_size}"
        )
    t0 = time.perf_counter()
    planner, expert = LearnedPlanner.from_checkpoint(policy_dir), ExpertPlanner()
    version = policy_version(policy_dir)
    kept: list[ClipRecord] = []
    counts: dict[str, int] = {}
    passes = events = rounds = 0
    while len(kept) < min_kept and passes < max_passes:
        n = min(round_size, max_passes - passes)
        s = round_seed(seed, rounds)
        report = drive_passes(
            planner, expert, split_specs(kind, n, s, routes), version,
            seed=s, label=f"{label}-r{rounds}", progress=progress,
        )  # fmt: skip
        filtered = filter_clips(report.clips, policy_dir, seed=s)
        kept.extend(filtered.kept)
        for verdict, c in filtered.counts().items():
            counts[verdict] = counts.get(verdict, 0) + c
        passes, events, rounds = passes + n, events + len(report.clips), rounds + 1
    capped = len(kept) < min_kept
    seconds = round(time.perf_counter() - t0, 1)
    return KindPasses(kind, tuple(kept), passes, events, rounds, capped, counts, seconds)


__all__ = ["KindPasses", "round_seed", "targeted_passes"]
