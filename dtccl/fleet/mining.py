"""Disengagement mining: the paper's rule on a 10 Hz control-status sequence.

A disengagement event is at least ``min_cruise`` (30) consecutive ``cruise`` frames
immediately followed by at least ``min_off`` (20) consecutive ``off`` frames. Everything else
is not an event: a takeover after too short a cruise (the planner had just been handed
control back: flapping), a takeover shorter than ``min_off`` (a blip: the driver's hand on
the wheel for a moment). The 50 frames ``[takeover - 30, takeover + 20)`` are the event's
segment; the clip window around it is chosen in ``dtccl.fleet.clip_window``.

Pure functions of the status array; the fleet applies them to each scene's driven frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from dtccl.clips.record import STATUS_CRUISE, STATUS_OFF

MIN_CRUISE_FRAMES = 30
MIN_OFF_FRAMES = 20


@dataclass(frozen=True)
class MiningRule:
    """The trigger rule; the defaults are the paper's (30 cruise -> 20 off at 10 Hz)."""

    min_cruise: int = MIN_CRUISE_FRAMES
    min_off: int = MIN_OFF_FRAMES

    def __post_init__(self) -> None:
        if self.min_cruise < 1 or self.min_off < 1:
            raise ValueError(
                f"MiningRule: min_cruise and min_off must be >= 1, "
                f"got {self.min_cruise} and {self.min_off}"
            )

    @property
    def segment_frames(self) -> int:
        return self.min_cruise + self.min_off


@dataclass(frozen=True)
class Run:
    """``length`` consecutive frames of ``status`` starting at ``start``."""

    status: int
    start: int
    length: int

    @property
    def stop(self) -> int:
        return self.start + self.length


@dataclass(frozen=True)
class DisengagementEvent:
    """One event. ``takeover`` is the first ``off`` frame; ``cruise_frames`` and
    ``off_frames`` the lengths of the runs on either side (each at least the rule's)."""

    takeover: int
    cruise_frames: int
    off_frames: int

    def segment(self, rule: MiningRule | None = None) -> tuple[int, int]:
        """The 50-frame segment ``[start, stop)`` of the paper around the takeover."""
        rule = rule or MiningRule()
        return self.takeover - rule.min_cruise, self.takeover + rule.min_off


def status_runs(status: np.ndarray) -> list[Run]:
    """Run-length encoding of a ``(T,)`` status array (values ``STATUS_*``)."""
    s = np.asarray(status)
    if s.ndim != 1:
        raise ValueError(f"status must be one-dimensional, got shape {s.shape}")
    bad = ~np.isin(s, (STATUS_CRUISE, STATUS_OFF))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"status[{i}] = {s[i].item()!r} is neither cruise (0) nor off (1)")
    if s.size == 0:
        return []
    edges = np.flatnonzero(np.diff(s.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [s.size]])
    return [Run(int(s[a]), int(a), int(b - a)) for a, b in zip(starts, stops, strict=True)]


def find_disengagements(
    status: np.ndarray, rule: MiningRule | None = None
) -> list[DisengagementEvent]:
    """Every event in ``status``, in time order.

    Runs are maximal: a cruise run of 45 frames followed by 25 off is one event whose
    takeover is the first off frame. An off run cut by the end of the sequence counts with
    the frames it has (so a recording must hold ``min_off`` off frames to yield the event).
    """
    rule = rule or MiningRule()
    runs = status_runs(status)
    events = []
    for before, after in pairwise(runs):
        if (
            before.status == STATUS_CRUISE
            and after.status == STATUS_OFF
            and before.length >= rule.min_cruise
            and after.length >= rule.min_off
        ):
            events.append(DisengagementEvent(after.start, before.length, after.length))
    return events


def count_takeovers(status: np.ndarray) -> int:
    """Every ``cruise -> off`` transition (events or not)."""
    s = np.asarray(status).astype(np.int8)
    return int(np.sum((s[1:] == STATUS_OFF) & (s[:-1] == STATUS_CRUISE)))


__all__ = [
    "MIN_CRUISE_FRAMES",
    "MIN_OFF_FRAMES",
    "DisengagementEvent",
    "MiningRule",
    "Run",
    "count_takeovers",
    "find_disengagements",
    "status_runs",
]
