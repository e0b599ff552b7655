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
