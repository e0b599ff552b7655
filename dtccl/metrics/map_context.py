"""Everything the metrics need from the map about the ego, computed once per run.

``MapIndex`` holds the shapely trees of one ``RoadMap`` (lane polygons, junction polygons,
centerlines); it is built on first use and cached for as long as the map lives.
``EgoMapContext`` holds per-frame facts about the ego on that map: which lanes hold each
footprint corner, whether the ego is within its lane(s), in an intersection, the current lane
with its heading and speed limit, how far each corner is outside the drivable area, and the
progress of ego and expert along the expert's driven path.

All spatial queries are batched over frames (one STRtree query per kind of point), so a run
costs the same on a 10-lane map and on the 4,445-lane Berlin network.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from dtccl.geometry import FloatArray, polyline_lengths, wrap_angle
from dtccl.metrics.inputs import MetricInput
from dtccl.vehicle import footprint_center, footprint_corners
from dtccl.world.map.types import RoadMap

# Footprint corner order (dtccl.vehicle.footprint_corners): FL, RL, RR, FR.
FL, RL, RR, FR = range(4)
_HEADING_PROBE = 0.5  # m either side of the foot point used to read a lane's heading
_MIN_STEP = 1e-6  # m: consecutive expert path points closer than this are merged
_PATH_EXTENSION = 10.0  # m beyond the ego's travelled length, added to each path end


@dataclass(frozen=True, eq=False)
class MapIndex:
    """Spatial index of one ``RoadMap``; arrays are ``(L,)`` in ``lane_ids`` order."""

    lane_ids: tuple[str, ...]
    lane_tree: shapely.STRtree  # over lane polygons
    centerlines: np.ndarray  # shapely LineStrings
    speed_limit: FloatArray  # m/s, NaN where the map gives none (<= 0)
    is_connector: np.ndarray
    successors: tuple[frozenset[int], ...]
    predecessors: tuple[frozenset[int], ...]
    junction_tree: shapely.STRtree | None

    @classmethod
    def build(cls, road_map: RoadMap) -> MapIndex:
        ids = road_map.lane_ids
        pos = {lane_id: i for i, lane_id in enumerate(ids)}
        lanes = [road_map.lanes[i] for i in ids]
        polys = [shapely.make_valid(shapely.polygons(ln.polygon)) for ln in lanes]
        lines = [shapely.linestrings(ln.centerline) for ln in lanes]
        limits = np.array([ln.speed_limit for ln in lanes], dtype=np.float64).reshape(-1)
        limits = np.where(np.isfinite(limits) & (limits > 0), limits, np.nan)
        junctions = [shapely.make_valid(shapely.polygons(j.polygon)) for j in road_map.junctions]
        return cls(
            lane_ids=ids,
            lane_tree=shapely.STRtree(polys),
            centerlines=np.array(lines, dtype=object),
            speed_limit=limits,
            is_connector=np.array([ln.is_connector for ln in lanes], dtype=bool).reshape(-1),
            successors=tuple(frozenset(pos[s] for s in ln.successors if s in pos) for ln in lanes),
            predecessors=tuple(
                frozenset(pos[p] for p in ln.predecessors if p in pos) for ln in lanes
            ),
            junction_tree=shapely.STRtree(junctions) if junctions else None,
        )


# id(road_map) -> (weak reference to the map, its index). The weakref's callback drops the
# entry when the map is collected, so an id is never reused for a stale index. Public so that
# a test can see an entry go with its map.
INDEX_CACHE: dict[int, tuple[weakref.ref, MapIndex]] = {}


def map_index(road_map: RoadMap) -> MapIndex:
    """The (cached) ``MapIndex`` of ``road_map``; built on first use."""
    key = id(road_map)
    hit = INDEX_CACHE.get(key)
    if hit is not None and hit[0]() is road_map:
        return hit[1]
    index = MapIndex.build(road_map)

    def forget(_ref: object, k: int = key) -> None:  # when the map is collected
        INDEX_CACHE.pop(k, None)

    ref = weakref.ref(road_map, forget)
    INDEX_CACHE[key] = (ref, index)
    return index


def _corner_sets(
    corner_pt: np.ndarray, lane: np.ndarray, frames: np.ndarray
) -> dict[int, tuple[frozenset[int], ...]]:
    """Per frame in ``frames``, the lane sets of its four corners, from query pairs
    ``corner_pt (P,)`` (= 4 * frame + corner) and ``lane (P,)``."""
    want = np.isin(corner_pt // 4, frames)
    groups: dict[int, list[set[int]]] = {int(f): [set(), set(), set(), set()] for f in frames}
    for pt, ln in zip(corner_pt[want].tolist(), lane[want].tolist(), strict=True):
        groups[pt // 4][pt % 4].add(ln)
    return {f: tuple(frozenset(c) for c in g) for f, g in groups.items()}


def _corners_within_lanes(
    corner_sets: tuple[frozenset[int], ...], index: MapIndex
) -> tuple[bool, bool]:
    """nuPlan's "corners in common or connected lane/lane connectors" rule for one frame.

    Returns ``(off_lane, within)``: ``off_lane`` if any corner lies in no lane; ``within`` if
    all corners share a lane, or the rear corners' lanes lead (via successors) into the lanes
    of the diagonally opposite front corners (the footprint spans a lane and its connector).
    """
    if any(not s for s in corner_sets):
        return True, False
    fl, rl, rr, fr = corner_sets
    if fl & rl & rr & fr:
        return False, True

    def succ(s: frozenset[int]) -> frozenset[int]:
        return s.union(*(index.successors[i] for i in s))

    def pred(s: frozenset[int]) -> frozenset[int]:
        return s.union(*(index.predecessors[i] for i in s))

    rr_ext, rl_ext = succ(rr), succ(rl)
    if not ((rl & rr_ext) | (rr & rl_ext)):
        return False, False
    return False, bool((pred(fl) & rr_ext) & (pred(fr) & rl_ext))


def _lane_headings(index: MapIndex, lanes: np.ndarray, points: np.ndarray) -> FloatArray:
    """Heading of each lane ``lanes (P,)`` at the foot point of ``points`` (P shapely points)."""
    lines = index.centerlines[lanes]
    s = shapely.line_locate_point(lines, points)
    length = shapely.length(lines)
    p0 = shapely.get_coordinates(
        shapely.line_interpolate_point(lines, np.clip(s - _HEADING_PROBE, 0.0, length))
    )
    p1 = shapely.get_coordinates(
        shapely.line_interpolate_point(lines, np.clip(s + _HEADING_PROBE, 0.0, length))
    )
    d = p1 - p0
    return np.arctan2(d[:, 1], d[:, 0])


def _path_progress(
    path_xy: FloatArray, start_yaw: float, end_yaw: float, extension: float, *points: FloatArray
) -> list[FloatArray]:
    """Arc length of each point set ``(T, 2)`` on ``path_xy``, relative to its first point.

    The path is first stripped of repeated points and then extended straight by ``extension``
    metres at both ends (along its end segments, or the given yaws where it has none), so that
    driving backwards past the start gives negative progress instead of being clamped to 0.
    """
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path_xy, axis=0), axis=1) > _MIN_STEP])
    path = path_xy[keep]
    if len(path) >= 2:
        d0, d1 = path[1] - path[0], path[-1] - path[-2]
        start_yaw, end_yaw = np.arctan2(d0[1], d0[0]), np.arctan2(d1[1], d1[0])
    u0 = np.array([np.cos(start_yaw), np.sin(start_yaw)])
    u1 = np.array([np.cos(end_yaw), np.sin(end_yaw)])
    ext = np.concatenate([path[:1] - extension * u0, path, path[-1:] + extension * u1])
    line = shapely.linestrings(ext)
    out = []
    for pts in points:
        s = shapely.line_locate_point(line, shapely.points(pts))
        out.append(s - s[0])
    return out


@dataclass(frozen=True, eq=False)
class EgoMapContext:
    """Per-frame facts about the ego on the map; every array is ``(T, ...)``.

    - ``center_xy (T, 2)``: footprint centre; ``corners (T, 4, 2)``: FL, RL, RR, FR
    - ``corner_hits (2, P)``: pairs (4 * frame + corner, lane index into ``index.lane_ids``)
      of corners lying in lane polygons; ``footprint_lane_ids`` gives them per frame
    - ``off_lane (T,)``: some corner lies in no lane or connector
    - ``multiple_lanes (T,)``: every corner is in a lane, but no lane (or lane + connector
      pair) holds them all: the ego straddles lanes
    - ``within_lanes (T,)`` = not off_lane and not multiple_lanes (nuPlan's "in common or
      connected route objects")
    - ``in_intersection (T,)``: the rear axle is in a junction polygon or on a connector
    - ``current_lane (T,)``: lane holding the footprint centre with the best heading match
      (-1: none); ``lane_heading (T,)``: that lane's heading at the centre's foot point (NaN:
      none); ``speed_limit (T,)``: its limit (NaN: none or unknown)
    - ``corner_outside (T, 4)``: distance (m) of each corner outside the drivable area
    - ``ego_progress (T,)`` / ``expert_progress (T,)``: arc length (m) of the ego's / expert's
      footprint centre along the expert's driven path, relative to frame 0
    """

    index: MapIndex
    center_xy: FloatArray
    corners: FloatArray
    corner_hits: np.ndarray
    off_lane: np.ndarray
    multiple_lanes: np.ndarray
    within_lanes: np.ndarray
    in_intersection: np.ndarray
    current_lane: np.ndarray
    lane_heading: FloatArray
    speed_limit: FloatArray
    corner_outside: FloatArray
    ego_progress: FloatArray
    expert_progress: FloatArray

    @property
    def num_frames(self) -> int:
        return self.center_xy.shape[0]

    @cached_property
    def footprint_lane_ids(self) -> tuple[tuple[str, ...], ...]:
        """Per frame, the ids of the lanes / connectors holding some footprint corner."""
        per_frame: list[set[int]] = [set() for _ in range(self.num_frames)]
        for pt, ln in zip(self.corner_hits[0].tolist(), self.corner_hits[1].tolist(), strict=True):
            per_frame[pt // 4].add(ln)
        return tuple(tuple(self.index.lane_ids[i] for i in sorted(s)) for s in per_frame)

    @property
    def current_lane_ids(self) -> tuple[str | None, ...]:
        return tuple(self.index.lane_ids[i] if i >= 0 else None for i in self.current_lane)

    @classmethod
    def build(cls, inp: MetricInput) -> EgoMapContext:
        """Compute the context of run ``inp`` (one batched query per point kind)."""
        index = map_index(inp.road_map)
        ego = inp.ego_states
        t = ego.shape[0]
        center, _ = footprint_center(ego, inp.vehicle)  # (T, 2)
        corners = footprint_corners(ego, inp.vehicle)  # (T, 4, 2)

        # One query for corners, centres and rear axles: (4T + T + T) points.
        pts_xy = np.concatenate([corners.reshape(-1, 2), center, ego[:, :2]])
        pts = shapely.points(pts_xy)
        hits = index.lane_tree.query(pts, predicate="intersects")  # (2, P)
        k_sel = hits[0] < 4 * t
        k_pt, k_lane = hits[0][k_sel], hits[1][k_sel]  # corner pairs: 4 * frame + corner, lane

        # Within lanes. Fast path: some lane holds all four corners (pairs are unique per
        # point and lane, so a (frame, lane) key seen 4 times means all four corners).
        corner_in_lane = np.bincount(k_pt, minlength=4 * t).reshape(t, 4) > 0
        off_lane = ~corner_in_lane.all(axis=1)
        keys, counts = np.unique((k_pt // 4) * len(index.lane_ids) + k_lane, return_counts=True)
        within = np.zeros(t, dtype=bool)
        within[keys[counts == 4] // len(index.lane_ids)] = True
        rest = np.nonzero(~off_lane & ~within)[0]  # frames that need the connected-lanes rule
        memo: dict[tuple[frozenset[int], ...], bool] = {}
        for f, cs in _corner_sets(k_pt, k_lane, rest).items():
            if cs not in memo:
                memo[cs] = _corners_within_lanes(cs, index)[1]
            within[f] = memo[cs]
        multiple = ~off_lane & ~within

        # Current lane: lanes holding the centre point, best heading match first.
        c_sel = (hits[0] >= 4 * t) & (hits[0] < 5 * t)
        c_frame, c_lane = hits[0][c_sel] - 4 * t, hits[1][c_sel]
        current = np.full(t, -1, dtype=np.int64)
        heading = np.full(t, np.nan)
        if len(c_frame):
            h = _lane_headings(index, c_lane, pts[4 * t + c_frame])
            err = np.abs(wrap_angle(ego[c_frame, 2] - h))
            order = np.lexsort((c_lane, err, c_frame))  # per frame: best heading, then index
            first = order[np.unique(c_frame[order], return_index=True)[1]]
            current[c_frame[first]] = c_lane[first]
            heading[c_frame[first]] = h[first]
        limit = np.where(current >= 0, index.speed_limit[np.maximum(current, 0)], np.nan)

        # Intersection: rear axle on a connector or inside a junction polygon.
        r_sel = hits[0] >= 5 * t
        in_inter = np.zeros(t, dtype=bool)
        r_frame, r_lane = hits[0][r_sel] - 5 * t, hits[1][r_sel]
        in_inter[r_frame[index.is_connector[r_lane]]] = True
        if index.junction_tree is not None:
            j_hits = index.junction_tree.query(pts[5 * t :], predicate="intersects")
            in_inter[j_hits[0]] = True

        # A corner inside a lane polygon is 0 m outside; only the others need a distance.
        outside = np.zeros((t, 4))
        if off_lane.any():
            outside[~corner_in_lane] = inp.road_map.distance_outside_drivable(
                corners[~corner_in_lane]
            )

        exp_center, _ = footprint_center(inp.expert_states, inp.vehicle)
        travelled = float(np.sum(np.linalg.norm(np.diff(center, axis=0), axis=1)))
        ego_prog, exp_prog = _path_progress(
            exp_center,
            float(inp.expert_states[0, 2]),
            float(inp.expert_states[-1, 2]),
            _PATH_EXTENSION + travelled + float(polyline_lengths(exp_center)[-1]),
            center,
            exp_center,
        )
        return cls(
            index=index,
            center_xy=center,
            corners=corners,
            corner_hits=np.stack([k_pt, k_lane]),
            off_lane=np.asarray(off_lane),
            multiple_lanes=multiple,
            within_lanes=within,
            in_intersection=in_inter,
            current_lane=current,
            lane_heading=heading,
            speed_limit=limit,
            corner_outside=outside,
            ego_progress=ego_prog,
            expert_progress=exp_prog,
        )


def build_context(inp: MetricInput) -> EgoMapContext:
    """``EgoMapContext.build(inp)``: the per-run context every metric takes."""
    return EgoMapContext.build(inp)
