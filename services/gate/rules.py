"""The gate's promotion rule: does candidate pi_{t+1} replace the deployed pi_t?

Both policies are evaluated closed loop on the same held-out scenarios: a **disengagement**
set (scenes the fleet failed in, from other passes than training) and a **nominal** set
(forgetting). The candidate is promoted only if every check passes:

1. ``disengagement_gain``: its disengagement-set score rises by at least ``min_gain``
   (default 0.01 = 1 point on the x100 scale);
2. ``nominal_drop``: its nominal score falls by at most ``max_nominal_drop`` (0.01);
3. ``collisions`` (each set): its at-fault-collision metric (nuPlan's
   ``no_ego_at_fault_collisions``, 1 = no collision) does not fall by more than
   ``collision_tolerance`` (0: the collision rate must not rise);
4. ``valid``: every number it is judged on is finite and present.

Otherwise the fleet keeps pi_t. The decision lists every check with both values and the
threshold, and a one-line reason for people. Pure: inputs are the ``mean`` tables of
``dtccl.metrics.aggregate`` (values in [0, 1]).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

COLLISIONS = "no_ego_at_fault_collisions"
SCORE = "score"


@dataclass(frozen=True)
class GateConfig:
    min_gain: float = 0.01
    max_nominal_drop: float = 0.01
    collision_tolerance: float = 0.0

    def __post_init__(self) -> None:
        for name in ("min_gain", "max_nominal_drop", "collision_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GateConfig.{name} must be a finite number >= 0, got {value}")


@dataclass(frozen=True)
class GateCheck:
    """One check: the candidate's and the incumbent's values, the bound it had to meet."""

    name: str
    passed: bool
    candidate: float | None
    incumbent: float | None
    bound: str


@dataclass(frozen=True)
class GateDecision:
    promote: bool
    checks: tuple[GateCheck, ...]
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "promote": self.promote,
            "reason": self.reason,
            "checks": [c.__dict__ for c in self.checks],
        }


def _value(table: Mapping[str, Any], name: str) -> float | None:
    v = table.get(name)
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def decide(
    candidate: Mapping[str, Mapping[str, Any]],
    incumbent: Mapping[str, Mapping[str, Any]],
    config: GateConfig | None = None,
) -> GateDecision:
    """``candidate`` / ``incumbent``: ``{"disengagement": mean table, "nominal": mean table}``."""
    config = config or GateConfig()
    checks: list[GateCheck] = []
    missing = []
    values: dict[tuple[str, str, str], float | None] = {}
    for who, tables in (("candidate", candidate), ("incumbent", incumbent)):
        for split in ("disengagement", "nominal"):
            for metric in (SCORE, COLLISIONS):
                v = _value(tables.get(split, {}), metric)
                values[who, split, metric] = v
                if v is None:
                    missing.append(f"{who} {split} {metric}")
    checks.append(GateCheck("valid", not missing, None, None, "every value finite and present"))
    if missing:
        return GateDecision(False, tuple(checks), "rejected: no value for " + ", ".join(missing))

    def pair(split: str, metric: str) -> tuple[float, float]:
        c, i = values["candidate", split, metric], values["incumbent", split, metric]
        assert c is not None and i is not None
        return c, i

    c, i = pair("disengagement", SCORE)
    checks.append(
        GateCheck(
            "disengagement_gain", c - i >= config.min_gain, c, i, f"gain >= {config.min_gain}"
        )
    )
    c, i = pair("nominal", SCORE)
    checks.append(
        GateCheck(
            "nominal_drop",
            i - c <= config.max_nominal_drop,
            c,
            i,
            f"drop <= {config.max_nominal_drop}",
        )
    )
    for split in ("disengagement", "nominal"):
        c, i = pair(split, COLLISIONS)
        checks.append(
            GateCheck(
                f"collisions_{split}",
                i - c <= config.collision_tolerance,
                c,
                i,
                f"{COLLISIONS} falls by <= {config.collision_tolerance}",
            )
        )
    failed = [ch for ch in checks if not ch.passed]
    if not failed:
        gain = checks[1].candidate - checks[1].incumbent  # type: ignore[operator]
        return GateDecision(True, tuple(checks), f"promoted: disengagement score +{100 * gain:.2f}")
    words = "; ".join(
        f"{ch.name} {100 * (ch.candidate or 0):.2f} vs {100 * (ch.incumbent or 0):.2f} ({ch.bound})"
        for ch in failed
    )
    return GateDecision(False, tuple(checks), f"rejected: {words}")


__all__ = ["GateCheck", "GateConfig", "GateDecision", "decide"]
