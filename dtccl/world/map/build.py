"""Helpers shared by the map builders (SUMO importer, procedural networks).

Geometry in, geometry out: nothing here knows about SUMO. Polylines are ``(N, 2)`` arrays in
metres, in the direction of travel.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.world.map.types import Junction, Lane, RoadEdge

# Road-edge rings are split into pieces of at most this many vertices, so that spatial
# queries (STRtree) and clipping while drawing stay local.
EDGE_PIECE_VERTICES = 64


def dedupe_points(points: Sequence[Sequence[float]] | FloatArray, tol: float = 1e-6) -> FloatArray:
    """``(N, 2)`` copy of ``points`` without consecutive duplicates (within ``tol`` m)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, np.shape(points)[-1])[:, :2]
    if len(pts) == 0:
        return pts.reshape(0, 2)
    step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], step > tol])
    return pts[keep].copy()


def offset_polyline_mitred(points: FloatArray, offset: float, max_miter: float = 3.0) -> FloatArray:
    """Shift a polyline ``(N, 2)`` sideways by ``offset`` m (+ = left of travel).

    Interior vertices move along the angle bisector by ``offset / cos(half turn)`` (a mitre
    join, capped at ``max_miter * offset``), so that the offset line stays parallel to every
    segment; ``dtccl.geometry.offset_polyline`` uses the outgoing segment only, which pinches
    lanes at bends. ``points`` must have no consecutive duplicates.
    """
    seg = np.diff(points, axis=0)
    seg_len = np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12)
    unit = seg / seg_len
    normal_seg = np.stack([-unit[:, 1], unit[:, 0]], axis=1)  # (N-1, 2)
    normals = np.empty_like(points)
    normals[0] = normal_seg[0]
    normals[-1] = normal_seg[-1]
    if len(points) > 2:
        bis = normal_seg[:-1] + normal_seg[1:]
        bis_len = np.linalg.norm(bis, axis=1, keepdims=True)
        # A U-turn vertex (bisector ~ 0) falls back to the incoming segment's normal.
        bis = np.where(bis_len > 1e-9, bis / np.maximum(bis_len, 1e-12), normal_seg[:-1])
        cos_half = np.sum(bis * normal_seg[1:], axis=1, keepdims=True)
        normals[1:-1] = bis / np.maximum(cos_half, 1.0 / max_miter)
    return points + offset * normals


def lane_boundaries(centerline: FloatArray, width: float) -> tuple[FloatArray, FloatArray]:
    """Left and right boundaries ``(N, 2)`` of a lane of ``width`` m around ``centerline``."""
    return (
        offset_polyline_mitred(centerline, width / 2.0),
        offset_polyline_mitred(centerline, -width / 2.0),
    )


def ensure_polyline(points: FloatArray, heading: float | None = None) -> FloatArray:
    """``points`` with at least two distinct vertices.

    A degenerate shape (one point, or all points equal: SUMO writes such zero-length internal
    lanes) becomes a 0.1 m stub along ``heading`` (rad; east when unknown).
    """
    pts = dedupe_points(points)
    if len(pts) >= 2:
        return pts
    h = 0.0 if heading is None else heading
    p0 = pts[0] if len(pts) else np.zeros(2)
    return np.stack([p0, p0 + 0.1 * np.array([np.cos(h), np.sin(h)])])


def drivable_area(
    lanes: Iterable[Lane], junctions: Iterable[Junction], eps: float = 0.05, spike: float = 0.2
):
    """Union (a shapely geometry) of lane and junction polygons, cleaned for outlining.

    Each polygon is grown by ``eps`` m before the union and the result shrunk back (closing
    the hair-line slivers that float noise leaves between abutting lanes); then an opening by
    ``spike`` m (shrink, grow) removes slivers thinner than ``2 * spike`` that SUMO junction
    shapes sometimes poke out of the road.
    """
    import shapely

    rings = [ln.polygon for ln in lanes] + [j.polygon for j in junctions]
    polys = shapely.make_valid(np.array([shapely.polygons(r) for r in rings if len(r) >= 3]))
    polys = shapely.buffer(polys, eps, quad_segs=2, join_style="mitre")
    area = shapely.buffer(shapely.union_all(polys), -eps - spike, quad_segs=2, join_style="mitre")
    return shapely.buffer(area, spike, quad_segs=2, join_style="mitre")


def drivable_boundary_edges(
    lanes: Iterable[Lane],
    junctions: Iterable[Junction],
    *,
    prefix: str = "edge",
    min_hole_width: float = 0.3,
    min_hole_area: float = 1.0,
) -> tuple[RoadEdge, ...]:
    """Road edges (``kind="road_edge"``): the outline of the drivable area.

    The drivable area is the union of the lane, connector and junction polygons; every ring of
    it (outer boundaries and the holes: blocks, islands, medians) becomes road edges, split into
    pieces of at most ``EDGE_PIECE_VERTICES`` vertices. Holes thinner than ``min_hole_width``
    m on average (``2 * area / perimeter``) or smaller than ``min_hole_area`` m² are gaps
    between lanes, not kerbs, and are dropped. Where a network simply ends (its fringe, a dead
    end) the outline closes across the lane ends; those pieces are road edges too.
    """
    import shapely

    area = drivable_area(lanes, junctions)
    rings: list[FloatArray] = []
    for poly in getattr(area, "geoms", [area]):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        rings.append(np.asarray(poly.exterior.coords))
        for hole in poly.interiors:
            hole_poly = shapely.Polygon(hole)
            a, p = hole_poly.area, hole_poly.length
            if a >= min_hole_area and 2.0 * a / max(p, 1e-9) >= min_hole_width:
                rings.append(np.asarray(hole.coords))
    edges: list[RoadEdge] = []
    for ring in rings:
        ring = dedupe_points(shapely.simplify(shapely.linestrings(ring), 0.02).coords)
        n = len(ring)
        for start in range(0, n - 1, EDGE_PIECE_VERTICES - 1):
            piece = ring[start : min(start + EDGE_PIECE_VERTICES, n)]
            if len(piece) >= 2:
                edges.append(RoadEdge(id=f"{prefix}{len(edges)}", points=piece.copy()))
    return tuple(edges)


_MEMO: dict[tuple[int, str], tuple[object, object]] = {}


def map_memo(road_map: object, key: str, build):
    """``build()``, computed once per (live) ``road_map`` object and ``key``.

    For derived indices (segment trees, drawing layers) of the immutable ``RoadMap``, which
    cannot hold them itself; entries die with their map.
    """
    import weakref

    slot = (id(road_map), key)
    hit = _MEMO.get(slot)
    if hit is not None and hit[0]() is road_map:  # type: ignore[operator]
        return hit[1]
    value = build()
    _MEMO[slot] = (weakref.ref(road_map), value)
    for dead in [k for k, (ref, _) in _MEMO.items() if ref() is None]:  # type: ignore[operator]
        del _MEMO[dead]
    return value
