"""The gate's promotion rule on hand-made evaluation tables."""

from __future__ import annotations

import math

import pytest

from services.gate.rules import GateConfig, decide


def tables(dis_score=0.60, nom_score=0.90, dis_coll=0.90, nom_coll=0.95):
    return {
        "disengagement": {"score": dis_score, "no_ego_at_fault_collisions": dis_coll},
        "nominal": {"score": nom_score, "no_ego_at_fault_collisions": nom_coll},
    }


INCUMBENT = tables()


def names_failed(decision) -> list[str]:
    return [c.name for c in decision.checks if not c.passed]


def test_a_better_candidate_is_promoted() -> None:
    d = decide(tables(dis_score=0.70, nom_score=0.895, dis_coll=0.95), INCUMBENT)
    assert d.promote and names_failed(d) == []
    assert d.reason == "promoted: disengagement score +10.00"


def test_too_small_a_gain_is_rejected() -> None:
    d = decide(tables(dis_score=0.605), INCUMBENT)
    assert not d.promote and names_failed(d) == ["disengagement_gain"]
    assert d.reason.startswith("rejected: disengagement_gain 60.50 vs 60.00")


def test_forgetting_nominal_driving_is_rejected() -> None:
    d = decide(tables(dis_score=0.80, nom_score=0.88), INCUMBENT)
    assert not d.promote and names_failed(d) == ["nominal_drop"]


@pytest.mark.parametrize("split", ["disengagement", "nominal"])
def test_more_collisions_on_either_set_are_rejected(split) -> None:
    worse = {"disengagement": {"dis_coll": 0.85}, "nominal": {"nom_coll": 0.90}}[split]
    d = decide(tables(dis_score=0.80, **worse), INCUMBENT)
    assert not d.promote and names_failed(d) == [f"collisions_{split}"]
    assert decide(
        tables(dis_score=0.80, **worse), INCUMBENT, GateConfig(collision_tolerance=0.1)
    ).promote


@pytest.mark.parametrize("bad", [float("nan"), math.inf, None])
def test_a_candidate_without_valid_numbers_is_rejected(bad) -> None:
    d = decide(tables(dis_score=bad), INCUMBENT)
    assert not d.promote and names_failed(d) == ["valid"]
    assert "candidate disengagement score" in d.reason
    assert not decide({"nominal": INCUMBENT["nominal"]}, INCUMBENT).promote


def test_the_decision_is_json_ready_and_the_config_checks_itself() -> None:
    doc = decide(tables(dis_score=0.7), INCUMBENT).as_dict()
    assert doc["promote"] is True and len(doc["checks"]) == 5
    with pytest.raises(ValueError, match="min_gain"):
        GateConfig(min_gain=-0.1)


# --- the bounds themselves (each check's comparison at exactly its threshold) ------------
# Values are binary fractions (0.5, 0.625, 0.125, ...) so that ``c - i`` equals the bound
# exactly in floating point and the comparison, not rounding, decides.

EXACT = GateConfig(min_gain=0.125, max_nominal_drop=0.125, collision_tolerance=0.125)
EXACT_INCUMBENT = tables(dis_score=0.5, nom_score=0.75, dis_coll=0.75, nom_coll=0.75)


def test_a_gain_of_exactly_min_gain_is_enough() -> None:
    # 0.625 - 0.5 = 0.125 = min_gain: "rises by at least min_gain" -> passes.
    d = decide(
        tables(dis_score=0.625, nom_score=0.75, dis_coll=0.75, nom_coll=0.75),
        EXACT_INCUMBENT,
        EXACT,
    )
    assert d.promote and names_failed(d) == []
    assert d.reason == "promoted: disengagement score +12.50"
    # One ulp less than the bound is not enough.
    below = decide(
        tables(dis_score=0.625 - 2**-53, nom_score=0.75, dis_coll=0.75, nom_coll=0.75),
        EXACT_INCUMBENT,
        EXACT,
    )
    assert names_failed(below) == ["disengagement_gain"]


def test_the_default_one_point_gain_is_enough() -> None:
    # 0.01 - 0.0 == 0.01 exactly: the default bound, met with nothing to spare.
    zero = tables(dis_score=0.0, nom_score=0.5, dis_coll=1.0, nom_coll=1.0)
    d = decide(tables(dis_score=0.01, nom_score=0.5, dis_coll=1.0, nom_coll=1.0), zero)
    assert d.promote and d.reason == "promoted: disengagement score +1.00"


def test_a_nominal_drop_of_exactly_the_bound_is_allowed() -> None:
    # 0.75 - 0.625 = 0.125 = max_nominal_drop -> passes; 0.125 + one ulp of 0.75 more fails.
    ok = tables(dis_score=0.75, nom_score=0.625, dis_coll=0.75, nom_coll=0.75)
    assert decide(ok, EXACT_INCUMBENT, EXACT).promote
    worse = tables(dis_score=0.75, nom_score=0.625 - 2**-53, dis_coll=0.75, nom_coll=0.75)
    assert names_failed(decide(worse, EXACT_INCUMBENT, EXACT)) == ["nominal_drop"]


def test_a_candidate_better_on_both_sets_is_promoted() -> None:
    # Nominal +0.05 (0.90 -> 0.95) is a gain, not a "drop" of 0.05: the bound is one-sided.
    d = decide(tables(dis_score=0.70, nom_score=0.95, dis_coll=0.95, nom_coll=1.0), INCUMBENT)
    assert d.promote and names_failed(d) == []
    nominal = next(c for c in d.checks if c.name == "nominal_drop")
    assert (nominal.candidate, nominal.incumbent) == (0.95, 0.90)


@pytest.mark.parametrize("split", ["disengagement", "nominal"])
def test_a_collision_fall_of_exactly_the_tolerance_is_allowed(split) -> None:
    # 0.75 - 0.625 = 0.125 = collision_tolerance -> passes; one ulp more -> that check fails.
    key = {"disengagement": "dis_coll", "nominal": "nom_coll"}[split]
    base = {"dis_score": 0.75, "nom_score": 0.75, "dis_coll": 0.75, "nom_coll": 0.75}
    assert decide(tables(**(base | {key: 0.625})), EXACT_INCUMBENT, EXACT).promote
    d = decide(tables(**(base | {key: 0.625 - 2**-53})), EXACT_INCUMBENT, EXACT)
    assert names_failed(d) == [f"collisions_{split}"]


def test_better_collisions_pass_and_every_check_records_its_values() -> None:
    # Fewer collisions (a higher metric) on both sets with tolerance 0 pass; each check
    # carries the candidate's and incumbent's numbers and its bound as a sentence.
    cand = tables(dis_score=0.70, nom_score=0.90, dis_coll=1.0, nom_coll=1.0)
    d = decide(cand, INCUMBENT)
    assert d.promote
    got = {c.name: (c.passed, c.candidate, c.incumbent, c.bound) for c in d.checks}
    assert got == {
        "valid": (True, None, None, "every value finite and present"),
        "disengagement_gain": (True, 0.70, 0.60, "gain >= 0.01"),
        "nominal_drop": (True, 0.90, 0.90, "drop <= 0.01"),
        "collisions_disengagement": (
            True, 1.0, 0.90, "no_ego_at_fault_collisions falls by <= 0.0"
        ),
        "collisions_nominal": (True, 1.0, 0.95, "no_ego_at_fault_collisions falls by <= 0.0"),
    }  # fmt: skip


def test_the_rejection_reason_lists_every_failed_check_x100() -> None:
    # Gain 0.605 - 0.60 < 0.01 and nominal drop 0.90 - 0.85 = 0.05 > 0.01: both listed, in
    # check order, values x100 with two decimals.
    d = decide(tables(dis_score=0.605, nom_score=0.85), INCUMBENT)
    assert d.reason == (
        "rejected: disengagement_gain 60.50 vs 60.00 (gain >= 0.01); "
        "nominal_drop 85.00 vs 90.00 (drop <= 0.01)"
    )


@pytest.mark.parametrize("who", ["candidate", "incumbent"])
@pytest.mark.parametrize("split", ["disengagement", "nominal"])
@pytest.mark.parametrize("metric", ["score", "no_ego_at_fault_collisions"])
def test_any_missing_value_rejects_and_is_named(who, split, metric) -> None:
    good = tables(dis_score=0.8)
    broken = {s: dict(t) for s, t in good.items()}
    del broken[split][metric]
    cand, inc = (broken, INCUMBENT) if who == "candidate" else (good, broken)
    d = decide(cand, inc)
    assert not d.promote and [c.name for c in d.checks] == ["valid"]
    assert d.reason == f"rejected: no value for {who} {split} {metric}"


# --- found by mutation testing (docs/TESTING.md) -----------------------------------------


def test_promote_is_a_bool_and_the_document_has_exactly_its_keys() -> None:
    # ``promote`` is True / False, never another falsy value: callers store and compare it.
    for d in (
        decide(tables(dis_score=0.605), INCUMBENT),
        decide(tables(dis_score=None), INCUMBENT),
    ):
        assert d.promote is False
    assert decide(tables(dis_score=0.7), INCUMBENT).promote is True
    doc = decide(tables(dis_score=0.605), INCUMBENT).as_dict()
    assert set(doc) == {"promote", "reason", "checks"}
    assert doc["reason"].startswith("rejected: disengagement_gain")
    assert set(doc["checks"][1]) == {"name", "passed", "candidate", "incumbent", "bound"}


def test_a_zero_score_is_written_as_zero() -> None:
    # A candidate that scores 0 (every scene failed) reads "0.00", not a missing value.
    d = decide(tables(dis_score=0.0), INCUMBENT)
    assert d.reason == "rejected: disengagement_gain 0.00 vs 60.00 (gain >= 0.01)"
    d = decide(tables(dis_score=0.0), tables(dis_score=0.0))
    assert d.reason == "rejected: disengagement_gain 0.00 vs 0.00 (gain >= 0.01)"


def test_every_missing_value_is_named_in_order() -> None:
    d = decide({"disengagement": {"score": 0.7}}, INCUMBENT)
    assert d.reason == (
        "rejected: no value for candidate disengagement no_ego_at_fault_collisions, "
        "candidate nominal score, candidate nominal no_ego_at_fault_collisions"
    )
