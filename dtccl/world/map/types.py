"""Typed road-network model.

A ``RoadMap`` is an immutable bundle of lanes, lane connectors (lanes with
``is_connector=True``: the paths through a junction), crosswalks, stop lines, traffic-light
groups with their phase programs, road edges / guardrails, junction areas and bus stops.
Spatial queries (nearest lanes, distance outside the drivable area) are built lazily on first
use and are vectorised over many points.

Coordinates are metres in a local, projected frame (x east, y north).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from dtccl.geometry import FloatArray, polyline_lengths

# Light states of one signal link, as small ints so they batch into arrays.
LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED, LIGHT_UNKNOWN = 0, 1, 2, 3
_SUMO_STATE_TO_LIGHT = {
    "G": LIGHT_GREEN,
    "g": LIGHT_GREEN,  # green without priority (must yield): still "go" for the light check
    "s": LIGHT_GREEN,
    "y": LIGHT_YELLOW,
    "u": LIGHT_YELLOW,
    "r": LIGHT_RED,
    "o": LIGHT_UNKNOWN,
    "O": LIGHT_UNKNOWN,
}


@dataclass(frozen=True)
class TrafficLightLink:
    """A lane connector's signal: link ``index`` of light group ``group_id``."""

    group_id: str
    index: int


@dataclass(frozen=True)
class Lane:
    """A lane or a lane connector.

    ``centerline``, ``left_boundary`` and ``right_boundary`` are ``(N, 2)`` polylines in the
    direction of travel. ``successors`` / ``predecessors`` are lane ids (a road lane's
    successors are connectors and vice versa). ``lane_index`` counts from the right, 0 first.
    """

    id: str
    centerline: FloatArray
    left_boundary: FloatArray
    right_boundary: FloatArray
    width: float
    speed_limit: float
    successors: tuple[str, ...] = ()
    predecessors: tuple[str, ...] = ()
    is_connector: bool = False
    road_id: str = ""
    lane_index: int = 0
    junction_id: str | None = None
    left_neighbor: str | None = None
    right_neighbor: str | None = None
    traffic_light: TrafficLightLink | None = None
    allows_bus: bool = True
    turn: Literal["straight", "left", "right", "uturn", "none"] = "none"

    @cached_property
    def length(self) -> float:
        return float(polyline_lengths(self.centerline)[-1])

    @cached_property
    def polygon(self) -> FloatArray:
        """Lane area as a closed ring ``(2N, 2)``: left boundary then reversed right."""
        return np.concatenate([self.left_boundary, self.right_boundary[::-1]])


@dataclass(frozen=True)
class Crosswalk:
    """A pedestrian crossing; ``polygon`` is ``(K, 2)``."""

    id: str
    polygon: FloatArray
    lane_ids: tuple[str, ...] = ()  # lanes (or connectors) it crosses


@dataclass(frozen=True)
class StopLine:
    """Where a lane ends before a junction; ``points`` is the ``(2, 2)`` line segment."""

    id: str
    lane_id: str
    points: FloatArray
    light: TrafficLightLink | None = None


@dataclass(frozen=True)
class TrafficLightGroup:
    """A signal controller with a cyclic phase program.

    ``phase_states[k]`` has one character per link (SUMO's codes: G/g green, y yellow,
    r red, ...) and lasts ``phase_durations[k]`` seconds; the cycle starts at ``offset`` s.
    """

    id: str
    phase_durations: tuple[float, ...]
    phase_states: tuple[str, ...]
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not self.phase_durations or len(self.phase_durations) != len(self.phase_states):
            raise ValueError(f"TrafficLightGroup {self.id!r}: phases and durations differ")
        if any(d <= 0 for d in self.phase_durations):
            raise ValueError(f"TrafficLightGroup {self.id!r}: phase durations must be > 0")

    @property
    def cycle(self) -> float:
        return float(sum(self.phase_durations))

    def link_states(self, t: FloatArray | float, index: int) -> np.ndarray:
        """Light state (``LIGHT_*`` ints) of link ``index`` at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)
        ends = np.cumsum(self.phase_durations)
        phase = np.searchsorted(ends, np.mod(t - self.offset, self.cycle), side="right")
        phase = np.minimum(phase, len(ends) - 1)
        codes = np.array(
            [_SUMO_STATE_TO_LIGHT.get(s[index], LIGHT_UNKNOWN) for s in self.phase_states]
        )
        return codes[phase]


@dataclass(frozen=True)
class RoadEdge:
    """A boundary of the road: ``kind`` is a plain road edge (kerb) or a guardrail."""

    id: str
    points: FloatArray  # (N, 2)
    kind: Literal["road_edge", "guardrail"] = "road_edge"


@dataclass(frozen=True)
class Junction:
    id: str
    polygon: FloatArray  # (K, 2)


@dataclass(frozen=True)
class BusStop:
    """A stop on ``lane_id`` between arc lengths ``start_s`` and ``end_s`` (m)."""

    id: str
    name: str
    lane_id: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class RoadMap:
    """An immutable road network with lazily built spatial indices."""

    name: str
    lanes: Mapping[str, Lane]
    crosswalks: tuple[Crosswalk, ...] = ()
    stop_lines: tuple[StopLine, ...] = ()
    lights: Mapping[str, TrafficLightGroup] = field(default_factory=dict)
    road_edges: tuple[RoadEdge, ...] = ()
    junctions: tuple[Junction, ...] = ()
    bus_stops: tuple[BusStop, ...] = ()
    attribution: str = ""

    def lane(self, lane_id: str) -> Lane:
        try:
            return self.lanes[lane_id]
        except KeyError:
            raise KeyError(f"map {self.name!r} has no lane {lane_id!r}") from None

    @cached_property
    def lane_ids(self) -> tuple[str, ...]:
        return tuple(self.lanes)

    @cached_property
    def _lane_tree(self):  # shapely.STRtree over lane centerlines, same order as lane_ids
        import shapely

        lines = [shapely.linestrings(self.lanes[i].centerline) for i in self.lane_ids]
        return shapely.STRtree(lines)

    @cached_property
    def _drivable_tree(self):  # shapely.STRtree over lane and junction polygons
        import shapely

        polys = [shapely.make_valid(shapely.polygons(ln.polygon)) for ln in self.lanes.values()]
        polys += [shapely.make_valid(shapely.polygons(j.polygon)) for j in self.junctions]
        return shapely.STRtree([p for p in polys if not p.is_empty])

    def nearest_lane_ids(self, points: FloatArray) -> list[str]:
        """Id of the lane whose centerline is nearest to each point ``(M, 2)``."""
        import shapely

        pts = shapely.points(np.asarray(points, dtype=np.float64).reshape(-1, 2))
        idx = self._lane_tree.query_nearest(pts, all_matches=False)
        order = np.argsort(idx[0])
        return [self.lane_ids[i] for i in idx[1][order]]

    def lanes_within(self, point: FloatArray, radius: float) -> list[str]:
        """Ids of lanes whose centerline passes within ``radius`` m of ``point`` ``(2,)``."""
        import shapely

        p = shapely.points(np.asarray(point, dtype=np.float64))
        hits = self._lane_tree.query(p, predicate="dwithin", distance=radius)
        return [self.lane_ids[i] for i in sorted(hits)]

    def distance_outside_drivable(self, points: FloatArray) -> FloatArray:
        """Distance (m) from each point ``(..., 2)`` to the drivable area; 0 when inside."""
        import shapely

        pts_arr = np.asarray(points, dtype=np.float64)
        flat = pts_arr.reshape(-1, 2)
        pts = shapely.points(flat)
        idx, dist = self._drivable_tree.query_nearest(pts, return_distance=True, all_matches=False)
        out = np.empty(len(flat))
        out[idx[0]] = dist
        return out.reshape(pts_arr.shape[:-1])

    def in_drivable_area(self, points: FloatArray, tolerance: float = 0.0) -> np.ndarray:
        """True where a point ``(..., 2)`` lies within ``tolerance`` m of the drivable area."""
        return self.distance_outside_drivable(points) <= tolerance

    @cached_property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over all lane boundaries."""
        pts = np.concatenate([ln.polygon for ln in self.lanes.values()])
        return (*pts.min(0), *pts.max(0))
