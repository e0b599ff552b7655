"""A per-network table of map pieces for the learned planner, built once and queried fast.

Every lane and connector, crosswalk, road edge and guardrail of a ``RoadMap`` is cut into
pieces of at most ``polyline_length`` m, each resampled to ``polyline_points`` points of
[centre x, y, direction cos, sin, left x, y, right x, y] in the map frame (the channel order of
``batch_keys.MAP_POINTS``). The table is memoised per map object and piece size
(``map_memo``), so a training run or a closed loop pays for it once per network.

- Lanes / connectors: the centreline is cut into equal pieces; the side points are the feet
  of the centre points on the left and right boundary (projection, not the boundaries' own arc
  length: on a bend the inner boundary is shorter, and equal fractions would drift apart).
- Crosswalks: the centre runs along the long axis of the polygon's minimum rotated rectangle
  (the walking direction across the road); the sides are the rectangle's long edges.
- Road edges and guardrails: sides equal the centre (a line has no width).

``query`` returns for many positions at once the nearest pieces within a radius, nearest first,
where the distance to a piece is that to its nearest centre point (spaced at most
``polyline_length / (polyline_points - 1)`` m apart).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from dtccl.geometry import (
    FloatArray,
    interpolate_polyline,
    polyline_lengths,
    project_to_polyline,
)
from dtccl.planners.learned.batch_keys import (
    MAP_CHANNELS,
    POLYLINE_CONNECTOR,
    POLYLINE_CROSSWALK,
    POLYLINE_GUARDRAIL,
    POLYLINE_LANE,
    POLYLINE_ROAD_EDGE,
)
from dtccl.world.map.build import dedupe_points, map_memo
from dtccl.world.map.types import RoadMap


@dataclass(frozen=True, eq=False)
class MapPolylines:
    """All map pieces of one network (``M`` pieces of ``P`` points), in the map frame.

    - ``points (M, P, 8)``: [x, y, cos, sin, left x, left y, right x, right y]
    - ``kind (M,)``: ``POLYLINE_*``; ``speed_limit (M,)`` (m/s, 0 where none)
    - ``lane (M,)``: index into ``lane_ids`` of the lane a piece belongs to (-1: not a lane)
    - ``lane_ids``: the map's lane ids (``RoadMap.lane_ids`` order); ``lane_index`` inverts it
    - ``anchor (M, 2)``: bounding-box centre of each piece's centre points, the k-d tree's
      points; ``reach``: the largest distance from an anchor to a centre point of its piece
      (bounds the error of ranking pieces by their anchor)
    """

    points: FloatArray
    kind: np.ndarray
    speed_limit: FloatArray
    lane: np.ndarray
    lane_ids: tuple[str, ...]
    lane_index: dict[str, int]
    anchor: FloatArray
    reach: float
    tree: cKDTree | None

    @property
    def num_pieces(self) -> int:
        return int(self.kind.shape[0])

    @cached_property
    def centre(self) -> FloatArray:
        """``(M, P, 2)`` contiguous centre points (the distance queries' hot array)."""
        return np.ascontiguousarray(self.points[:, :, :2])

    def lanes_mask(self, lane_ids: Iterable[str]) -> np.ndarray:
        """``(M,)`` True for pieces of the lanes named in ``lane_ids`` (unknown ids ignored)."""
        rows = [self.lane_index[x] for x in lane_ids if x in self.lane_index]
        on = np.zeros(len(self.lane_ids) + 1, dtype=bool)  # last slot: "not a lane" (-1)
        on[rows] = True
        return on[self.lane]

    def query(self, xy: FloatArray, k: int, radius: float) -> tuple[np.ndarray, FloatArray]:
        """The ``k`` nearest pieces within ``radius`` m of each position ``xy (Q, 2)``.

        Returns ``index (Q, k)`` int64 (-1 pad) and ``distance (Q, k)`` (inf pad), nearest
        first. Candidates come from the k-d tree of anchors; a row is redone with more
        candidates until no piece left out can be nearer than the ones kept, so the result
        is exact (the distance being to the piece's nearest centre point).
        """
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        q = xy.shape[0]
        index = np.full((q, k), -1, dtype=np.int64)
        dist = np.full((q, k), np.inf)
        m = self.num_pieces
        if m == 0 or q == 0 or k <= 0:
            return index, dist
        todo = np.flatnonzero(np.all(np.isfinite(xy), axis=1))
        cand = min(m, k + 16)
        while todo.size:
            d_anchor, idx = self.tree.query(  # type: ignore[union-attr]
                xy[todo], k=cand, distance_upper_bound=radius + self.reach
            )
            d_anchor, idx = d_anchor.reshape(len(todo), cand), idx.reshape(len(todo), cand)
            found = idx < m  # missing neighbours come back as index m, distance inf
            safe = np.where(found, idx, 0)
            diff = self.centre[safe]  # (Q', cand, P, 2), a fresh array
            diff -= xy[todo, None, None, :]
            diff *= diff
            exact = np.sqrt(np.min(diff[..., 0] + diff[..., 1], axis=-1))
            exact = np.where(found & (exact <= radius), exact, np.inf)
            take = min(k, cand)
            order = np.argsort(exact, axis=1, kind="stable")[:, :take]
            best = np.take_along_axis(exact, order, axis=1)
            kept = np.take_along_axis(safe, order, axis=1)
            index[todo, :take] = np.where(np.isfinite(best), kept, -1)
            dist[todo, :take] = best
            # Pieces beyond the candidates have anchors at least d_anchor[:, -1] away, so
            # their centre points at least that minus ``reach``: the row is complete unless
            # such a piece could still beat the k-th kept one (or the radius).
            kth = best[:, -1] if take == k else np.full(len(todo), np.inf)
            last = d_anchor[:, -1]
            incomplete = np.isfinite(last) & (last - self.reach <= np.minimum(kth, radius))
            if cand >= m or not incomplete.any():
                break
            todo = todo[incomplete]
            cand = min(m, 2 * cand)
        return index, dist


def map_polylines(road_map: RoadMap, polyline_length: float, polyline_points: int) -> MapPolylines:
    """The piece table of ``road_map`` (memoised per map object and piece size)."""
    key = f"learned.map_polylines:{float(polyline_length)!r}:{int(polyline_points)}"
    return map_memo(
        road_map, key, lambda: build_map_polylines(road_map, polyline_length, polyline_points)
    )


def build_map_polylines(
    road_map: RoadMap, polyline_length: float, polyline_points: int
) -> MapPolylines:
    """Cut every map element into pieces (uncached; see ``map_polylines``)."""
    if polyline_length <= 0 or polyline_points < 2:
        raise ValueError(
            f"need polyline_length > 0 and polyline_points >= 2, got "
            f"{polyline_length} and {polyline_points}"
        )
    p = int(polyline_points)
    pieces: list[FloatArray] = []  # each (n, P, 8)
    kinds: list[np.ndarray] = []
    limits: list[FloatArray] = []
    lanes: list[np.ndarray] = []
    lane_ids = road_map.lane_ids
    lane_index = {lid: i for i, lid in enumerate(lane_ids)}

    def add(block: FloatArray | None, kind: int, limit: float, lane: int) -> None:
        if block is None:
            return
        n = block.shape[0]
        pieces.append(block)
        kinds.append(np.full(n, kind, dtype=np.int64))
        limits.append(np.full(n, limit))
        lanes.append(np.full(n, lane, dtype=np.int64))

    for i, lid in enumerate(lane_ids):
        lane = road_map.lanes[lid]
        block = _lane_pieces(
            lane.centerline, lane.left_boundary, lane.right_boundary, polyline_length, p
        )
        kind = POLYLINE_CONNECTOR if lane.is_connector else POLYLINE_LANE
        add(block, kind, float(lane.speed_limit), i)

    if road_map.crosswalks:
        from dtccl.world.map.crosswalks import crosswalk_axes

        _, ends, half_width = crosswalk_axes(road_map)
        for (a, b), hw in zip(ends, half_width, strict=True):
            axis = np.stack([a, b])
            seg = b - a
            normal = np.array([-seg[1], seg[0]]) / max(float(np.linalg.norm(seg)), 1e-9)
            add(
                _lane_pieces(axis, axis + hw * normal, axis - hw * normal, polyline_length, p),
                POLYLINE_CROSSWALK,
                0.0,
                -1,
            )

    for edge in road_map.road_edges:
        kind = POLYLINE_GUARDRAIL if edge.kind == "guardrail" else POLYLINE_ROAD_EDGE
        add(_line_pieces(edge.points, polyline_length, p), kind, 0.0, -1)

    if pieces:
        points = np.concatenate(pieces)
        kind_arr = np.concatenate(kinds)
        limit_arr = np.concatenate(limits)
        lane_arr = np.concatenate(lanes)
    else:
        points = np.zeros((0, p, MAP_CHANNELS))
        kind_arr = np.zeros(0, dtype=np.int64)
        limit_arr = np.zeros(0)
        lane_arr = np.zeros(0, dtype=np.int64)
    centre = points[:, :, :2]
    if len(points):
        anchor = 0.5 * (centre.min(axis=1) + centre.max(axis=1))
        reach = float(np.max(np.linalg.norm(centre - anchor[:, None], axis=-1)))
        tree = cKDTree(anchor)
    else:
        anchor, reach, tree = np.zeros((0, 2)), 0.0, None
    return MapPolylines(
        points=points,
        kind=kind_arr,
        speed_limit=limit_arr,
        lane=lane_arr,
        lane_ids=lane_ids,
        lane_index=lane_index,
        anchor=anchor,
        reach=reach,
        tree=tree,
    )


def _piece_stations(length: float, max_length: float, p: int) -> FloatArray:
    """Arc lengths ``(n, P)`` of ``n = ceil(length / max_length)`` equal pieces' points."""
    n = max(int(np.ceil(length / max_length - 1e-9)), 1)
    starts = np.arange(n) * (length / n)
    return starts[:, None] + np.linspace(0.0, length / n, p)[None, :]


def _line_pieces(points: FloatArray, max_length: float, p: int) -> FloatArray | None:
    """Pieces ``(n, P, 8)`` of a line without width (sides = centre); None if degenerate."""
    line = dedupe_points(points)
    if len(line) < 2:
        return None
    cum = polyline_lengths(line)
    xy, yaw = interpolate_polyline(line, cum, _piece_stations(float(cum[-1]), max_length, p))
    return np.concatenate([xy, np.cos(yaw)[..., None], np.sin(yaw)[..., None], xy, xy], -1)


def _lane_pieces(
    centre: FloatArray, left: FloatArray, right: FloatArray, max_length: float, p: int
) -> FloatArray | None:
    """Pieces ``(n, P, 8)`` of a lane-like element; side points are the centre points' feet
    on the boundaries. None if the centreline is degenerate."""
    line = dedupe_points(centre)
    if len(line) < 2:
        return None
    cum = polyline_lengths(line)
    xy, yaw = interpolate_polyline(line, cum, _piece_stations(float(cum[-1]), max_length, p))
    flat = xy.reshape(-1, 2)
    sides = []
    for bound in (left, right):
        b = dedupe_points(bound)
        if len(b) < 2:  # no usable boundary: the centre itself
            sides.append(xy)
            continue
        s, _ = project_to_polyline(flat, b)
        foot, _ = interpolate_polyline(b, polyline_lengths(b), s)
        sides.append(foot.reshape(xy.shape))
    return np.concatenate([xy, np.cos(yaw)[..., None], np.sin(yaw)[..., None], *sides], -1)
