"""The demo round's clip choice: fixed per-bus quotas, each bus's earliest kept clips."""

import itertools

import pytest

from services.demo.selection import PENDING, FleetClip, bus_quotas, round_clips

BUSES = ("bus-1", "bus-2", "bus-3")


def clip(bus: str, scene: int, verdict: str = "kept", augmented: bool = True) -> FleetClip:
    return FleetClip(bus, f"{bus}-s{scene:05d}-f030", verdict, augmented)


def test_quotas_split_the_total_in_bus_order() -> None:
    assert bus_quotas(8, BUSES) == {"bus-1": 3, "bus-2": 3, "bus-3": 2}
    assert bus_quotas(2, BUSES) == {"bus-1": 1, "bus-2": 1, "bus-3": 0}
    with pytest.raises(ValueError, match="at least one bus"):
        bus_quotas(8, ())


def test_the_choice_does_not_depend_on_arrival_order() -> None:
    clips = [clip(b, s) for b in BUSES for s in (3, 7, 12, 20)]
    clips[1] = clip("bus-1", 7, "casual")  # skipped: the next kept one counts instead
    quotas = bus_quotas(8, BUSES)
    want = round_clips(clips, quotas)
    assert want == sorted(
        ["bus-1-s00003-f030", "bus-1-s00012-f030", "bus-1-s00020-f030"]
        + [f"bus-2-s{s:05d}-f030" for s in (3, 7, 12)]
        + [f"bus-3-s{s:05d}-f030" for s in (3, 7)]
    )
    for order in itertools.islice(itertools.permutations(clips), 0, 5000, 97):
        assert round_clips(order, quotas) == want


def test_it_waits_for_earlier_verdicts_and_augmentation() -> None:
    quotas = {"bus-1": 2}
    done = [clip("bus-1", 1), clip("bus-1", 2), clip("bus-1", 3)]
    assert round_clips(done, quotas) == ["bus-1-s00001-f030", "bus-1-s00002-f030"]
    # A later clip still pending does not matter; an earlier one does.
    assert round_clips([*done[:2], clip("bus-1", 3, PENDING)], quotas) is not None
    assert round_clips([clip("bus-1", 1, PENDING), *done[1:]], quotas) is None
    assert round_clips([clip("bus-1", 1, augmented=False), *done[1:]], quotas) is None
    # Too few kept clips from one bus: not settled, whatever the others have.
    assert round_clips([*done, clip("bus-2", 1)], {"bus-1": 1, "bus-2": 2}) is None


def test_held_out_clips_are_skipped() -> None:
    clips = [clip("bus-1", s, augmented=s != 1) for s in (1, 2, 3)]
    held = "bus-1-s00001-f030"
    assert round_clips(clips, {"bus-1": 2}, lambda c: c == held) == [
        "bus-1-s00002-f030",
        "bus-1-s00003-f030",
    ]
