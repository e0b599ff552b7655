"""A small, deterministic bus corridor for fast tests (``procedural_corridor``).

Layout (right-hand traffic, x east, y north, ``w`` = lane width, lengths for ``seed=0`` are
within a few metres of these)::

                         N2 (one lane each way, 170 m)
                          |
                J2 -------+------- signalised pedestrian crossing (crosswalk across the road)
                          |
                          |  N1 (280 m): guardrail 0.15 m off the northbound lane's right edge,
                          |  from 50 m to 230 m after J1
     W2 (2+2 lanes)   JM  W1  |
  ======================>--->J1----- E arm (120 m)       J1: signalised 4-way, 12 connectors,
  bus stop on W2E_0         |                            permissive ('g') left turns
                          S arm (120 m)

- ``W2`` (200 m) has two lanes per direction (``W2E_0`` right, ``W2E_1`` left: the lane a
  vehicle cuts in from); at ``JM`` (40 m) the two eastbound lanes merge into ``W1E_0`` (the
  right lane's connector is an S-curve), westbound splits back into two.
- ``J1``: 24 m x 24 m box, flared where the arms meet it by kerb arcs of radius
  ``J1_KERB_RADIUS`` (the bus turning left sweeps its front overhang over a square corner);
  link order per approach
  straight, left, right (west 0-2, east 3-5, south 6-8, north 9-11). Program: E-W green
  25 s (lefts ``g``: yield to oncoming), yellow 3 s, all-red 2 s, N-S green 25 s, yellow 3 s,
  all-red 2 s (60 s cycle).
- ``J2``: 12 m box with a 4 m crosswalk; program green 25 s, yellow 3 s, red 17 s (the
  pedestrians' phase), offset 10 s.
- Speed limit 13.9 m/s (50 km/h) everywhere, connectors included (a limit, not a comfortable
  speed); lane width 3.25-3.5 m; connectors are cubic Bézier curves sampled every ~1 m.

Lane ids do not depend on ``seed``; lengths and lane width do (a few metres, a few cm).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dtccl.geometry import FloatArray, polyline_lengths
from dtccl.world.map.build import drivable_boundary_edges, lane_boundaries, offset_polyline_mitred
from dtccl.world.map.types import (
    BusStop,
    Crosswalk,
    Junction,
    Lane,
    RoadEdge,
    RoadMap,
    StopLine,
    TrafficLightGroup,
    TrafficLightLink,
)

SPEED_LIMIT = 13.9  # m/s, 50 km/h
J1_HALF = 12.0  # m, half the side of the J1 box
# m, kerb radius of J1's corners: turning left with its rear axle on the connector, the 12 m
# bus's front overhang swings 1.6 m past a square corner; with 20 m it stays on the road.
J1_KERB_RADIUS = 20.0
J2_LENGTH = 12.0  # m
MERGE_LENGTH = 40.0  # m
GUARDRAIL_OFFSET = 0.15  # m, guardrail beyond the lane's right edge
GREEN, YELLOW, ALL_RED = 25.0, 3.0, 2.0  # s


def _bezier(p0: FloatArray, h0: float, p3: FloatArray, h1: float, spacing: float = 1.0):
    """Cubic Bézier from ``p0`` (heading ``h0``) to ``p3`` (heading ``h1``), ``(K, 2)``."""
    chord = float(np.linalg.norm(p3 - p0))
    k = 0.39 * chord  # ~ a circular arc for a 90 degree turn, smooth for an S-curve
    d0 = np.array([math.cos(h0), math.sin(h0)])
    d1 = np.array([math.cos(h1), math.sin(h1)])
    p1, p2 = p0 + k * d0, p3 - k * d1
    n = max(math.ceil(chord / spacing), 8)
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def _heading(points: FloatArray, at_end: bool) -> float:
    d = points[-1] - points[-2] if at_end else points[1] - points[0]
    return math.atan2(d[1], d[0])


def _straight(start: tuple[float, float], end: tuple[float, float], spacing: float = 10.0):
    p0, p1 = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    n = max(math.ceil(np.linalg.norm(p1 - p0) / spacing), 1)
    return p0 + np.linspace(0.0, 1.0, n + 1)[:, None] * (p1 - p0)


def procedural_corridor(seed: int = 0) -> RoadMap:
    """The test corridor (see the module docstring); same ``seed``, same map."""
    rng = np.random.default_rng(seed)
    w = float(np.round(rng.uniform(3.25, 3.5), 3))
    l_w2 = float(np.round(200.0 + rng.uniform(-10.0, 10.0), 2))
    l_w1 = float(np.round(50.0 + rng.uniform(-5.0, 5.0), 2))
    l_n1 = float(np.round(280.0 + rng.uniform(-10.0, 10.0), 2))
    l_n2 = float(np.round(170.0 + rng.uniform(-5.0, 5.0), 2))
    arm = 120.0

    a = l_w2  # end of W2
    b = a + MERGE_LENGTH  # start of W1
    c = b + l_w1  # west side of J1
    xc = c + J1_HALF  # J1 centre x
    d = J1_HALF + l_n1  # south side of J2
    e = d + J2_LENGTH  # north side of J2
    f = e + l_n2  # end of N2
    h = 0.5 * w  # one-lane offset from the road's centre line

    centers: dict[str, FloatArray] = {
        # west, two lanes per direction
        "W2E_0": _straight((0.0, -3 * h), (a, -3 * h)),
        "W2E_1": _straight((0.0, -h), (a, -h)),
        "W2W_0": _straight((a, 3 * h), (0.0, 3 * h)),
        "W2W_1": _straight((a, h), (0.0, h)),
        # west, one lane per direction
        "W1E_0": _straight((b, -h), (c, -h)),
        "W1W_0": _straight((c, h), (b, h)),
        # east arm
        "EE_0": _straight((xc + J1_HALF, -h), (xc + J1_HALF + arm, -h)),
        "EW_0": _straight((xc + J1_HALF + arm, h), (xc + J1_HALF, h)),
        # south arm
        "SN_0": _straight((xc + h, -J1_HALF - arm), (xc + h, -J1_HALF)),
        "SS_0": _straight((xc - h, -J1_HALF), (xc - h, -J1_HALF - arm)),
        # north: N1, J2, N2
        "N1N_0": _straight((xc + h, J1_HALF), (xc + h, d)),
        "N1S_0": _straight((xc - h, d), (xc - h, J1_HALF)),
        "N2N_0": _straight((xc + h, e), (xc + h, f)),
        "N2S_0": _straight((xc - h, f), (xc - h, e)),
    }
    roads: dict[str, dict[str, Any]] = {lid: {"road_id": lid.rsplit("_", 1)[0]} for lid in centers}
    roads["W2E_0"].update(lane_index=0, left_neighbor="W2E_1")
    roads["W2E_1"].update(lane_index=1, right_neighbor="W2E_0")
    roads["W2W_0"].update(lane_index=0, left_neighbor="W2W_1")
    roads["W2W_1"].update(lane_index=1, right_neighbor="W2W_0")

    # connectors: (id, from, to, turn, junction, light link)
    conn_specs: list[tuple[str, str, str, str, str, int | None]] = [
        (":JM_0_0", "W2E_0", "W1E_0", "straight", "JM", None),
        (":JM_1_0", "W2E_1", "W1E_0", "straight", "JM", None),
        (":JM_2_0", "W1W_0", "W2W_1", "straight", "JM", None),
        (":JM_3_0", "W1W_0", "W2W_0", "straight", "JM", None),
    ]
    approaches = [  # J1: incoming lane, (straight, left, right) targets
        ("W1E_0", ("EE_0", "N1N_0", "SS_0")),
        ("EW_0", ("W1W_0", "SS_0", "N1N_0")),
        ("SN_0", ("N1N_0", "W1W_0", "EE_0")),
        ("N1S_0", ("SS_0", "EE_0", "W1W_0")),
    ]
    for k, (src, targets) in enumerate(approaches):
        for j, (dst, turn) in enumerate(zip(targets, ("straight", "left", "right"), strict=True)):
            index = 3 * k + j
            conn_specs.append((f":J1_{index}_0", src, dst, turn, "J1", index))
    conn_specs += [
        (":J2_0_0", "N1N_0", "N2N_0", "straight", "J2", 0),
        (":J2_1_0", "N2S_0", "N1S_0", "straight", "J2", 1),
    ]
    for cid, src, dst, _, _, _ in conn_specs:
        p0, p3 = centers[src][-1], centers[dst][0]
        centers[cid] = _bezier(p0, _heading(centers[src], True), p3, _heading(centers[dst], False))

    ew = "GgG" * 2 + "rrr" * 2
    ns = "rrr" * 2 + "GgG" * 2
    lights = {
        "J1": TrafficLightGroup(
            id="J1",
            phase_durations=(GREEN, YELLOW, ALL_RED, GREEN, YELLOW, ALL_RED),
            phase_states=(ew, "y" * 6 + "r" * 6, "r" * 12, ns, "r" * 6 + "y" * 6, "r" * 12),
            offset=0.0,
        ),
        "J2": TrafficLightGroup(
            id="J2",
            phase_durations=(GREEN, YELLOW, 17.0),
            phase_states=("GG", "yy", "rr"),
            offset=10.0,
        ),
    }

    succ: dict[str, list[str]] = {lid: [] for lid in centers}
    pred: dict[str, list[str]] = {lid: [] for lid in centers}
    for cid, src, dst, _, _, _ in conn_specs:
        succ[src].append(cid)
        pred[cid].append(src)
        succ[cid].append(dst)
        pred[dst].append(cid)

    lanes: dict[str, Lane] = {}
    for lid, kw in roads.items():
        left, right = lane_boundaries(centers[lid], w)
        lanes[lid] = Lane(
            id=lid,
            centerline=centers[lid],
            left_boundary=left,
            right_boundary=right,
            width=w,
            speed_limit=SPEED_LIMIT,
            successors=tuple(succ[lid]),
            predecessors=tuple(pred[lid]),
            **kw,
        )
    for cid, _, _, turn, junction, link in conn_specs:
        left, right = lane_boundaries(centers[cid], w)
        lanes[cid] = Lane(
            id=cid,
            centerline=centers[cid],
            left_boundary=left,
            right_boundary=right,
            width=w,
            speed_limit=SPEED_LIMIT,
            successors=tuple(succ[cid]),
            predecessors=tuple(pred[cid]),
            is_connector=True,
            road_id=cid.rsplit("_", 1)[0],
            junction_id=junction,
            traffic_light=None if link is None else TrafficLightLink(junction, link),
            turn=turn,  # type: ignore[arg-type]
        )

    stop_lines = []
    for cid, src, _, turn, _, link in conn_specs:
        if link is None or turn != "straight":
            continue
        ln = lanes[src]
        stop_lines.append(
            StopLine(
                id=f"stop:{src}",
                lane_id=src,
                points=np.stack([ln.left_boundary[-1], ln.right_boundary[-1]]),
                light=lanes[cid].traffic_light,
            )
        )

    import shapely

    merge_hull = shapely.union_all(
        [shapely.polygons(lanes[cid].polygon) for cid, *_ in conn_specs[:4]]
    ).convex_hull
    junctions = (
        Junction("JM", np.asarray(merge_hull.exterior.coords)[:-1]),
        Junction("J1", _kerbed_box(xc, J1_HALF, w, J1_KERB_RADIUS)),
        Junction("J2", _rect(xc - w, d, xc + w, e)),
    )
    cw_poly = _rect(xc - w, d + 4.0, xc + w, d + 8.0)
    crosswalks = (Crosswalk("J2_c0", cw_poly, lane_ids=(":J2_0_0", ":J2_1_0")),)

    # The guardrail: 180 m along the northbound N1 lane, GUARDRAIL_OFFSET beyond its edge.
    n1 = lanes["N1N_0"].centerline
    s_n1 = polyline_lengths(n1)
    g_s = np.linspace(50.0, 230.0, 19)
    g_center = np.stack([np.interp(g_s, s_n1, n1[:, 0]), np.interp(g_s, s_n1, n1[:, 1])], 1)
    guardrail = RoadEdge(
        id="guardrail:N1N_0",
        points=offset_polyline_mitred(g_center, -(w / 2.0 + GUARDRAIL_OFFSET)),
        kind="guardrail",
    )
    bus_stops = (
        BusStop("corridor-west", "Corridor West", "W2E_0", 60.0, 80.0),
        BusStop("corridor-north", "Corridor North", "N2N_0", 100.0, 120.0),
    )
    road_edges = drivable_boundary_edges(lanes.values(), junctions, prefix="edge")
    return RoadMap(
        name="corridor",
        lanes=lanes,
        crosswalks=crosswalks,
        stop_lines=tuple(stop_lines),
        lights=lights,
        road_edges=(*road_edges, guardrail),
        junctions=junctions,
        bus_stops=bus_stops,
        attribution="",
    )


def _kerbed_box(xc: float, half: float, w: float, kerb: float) -> FloatArray:
    """Ring ``(K, 2)``: the junction box ``xc +- half``, ``+-half`` of a 4-way crossing of
    two-lane roads (lane width ``w``, centred on ``x = xc`` and ``y = 0``), flared between each
    two arms by a kerb arc of radius ``kerb`` tangent to both arms' edges."""
    import shapely

    reach = w + kerb  # the kerb arc meets the arms' edges this far from the centre lines
    square = shapely.box(xc - reach, -reach, xc + reach, reach)
    corners = [
        shapely.Point(xc + sx * reach, sy * reach).buffer(kerb, quad_segs=8)
        for sx in (-1.0, 1.0)
        for sy in (-1.0, 1.0)
    ]
    rounded = shapely.difference(square, shapely.union_all(corners))
    box = shapely.polygons(_rect(xc - half, -half, xc + half, half))
    ring = shapely.union(box, rounded).exterior
    return np.asarray(shapely.simplify(ring, 0.01).coords)[:-1]


def _rect(x0: float, y0: float, x1: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)
