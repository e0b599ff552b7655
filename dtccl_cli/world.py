"""``dtccl routes``, ``dtccl world import``, ``dtccl render-route``: the bus routes, and a
user's world of imported networks and added routes (dtccl.world.catalogue.add, docs/WORLD.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from dtccl.tables import format_table
from dtccl_cli.common import UserError, add_world_arg, emit


def cmd_routes(args: argparse.Namespace) -> int:
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.catalogue.routes import list_routes
    from dtccl.world.catalogue.user_world import active_world
    from dtccl.world.routes.geometry import route_length

    world = active_world()
    mine = list(world.routes.values()) if world is not None else []
    docs: list[dict[str, Any]] = []
    for route in [*list_routes(), *mine]:
        road_map = load_network(route.network)
        docs.append(
            {
                "name": route.name,
                "world": str(world.root) if route in mine and world is not None else None,
                "network": route.network,
                "length_m": round(route_length(road_map, route), 1),
                "lanes": len(route.lane_ids),
                "stops": list(route.stop_ids),
                "places": [
                    {"kind": p.kind, "name": p.name, "s": round(p.s, 1)} for p in route.places
                ],
                "description": route.description,
                "attribution": road_map.attribution,
            }
        )
    rows = [["route", "network", "length (m)", "stops", "places"]]
    for d in docs:
        kinds = ", ".join(sorted({p["kind"] for p in d["places"]}))
        rows.append([d["name"], d["network"], f"{d['length_m']:.0f}", str(len(d["stops"])), kinds])
    emit(args, {"routes": docs}, format_table(rows))
    return 0


def cmd_render_route(args: argparse.Namespace) -> int:
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.catalogue.routes import get_route
    from dtccl.world.render import render_route

    route = get_route(args.name)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    render_route(load_network(route.network), route, out)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _world_dir(args: argparse.Namespace):
    from dtccl.world.catalogue.user_world import WORLD_ENV, world_root

    root = world_root(getattr(args, "world", None))
    if root is None:
        raise UserError(f"no world directory: pass --world DIR or set {WORLD_ENV}")
    if root.exists() and not root.is_dir():
        raise UserError(f"{root}: the world directory is not a directory")
    return root


def cmd_world_import(args: argparse.Namespace) -> int:
    """Import a SUMO network (or an OSM extract, converted by the eclipse-sumo wheel's
    netconvert) into the world directory; nothing is written unless it imports."""
    import tempfile
    from pathlib import Path

    from dtccl.world.catalogue.add import add_network

    root = _world_dir(args)
    src = Path(args.file)
    if not src.is_file():
        raise UserError(f"{src}: no such file")
    name = args.name or src.name.split(".")[0].lower()
    stops = tuple(Path(f) for f in args.stops or ())
    for f in stops:
        if not f.is_file():
            raise UserError(f"{f}: no such file")
    lines = None
    with tempfile.TemporaryDirectory() as tmp:
        if src.name.endswith((".osm", ".osm.xml", ".osm.gz", ".osm.xml.gz")):
            from dtccl.world.map.osm_convert import convert_osm

            converted = convert_osm(src, Path(tmp), name)
            net, stops, lines = converted.net, (*stops, converted.stops), converted.lines
        else:
            net = src
        entry = add_network(root, name, net, stops, lines=lines)
    doc = {"world": str(root), "network": entry.name, "file": entry.file, "sha256": entry.sha256}
    doc["lines_file"] = entry.lines_file
    emit(args, doc, f"network {entry.name!r} in {root} ({entry.file})")
    return 0


def _line_lanes(args: argparse.Namespace, road_map) -> tuple[list[str], str]:
    """The lanes of the route the options describe (--line / --edges / --stops), and how."""
    from dtccl.world.catalogue.user_world import active_world
    from dtccl.world.routes.line_import import lanes_for_edges, lanes_for_stops, read_line

    given = [x for x in ("line", "edges", "stops") if getattr(args, x)]
    if len(given) != 1:
        raise UserError("give exactly one of --line ID, --edges E1 E2 ..., --stops S1 S2 ...")
    if args.edges:
        return lanes_for_edges(road_map, args.edges), f"edges {' '.join(args.edges)}"
    if args.stops:
        return lanes_for_stops(road_map, args.stops), f"stops {' '.join(args.stops)}"
    source = args.source
    if source is None:
        world = active_world()
        net = world.networks.get(args.network) if world is not None else None
        if net is None or not net.lines_file:
            raise UserError(f"--line needs --from FILE (.rou.xml or ptlines) for {args.network!r}")
        source = str(world.root / net.lines_file) if world is not None else None
    spec = read_line(source, args.line)
    if spec.edges:
        return lanes_for_edges(road_map, spec.edges), f"line {args.line} of {source}"
    return lanes_for_stops(road_map, spec.stops), f"line {args.line} of {source} (stops)"


def _segments_doc(segments) -> list[dict]:
    return [
        {
            "lane": g.lane_id,
            "connector": g.is_connector,
            "s0": round(g.s0, 1),
            "s1": round(g.s1, 1),
            "ok": g.ok,
            "reasons": list(g.reasons),
        }
        for g in segments
    ]


def cmd_routes_add(args: argparse.Namespace) -> int:
    """Add a bus route to the world: from a line, edges or stops; refused (nothing written)
    unless the 12 m bus can drive every segment."""
    from dtccl.world.catalogue.add import add_route
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.catalogue.user_world import check_name
    from dtccl.world.routes.line_import import make_route, route_segments

    root = _world_dir(args)
    check_name("route", args.name)
    road_map = load_network(args.network)
    lanes, how = _line_lanes(args, road_map)
    bad = [g for g in route_segments(road_map, lanes) if not g.ok]
    if bad:
        g = bad[0]
        more = (
            f" (and {len(bad) - 1} more segments; see `dtccl routes check`)" if len(bad) > 1 else ""
        )
        raise UserError(f"route {args.name!r}: lane {g.lane_id!r}: {'; '.join(g.reasons)}{more}")
    route = make_route(road_map, args.name, args.network, lanes, description=how)
    add_route(root, route)
    doc = {
        "world": str(root),
        "route": route.name,
        "network": route.network,
        "lanes": len(route.lane_ids),
        "stops": list(route.stop_ids),
        "places": [{"kind": p.kind, "name": p.name, "s": round(p.s, 1)} for p in route.places],
    }
    emit(args, doc, f"route {route.name!r}: {len(lanes)} lanes, {len(route.places)} places")
    return 0


def cmd_routes_check(args: argparse.Namespace) -> int:
    """Per segment of a route (a stored one by name, or the one the options describe):
    can the 12 m bus drive it, and if not, why and where. Exit 1 if one cannot."""
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.catalogue.routes import get_route
    from dtccl.world.routes.line_import import route_segments

    if args.name:
        route = get_route(args.name)
        road_map = load_network(route.network)
        lanes, how = list(route.lane_ids), f"route {route.name}"
    else:
        if not args.network:
            raise UserError("give a route NAME, or --network NET with --line / --edges / --stops")
        road_map = load_network(args.network)
        lanes, how = _line_lanes(args, road_map)
    segments = route_segments(road_map, lanes)
    bad = [g for g in segments if not g.ok]
    doc = {"route": how, "segments": _segments_doc(segments), "feasible": not bad}
    lines = [f"{how}: {len(segments)} segments, {len(bad)} the bus cannot drive"]
    lines += [f"  {g.lane_id} (s={g.s0:.0f}-{g.s1:.0f} m): {'; '.join(g.reasons)}" for g in bad]
    emit(args, doc, "\n".join(lines))
    return 1 if bad else 0


def _add_line_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--network", default=None, help="the network the route runs on")
    p.add_argument("--line", default=None, help="a bus line id of --from (or the imported lines)")
    p.add_argument("--from", dest="source", default=None, help=".rou.xml or ptlines file")
    p.add_argument("--edges", nargs="+", default=None, help="SUMO edge ids, in driving order")
    p.add_argument("--stops", nargs="+", default=None, help="bus stop ids, in driving order")


def _add_world_parsers(sub) -> None:
    p = sub.add_parser("world", help="a user world: import networks (docs/WORLD.md)")
    wsub = p.add_subparsers(dest="world_command", required=True)
    w = wsub.add_parser("import", help="import a SUMO .net.xml[.gz] or an OSM extract (.osm)")
    w.add_argument("file")
    w.add_argument("--name", default=None, help="network name (default: from the file name)")
    w.add_argument("--stops", nargs="+", default=None, help="SUMO files with <busStop>s")
    add_world_arg(w)
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_world_import)


def _add_routes_parsers(p: argparse.ArgumentParser) -> None:
    """``dtccl routes`` lists; ``routes add`` / ``routes check`` work on a user's world."""
    rsub = p.add_subparsers(dest="routes_command", required=False)
    a = rsub.add_parser("add", help="add a bus route to the world (line, edges or stops)")
    a.add_argument("name")
    _add_line_args(a)
    add_world_arg(a)
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=cmd_routes_add)
    c = rsub.add_parser("check", help="can the 12 m bus drive each segment? (exit 1 if not)")
    c.add_argument("name", nargs="?", default=None, help="a route (or describe one below)")
    _add_line_args(c)
    add_world_arg(c)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_routes_check)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``routes`` (and ``routes add`` / ``routes check``), ``world import``, ``render-route``."""
    p = sub.add_parser("routes", help="list the bus routes")
    p.add_argument("--json", action="store_true")
    add_world_arg(p)
    p.set_defaults(func=cmd_routes)
    _add_routes_parsers(p)
    _add_world_parsers(sub)

    p = sub.add_parser("render-route", help="draw a route to a PNG")
    p.add_argument("name")
    p.add_argument("out")
    add_world_arg(p)
    p.set_defaults(func=cmd_render_route)
