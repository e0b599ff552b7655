"""Where a fake bus is on its route, and what it drives next.

A bus drives its route as a sequence of scenes, each 15 s (one scenario). Where a hotspot
place lies ahead within ``hotspot_lookahead`` the next scene is that place's template (the
hotspots are at fixed places: a bus meets them every lap); elsewhere it is a nominal scene
starting where the bus is. After a scene the bus continues from where it ended; at the end of
the route it starts the next lap from the beginning.

``RouteCursor`` is a frozen value; ``next_spec`` and ``advance_cursor`` are pure.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dtccl.generation.generator import GeneratorConfig, ScenarioSpec, route_world
from dtccl.geometry import project_to_polyline
from dtccl.world.routes.types import NOMINAL
from dtccl.world.scenes.types import Scenario

START_OFFSET = 10.0  # m after the route's first sample where a lap starts
HOTSPOT_LOOKAHEAD = 150.0  # m: a place this close ahead is the next scene
MIN_ADVANCE = 5.0  # m: a scene in which the bus barely moved still moves the cursor on


@dataclass(frozen=True)
class RouteCursor:
    """``s``: route arc length where the next scene starts; ``lap``; ``visited``: the places
    already driven this lap; ``scene``: scenes driven so far."""

    route: str
    s: float
    lap: int = 0
    visited: tuple[str, ...] = ()
    scene: int = 0


def start_cursor(route: str, rng: np.random.Generator) -> RouteCursor:
    """A cursor somewhere along ``route`` (buses of one route do not start together)."""
    _, _, ref = route_world(route)
    lo = float(ref.s[0]) + START_OFFSET
    hi = max(float(ref.s[-1]) - GeneratorConfig().nominal_margin, lo)
    return RouteCursor(route, float(rng.uniform(lo, hi)))


def next_spec(
    cursor: RouteCursor, seed: int, config: GeneratorConfig | None = None
) -> ScenarioSpec:
    """The scene the bus drives next (a hotspot at its place, or nominal from ``cursor.s``)."""
    config = config or GeneratorConfig()
    _, route, ref = route_world(cursor.route)
    ahead = sorted(
        (p for p in route.places if p.name not in cursor.visited and p.s >= cursor.s),
        key=lambda p: p.s,
    )
    if ahead and ahead[0].s - cursor.s <= HOTSPOT_LOOKAHEAD:
        place = ahead[0]
        return ScenarioSpec(cursor.route, place.kind, seed, place=place.name)
    s = cursor.s
    if s > float(ref.s[-1]) - config.nominal_margin:  # no room for a nominal scene: new lap
        s = float(ref.s[0]) + START_OFFSET
    return ScenarioSpec(cursor.route, NOMINAL, seed, start_s=s)


def end_s(scenario: Scenario, ego: np.ndarray) -> float:
    """Route arc length of the bus at the end of ``ego (T, >=2)`` (on the scene's reference)."""
    ref = scenario.reference
    s, _ = project_to_polyline(ego[-1:, :2], ref.xy)
    return float(ref.s[0] + s[0])


def advance_cursor(cursor: RouteCursor, spec: ScenarioSpec, scene_end_s: float) -> RouteCursor:
    """The cursor after driving ``spec`` to ``scene_end_s``."""
    _, _, ref = route_world(cursor.route)
    start = cursor.s
    visited = cursor.visited
    lap = cursor.lap
    if spec.kind == NOMINAL and spec.start_s is not None and spec.start_s < start:
        # The scene wrapped to the route's start: a new lap.
        lap, visited, start = lap + 1, (), spec.start_s
    if spec.place:
        visited = (*visited, spec.place)
    s = min(max(scene_end_s, start + MIN_ADVANCE), float(ref.s[-1]))
    return replace(cursor, s=s, lap=lap, visited=visited, scene=cursor.scene + 1)


__all__ = [
    "HOTSPOT_LOOKAHEAD",
    "RouteCursor",
    "advance_cursor",
    "end_s",
    "next_spec",
    "start_cursor",
]
