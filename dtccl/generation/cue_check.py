"""Does a generated hotspot scene hold its decisive cue? Read from the scene alone.

A hotspot is a hotspot because of one decisive cue (``dtccl.generation.templates``); a scene that
lost it is a nominal drive under a hotspot's name, and scores and training sets built on it
lie. ``check_cue`` looks at the recorded scenario (agent ids carry the template's role,
``{role}-{index}``; the light states are in the scenario): the cue agent is there and visible
after "now", or the route's signal at the place turns from green to yellow after "now".
``cue_summary`` counts per kind. ``dtccl scenarios check`` prints it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from dtccl.generation.templates import CUE_ROLES
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_YELLOW
from dtccl.world.routes.types import NOMINAL, RED_LIGHT, RoutePlace
from dtccl.world.scenes.types import Scenario


@dataclass(frozen=True)
class CueCheck:
    """One scene's verdict: ``held`` (its decisive cue is in the log), else ``reason``."""

    scenario_id: str
    kind: str
    held: bool
    reason: str = ""


def _red_light_rows(scenario: Scenario, place: RoutePlace | None) -> list[int]:
    """Rows of ``scenario.light_states`` that may be the signal the red-light template turns:
    the one at the route's stop line nearest to ``place`` (as the template finds it), or
    without a place every signal of the route in the scene."""
    ref = scenario.reference
    lanes = [lane for lane in ref.stop_light_lane if lane]
    if place is not None and len(ref.stop_s):
        lanes = [ref.stop_light_lane[int(np.argmin(np.abs(ref.stop_s - place.s)))]]
    return [scenario.light_lane_ids.index(x) for x in lanes if x in scenario.light_lane_ids]


def check_cue(scenario: Scenario, place: RoutePlace | None = None) -> CueCheck:
    """Whether ``scenario`` holds its kind's decisive cue; ``place`` (the route's place of
    that name) pins the red light's signal, else any signal of the route in the scene."""
    kind, h = scenario.kind, scenario.history_steps
    if kind == NOMINAL:
        return CueCheck(scenario.id, kind, True)
    if kind == RED_LIGHT:
        rows = _red_light_rows(scenario, place)
        for r in rows:
            st = scenario.light_states[r]
            on = np.nonzero(st[h + 1 :] == LIGHT_YELLOW)[0]
            if len(on) and (st[: h + 1 + on[0]] == LIGHT_GREEN).all():
                return CueCheck(scenario.id, kind, True)
        if not rows:
            return CueCheck(scenario.id, kind, False, "the route's signal is not in the scene")
        return CueCheck(scenario.id, kind, False, "the signal does not turn yellow after now")
    role = CUE_ROLES.get(kind)
    if role is None:
        return CueCheck(scenario.id, kind, False, f"unknown kind {kind!r}")
    rows = [i for i, a in enumerate(scenario.agents.ids) if a.rsplit("-", 1)[0] == role]
    if not rows:
        return CueCheck(scenario.id, kind, False, f"no {role} agent")
    if not scenario.agents.valid[rows, h:].any():
        return CueCheck(scenario.id, kind, False, f"the {role} agent is never seen after now")
    return CueCheck(scenario.id, kind, True)


def cue_summary(checks: Iterable[CueCheck]) -> dict[str, dict]:
    """Per kind: ``scenes``, ``with_cue`` and the ids (with reasons) of those ``without``."""
    out: dict[str, dict] = {}
    for c in checks:
        row = out.setdefault(c.kind, {"scenes": 0, "with_cue": 0, "without": []})
        row["scenes"] += 1
        if c.held:
            row["with_cue"] += 1
        else:
            row["without"].append({"scenario_id": c.scenario_id, "reason": c.reason})
    return dict(sorted(out.items()))


__all__ = ["CueCheck", "check_cue", "cue_summary"]
