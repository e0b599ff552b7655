"""Which fleet clips the demo's round trains on: the same ones whatever order they arrive in.

Three buses race, so "the first ``train_min_clips`` kept clips" would depend on timing. The
round instead takes a fixed quota from each bus (``train_min_clips`` split over the buses in
order: 8 over 3 -> 3, 3, 2), and from each bus its earliest clips in the bus's own order
(clip ids are ``{bus}-s{scene:05d}-f{frame:03d}``, so they sort by scene), skipping those the
replay filter did not keep and those held out. A bus's selection is final only once every
clip before it has a verdict and each chosen clip is augmented: until then the round waits.
The buses drive seeded passes and forward oldest first, so the chosen set depends on the
seeds only (a clip overtaken by a later one of the same bus, e.g. after a resend, could
still be missed: it is not in the registry yet when the later one is).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

PENDING = "pending"  # no verdict yet


@dataclass(frozen=True)
class FleetClip:
    bus_id: str
    clip_id: str
    verdict: str  # kept / casual / unusable, or PENDING
    augmented: bool  # a triplet set exists for it


def bus_quotas(total: int, buses: Sequence[str]) -> dict[str, int]:
    """``total`` clips split over ``buses`` in order, the first ones taking the remainder."""
    if total < 0 or not buses:
        raise ValueError(f"need total >= 0 and at least one bus, got {total} and {buses!r}")
    base, extra = divmod(total, len(buses))
    return {b: base + (i < extra) for i, b in enumerate(buses)}


def round_clips(
    clips: Iterable[FleetClip],
    quotas: Mapping[str, int],
    held_out: Callable[[str], bool] = lambda _: False,
) -> list[str] | None:
    """The clip ids of the round (sorted), or None while some bus's share is not settled."""
    by_bus: dict[str, list[FleetClip]] = {b: [] for b in quotas}
    for c in clips:
        if c.bus_id in by_bus:
            by_bus[c.bus_id].append(c)
    chosen: list[str] = []
    for bus, quota in quotas.items():
        taken = 0
        for c in sorted(by_bus[bus], key=lambda c: c.clip_id):
            if taken == quota:
                break
            if c.verdict == PENDING or (c.verdict == "kept" and not held_out(c.clip_id)
                                        and not c.augmented):  # fmt: skip
                return None  # an earlier clip is still being judged or augmented
            if c.verdict == "kept" and not held_out(c.clip_id):
                chosen.append(c.clip_id)
                taken += 1
        if taken < quota:
            return None  # this bus has not delivered enough kept clips yet
    return sorted(chosen)


__all__ = ["PENDING", "FleetClip", "bus_quotas", "round_clips"]
