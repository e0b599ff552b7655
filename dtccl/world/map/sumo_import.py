"""Import a SUMO ``.net.xml`` (optionally ``.gz``) road network into a ``RoadMap``.

Pure Python: ``sumolib`` parses the XML; no SUMO binary runs. ``sumolib`` is imported inside
the functions, so importing this module stays cheap.

What becomes what:

- Normal edges' lanes that allow a road vehicle (``ROAD_VCLASSES``) become road lanes;
  sidewalks, bicycle-only, tram and rail lanes are skipped; bus-only lanes are kept.
  ``lane_index`` counts the kept lanes of an edge from the right (0 = rightmost drivable lane),
  ``left_neighbor`` / ``right_neighbor`` are the adjacent kept lanes of the same edge.
- Each connection ``from lane -> via internal lane(s) -> to lane`` becomes one connector lane
  (``is_connector=True``) whose id is the first internal lane's id (``:node_k_i``); internal
  lanes that SUMO splits at an internal junction are joined into that one connector, so a road
  lane's successors are always connectors and a connector's successors road lanes. A gap
  between a lane's end and its internal lane (hand-edited networks) is bridged by extending
  the connector's shape to the lane ends. The connector carries the connection's signal
  (``TrafficLightLink(tls id, linkIndex)``), its direction (``s/l/r/t`` and partial
  ``L/R``) as ``turn``, and its node as ``junction_id``.
- Stop lines sit at the end of each road lane that enters a junction where it may have to
  stop: a signalled link, or a link that must yield (SUMO link state other than major ``M``,
  zipper ``Z`` or blinking ``O``). A lane on the priority road of an unsignalled junction has
  no stop line. The light is the lane's straight connector's (else its first signalled one).
- Traffic-light groups: the program ``"0"`` of each controller (the one netconvert wrote),
  else the last program in the file; phases with duration 0 are dropped.
- Crosswalks: SUMO ``crossing`` edges, polygon = the crossing lane's shape buffered by half its
  width (flat caps); ``lane_ids`` = the lanes and connectors whose centerline it intersects.
- Junctions: ``node.getShape()`` of every node that a kept lane or connector touches.
- Road edges: the outline of the drivable area (union of lane, connector and junction
  polygons), see ``dtccl.world.map.build.drivable_boundary_edges``.
- Bus stops: ``<busStop>`` elements of additional files (``read_bus_stops``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections import defaultdict
from collections.abc import Iterable
from os import PathLike
from pathlib import Path

import numpy as np

from dtccl.errors import UserFacingError
from dtccl.world.map.build import (
    dedupe_points,
    drivable_boundary_edges,
    ensure_polyline,
    lane_boundaries,
)
from dtccl.world.map.types import (
    BusStop,
    Crosswalk,
    Junction,
    Lane,
    RoadMap,
    StopLine,
    TrafficLightGroup,
    TrafficLightLink,
)

# Bump when the mapping above changes: it is part of the map cache key.
IMPORTER_VERSION = 4

# SUMO vehicle classes that drive on the road (everything but pedestrians, bicycles, rail,
# trams, ships, aircraft, ...). A lane is kept when it allows at least one of them.
ROAD_VCLASSES = frozenset(
    {
        "passenger",
        "private",
        "taxi",
        "bus",
        "coach",
        "delivery",
        "truck",
        "trailer",
        "emergency",
        "authority",
        "army",
        "vip",
        "hov",
        "motorcycle",
        "moped",
        "evehicle",
        "custom1",
        "custom2",
    }
)
_TURN = {"s": "straight", "l": "left", "L": "left", "r": "right", "R": "right", "t": "uturn"}
_NO_STOP_STATES = frozenset("MZO")


class NetworkImportError(UserFacingError, ValueError):
    """A road network file is missing or cannot be turned into a ``RoadMap``."""


def _heading(points: np.ndarray, at_end: bool) -> float:
    d = points[-1] - points[-2] if at_end else points[1] - points[0]
    return math.atan2(d[1], d[0])


def _allows_road_vehicle(lane) -> bool:
    return bool(ROAD_VCLASSES.intersection(lane.getPermissions()))


def _make_lane(lane_id: str, shape: np.ndarray, width: float, speed: float, **kw) -> Lane:
    left, right = lane_boundaries(shape, width)
    return Lane(
        id=lane_id,
        centerline=shape,
        left_boundary=left,
        right_boundary=right,
        width=float(width),
        speed_limit=float(speed),
        **kw,
    )


def _pick_program(tls):
    programs = tls.getPrograms()
    if not programs:
        return None
    return programs.get("0", list(programs.values())[-1])


def _junction_of(internal_lane_id: str) -> str:
    edge_id = internal_lane_id[1 : internal_lane_id.rfind("_")]
    return edge_id[: edge_id.rfind("_")]


def import_sumo_network(
    path: str | PathLike[str],
    *,
    name: str,
    attribution: str = "",
    bus_stop_files: Iterable[str | PathLike[str]] = (),
) -> RoadMap:
    """Read the SUMO network at ``path`` into a ``RoadMap`` named ``name``.

    ``bus_stop_files`` are SUMO additional files whose ``<busStop>`` elements become bus stops.
    Raises ``NetworkImportError`` naming the file when it is missing, is not a readable SUMO
    network, or holds no drivable lane.
    """
    path = Path(path)
    if not path.is_file():
        raise NetworkImportError(f"{path}: no such SUMO network file")
    import sumolib

    try:
        net = sumolib.net.readNet(str(path), withInternal=True, withPrograms=True)
    except Exception as exc:  # sumolib raises SAX, KeyError, ValueError, OSError, ...
        raise NetworkImportError(
            f"{path}: not a readable SUMO network ({type(exc).__name__}: {exc})"
        ) from exc
    try:
        road_map = _build(net, name=name, attribution=attribution, source=path)
    except NetworkImportError:
        raise
    except (KeyError, ValueError, IndexError, AttributeError, TypeError) as exc:
        raise NetworkImportError(
            f"{path}: inconsistent SUMO network ({type(exc).__name__}: {exc})"
        ) from exc
    stops: list[BusStop] = []
    for extra in bus_stop_files:
        stops.extend(read_bus_stops(extra, road_map, net=net))
    if stops:
        from dataclasses import replace

        road_map = replace(road_map, bus_stops=tuple(stops))
    return road_map


def _build(net, *, name: str, attribution: str, source: Path) -> RoadMap:
    import shapely

    # --- road lanes -------------------------------------------------------------------
    road: dict[str, dict] = {}  # lane id -> constructor kwargs
    for edge in net.getEdges(withInternal=False):
        kept = [ln for ln in sorted(edge.getLanes(), key=lambda x: x.getIndex())]
        kept = [ln for ln in kept if _allows_road_vehicle(ln)]
        by_index = {ln.getIndex(): ln for ln in kept}
        for k, ln in enumerate(kept):
            shape = dedupe_points(ln.getShape())
            if len(shape) < 2:
                continue
            right = by_index.get(ln.getIndex() - 1)
            left = by_index.get(ln.getIndex() + 1)
            road[ln.getID()] = dict(
                shape=shape,
                width=ln.getWidth(),
                speed=ln.getSpeed(),
                road_id=edge.getID(),
                lane_index=k,
                left_neighbor=left.getID() if left is not None else None,
                right_neighbor=right.getID() if right is not None else None,
                allows_bus=ln.allows("bus"),
                sumo_lane=ln,
            )
    for kw in road.values():  # a neighbour whose shape was degenerate was not kept
        for side in ("left_neighbor", "right_neighbor"):
            if kw[side] is not None and kw[side] not in road:
                kw[side] = None
    if not road:
        raise NetworkImportError(f"{source}: the network holds no lane for road vehicles")

    # --- light programs ------------------------------------------------------------------
    lights: dict[str, TrafficLightGroup] = {}
    for tls in net.getTrafficLights():
        prog = _pick_program(tls)
        if prog is None:
            continue
        phases = [(float(p.duration), p.state) for p in prog.getPhases() if float(p.duration) > 0]
        if not phases:
            continue
        lights[tls.getID()] = TrafficLightGroup(
            id=tls.getID(),
            phase_durations=tuple(d for d, _ in phases),
            phase_states=tuple(s for _, s in phases),
            offset=float(prog.getOffset()),
        )

    # --- connectors (one per connection, internal lanes of the connection joined) ----------
    succ: dict[str, list[str]] = defaultdict(list)
    pred: dict[str, list[str]] = defaultdict(list)
    connectors: dict[str, dict] = {}
    lane_links: dict[str, list[tuple[str, str, str]]] = defaultdict(
        list
    )  # lane -> (conn, dir, state)
    for from_id, kw in road.items():
        for conn in kw["sumo_lane"].getOutgoing():
            to_id = conn.getToLane().getID()
            if to_id not in road:
                continue
            chain = []
            via = conn.getViaLaneID()
            ok = True
            while via:
                vlane = net.getLane(via)
                if not _allows_road_vehicle(vlane):
                    ok = False
                    break
                chain.append(vlane)
                outs = vlane.getOutgoing()
                via = outs[0].getViaLaneID() if outs else ""
                if len(chain) > 8:  # malformed via loop
                    raise NetworkImportError(f"{source}: via chain from {from_id} does not end")
            if not ok:
                continue
            start_h = _heading(kw["shape"], at_end=True)
            if chain:
                cid = chain[0].getID()
                pts = np.concatenate([dedupe_points(v.getShape()) for v in chain if v.getShape()])
                # Hand-edited networks leave gaps between a lane end and its internal lane;
                # bridge them so that the lane graph is continuous geometrically too.
                end_pt, start_pt = kw["shape"][-1], road[to_id]["shape"][0]
                if np.linalg.norm(pts[0] - end_pt) > 0.01:
                    pts = np.vstack([end_pt, pts])
                if np.linalg.norm(pts[-1] - start_pt) > 0.01:
                    pts = np.vstack([pts, start_pt])
                shape = ensure_polyline(pts, start_h)
                width, speed = chain[0].getWidth(), min(v.getSpeed() for v in chain)
                junction = _junction_of(cid)
                allows_bus = all(v.allows("bus") for v in chain)
            else:  # a network built without internal links: a straight connector
                cid = f":{from_id}>{to_id}"
                shape = ensure_polyline(
                    np.stack([kw["shape"][-1], road[to_id]["shape"][0]]), start_h
                )
                width, speed = kw["width"], kw["speed"]
                junction = conn.getFrom().getToNode().getID()
                allows_bus = True
            if cid in connectors:  # several connections sharing a via lane: keep the first
                continue
            tl = None
            if conn.getTLSID() and conn.getTLSID() in lights and conn.getTLLinkIndex() >= 0:
                group = lights[conn.getTLSID()]
                if conn.getTLLinkIndex() < min(len(s) for s in group.phase_states):
                    tl = TrafficLightLink(group_id=conn.getTLSID(), index=conn.getTLLinkIndex())
            connectors[cid] = dict(
                shape=shape,
                width=width,
                speed=speed,
                junction_id=junction,
                traffic_light=tl,
                turn=_TURN.get(conn.getDirection(), "none"),
                allows_bus=allows_bus and kw["allows_bus"] and road[to_id]["allows_bus"],
                road_id=chain[0].getEdge().getID() if chain else cid,
                lane_index=chain[0].getIndex() if chain else 0,
            )
            succ[from_id].append(cid)
            pred[cid].append(from_id)
            succ[cid].append(to_id)
            pred[to_id].append(cid)
            lane_links[from_id].append((cid, conn.getDirection(), conn.getState()))

    lanes: dict[str, Lane] = {}
    for lid, kw in road.items():
        lanes[lid] = _make_lane(
            lid,
            kw["shape"],
            kw["width"],
            kw["speed"],
            successors=tuple(succ[lid]),
            predecessors=tuple(pred[lid]),
            road_id=kw["road_id"],
            lane_index=kw["lane_index"],
            left_neighbor=kw["left_neighbor"],
            right_neighbor=kw["right_neighbor"],
            allows_bus=kw["allows_bus"],
        )
    for cid, kw in connectors.items():
        lanes[cid] = _make_lane(
            cid,
            kw["shape"],
            kw["width"],
            kw["speed"],
            successors=tuple(succ[cid]),
            predecessors=tuple(pred[cid]),
            is_connector=True,
            road_id=kw["road_id"],
            lane_index=kw["lane_index"],
            junction_id=kw["junction_id"],
            traffic_light=kw["traffic_light"],
            allows_bus=kw["allows_bus"],
            turn=kw["turn"],
        )

    # --- stop lines --------------------------------------------------------------------------
    stop_lines: list[StopLine] = []
    for lid, links in lane_links.items():
        signalled = [c for c, _, _ in links if lanes[c].traffic_light is not None]
        must_yield = any(state not in _NO_STOP_STATES for _, _, state in links)
        if not signalled and not must_yield:
            continue
        straight = [c for c, d, _ in links if d == "s" and c in signalled]
        candidates = straight or signalled
        light_conn = candidates[0] if candidates else None
        ln = lanes[lid]
        stop_lines.append(
            StopLine(
                id=f"stop:{lid}",
                lane_id=lid,
                points=np.stack([ln.left_boundary[-1], ln.right_boundary[-1]]),
                light=lanes[light_conn].traffic_light if light_conn else None,
            )
        )

    # --- junctions ---------------------------------------------------------------------------
    touched: set[str] = {kw["junction_id"] for kw in connectors.values()}
    for kw in road.values():
        edge = kw["sumo_lane"].getEdge()
        touched.add(edge.getFromNode().getID())
        touched.add(edge.getToNode().getID())
    junctions: list[Junction] = []
    for node in net.getNodes():
        if node.getID() not in touched:
            continue
        shape = dedupe_points(node.getShape()) if node.getShape() else np.zeros((0, 2))
        if len(shape) < 3:
            continue
        poly = shapely.make_valid(shapely.polygons(shape))
        if poly.area < 0.1:
            continue
        junctions.append(Junction(id=node.getID(), polygon=shape))

    # --- crosswalks --------------------------------------------------------------------------
    lane_ids = list(lanes)
    tree = shapely.STRtree([shapely.linestrings(lanes[i].centerline) for i in lane_ids])
    crosswalks: list[Crosswalk] = []
    for edge in net.getEdges(withInternal=True):
        if edge.getFunction() != "crossing":
            continue
        for ln in edge.getLanes():
            shape = dedupe_points(ln.getShape())
            if len(shape) < 2:
                continue
            poly = shapely.buffer(shapely.linestrings(shape), ln.getWidth() / 2.0, cap_style="flat")
            if poly.is_empty or poly.geom_type != "Polygon":
                continue
            hits = tree.query(poly, predicate="intersects")
            crosswalks.append(
                Crosswalk(
                    id=ln.getID(),
                    polygon=np.asarray(poly.exterior.coords)[:-1],
                    lane_ids=tuple(lane_ids[i] for i in sorted(hits)),
                )
            )

    junction_tuple = tuple(junctions)
    return RoadMap(
        name=name,
        lanes=lanes,
        crosswalks=tuple(crosswalks),
        stop_lines=tuple(stop_lines),
        lights=lights,
        road_edges=drivable_boundary_edges(lanes.values(), junction_tuple),
        junctions=junction_tuple,
        attribution=attribution,
    )


def read_bus_stops(path: str | PathLike[str], road_map: RoadMap, *, net=None) -> list[BusStop]:
    """``<busStop>`` elements of the SUMO additional file ``path`` as ``BusStop`` s.

    SUMO positions are along the lane's nominal length; they are scaled to the centerline's
    geometric length (``net``, the sumolib network, gives the nominal length when known).
    Negative positions count from the lane end, as in SUMO. Raises ``NetworkImportError``
    naming the file when it is unreadable or a stop names a lane the map does not have.
    """
    path = Path(path)
    if not path.is_file():
        raise NetworkImportError(f"{path}: no such bus-stop file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise NetworkImportError(f"{path}: not well-formed XML ({exc})") from exc
    stops = []
    for el in root.iter("busStop"):
        sid, lane_id = el.get("id"), el.get("lane")
        if not sid or not lane_id:
            raise NetworkImportError(f"{path}: a busStop lacks its id or lane attribute")
        if lane_id not in road_map.lanes:
            raise NetworkImportError(
                f"{path}: busStop {sid!r} is on lane {lane_id!r}, not a drivable lane of "
                f"{road_map.name!r}"
            )
        lane = road_map.lanes[lane_id]
        nominal = lane.length
        if net is not None:
            nominal = net.getLane(lane_id).getLength() or lane.length
        scale = lane.length / max(nominal, 1e-9)

        def pos(value: str | None, default: float, _nominal=nominal) -> float:
            p = default if value is None else float(value)
            return p + _nominal if p < 0 else p

        start = pos(el.get("startPos"), 0.0) * scale
        end = pos(el.get("endPos"), nominal) * scale
        start, end = max(0.0, min(start, lane.length)), max(0.0, min(end, lane.length))
        if end <= start:
            raise NetworkImportError(f"{path}: busStop {sid!r} has endPos <= startPos")
        stops.append(
            BusStop(id=sid, name=el.get("name", sid), lane_id=lane_id, start_s=start, end_s=end)
        )
    return stops
