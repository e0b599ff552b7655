"""The ``dtccl`` command line: one entry point, one subcommand per job.

Every subcommand that computes figures takes ``--json`` and then prints exactly one JSON
document on stdout; progress bars and logs go to stderr. User errors (bad files, unknown
names) print one line ``error: ...`` on stderr and exit with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from dtccl.errors import UserFacingError

EXIT_USER_ERROR = 2


class UserError(UserFacingError):
    """A mistake in what the user asked for; reported without a traceback."""


def _emit(args: argparse.Namespace, doc: dict[str, Any], text: str) -> None:
    if getattr(args, "json", False):
        json.dump(doc, sys.stdout, indent=2, sort_keys=False, default=_json_default)
        sys.stdout.write("\n")
    else:
        print(text)


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _fmt_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(
            c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# routes


def cmd_routes(args: argparse.Namespace) -> int:
    from dtccl.world.networks import load_network
    from dtccl.world.routes import list_routes, route_length
    from dtccl.world.user_world import active_world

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
    _emit(args, {"routes": docs}, _fmt_table(rows))
    return 0


def cmd_render_route(args: argparse.Namespace) -> int:
    from dtccl.world.networks import load_network
    from dtccl.world.render_map import render_route
    from dtccl.world.routes import get_route

    route = get_route(args.name)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    render_route(load_network(route.network), route, out)
    print(f"wrote {out}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------
# a user's world: networks and routes added by command (dtccl.world.user_world, docs/WORLD.md)


def _world_dir(args: argparse.Namespace):
    from dtccl.world.user_world import WORLD_ENV, world_root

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

    from dtccl.world.user_world import add_network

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
            from dtccl.world.osm_convert import convert_osm

            converted = convert_osm(src, Path(tmp), name)
            net, stops, lines = converted.net, (*stops, converted.stops), converted.lines
        else:
            net = src
        entry = add_network(root, name, net, stops, lines=lines)
    doc = {"world": str(root), "network": entry.name, "file": entry.file, "sha256": entry.sha256}
    doc["lines_file"] = entry.lines_file
    _emit(args, doc, f"network {entry.name!r} in {root} ({entry.file})")
    return 0


def _line_lanes(args: argparse.Namespace, road_map) -> tuple[list[str], str]:
    """The lanes of the route the options describe (--line / --edges / --stops), and how."""
    from dtccl.world.line_import import lanes_for_edges, lanes_for_stops, read_line
    from dtccl.world.user_world import active_world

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
    from dtccl.world.line_import import make_route, route_segments
    from dtccl.world.networks import load_network
    from dtccl.world.user_world import add_route, check_name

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
    _emit(args, doc, f"route {route.name!r}: {len(lanes)} lanes, {len(route.places)} places")
    return 0


def cmd_routes_check(args: argparse.Namespace) -> int:
    """Per segment of a route (a stored one by name, or the one the options describe):
    can the 12 m bus drive it, and if not, why and where. Exit 1 if one cannot."""
    from dtccl.world.line_import import route_segments
    from dtccl.world.networks import load_network
    from dtccl.world.routes import get_route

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
    _emit(args, doc, "\n".join(lines))
    return 1 if bad else 0


def _add_world_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--world",
        default=None,
        metavar="DIR",
        help="a user world directory (networks and routes added by command; or $DTCCL_WORLD)",
    )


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
    _add_world_arg(w)
    w.add_argument("--json", action="store_true")
    w.set_defaults(func=cmd_world_import)


def _add_routes_parsers(p: argparse.ArgumentParser) -> None:
    """``dtccl routes`` lists; ``routes add`` / ``routes check`` work on a user's world."""
    rsub = p.add_subparsers(dest="routes_command", required=False)
    a = rsub.add_parser("add", help="add a bus route to the world (line, edges or stops)")
    a.add_argument("name")
    _add_line_args(a)
    _add_world_arg(a)
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=cmd_routes_add)
    c = rsub.add_parser("check", help="can the 12 m bus drive each segment? (exit 1 if not)")
    c.add_argument("name", nargs="?", default=None, help="a route (or describe one below)")
    _add_line_args(c)
    _add_world_arg(c)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_routes_check)


# ---------------------------------------------------------------------------------------------
# scenarios and closed loop


def _make_planner(name: str, policy: str | None = None):
    if name == "expert":
        from dtccl.planners.expert import ExpertPlanner

        return ExpertPlanner()
    if name == "learned":
        from dtccl.planners.learned.planner import LearnedPlanner

        return LearnedPlanner.from_checkpoint(policy)
    raise UserError(f"unknown planner {name!r}; available: expert, learned")


def _scenarios(args: argparse.Namespace):
    from dtccl.world.generator import generate_scenarios

    return generate_scenarios(list(_split_plan(args).specs), progress=True)


def _split_plan(args: argparse.Namespace):
    """The split the scenario options name (``--split/--scenarios/--seed/--route``), with the
    hotspot places it left out for want of their cue."""
    from dtccl.world.generator import split_plan
    from dtccl.world.route_types import HOTSPOT_KINDS, NOMINAL
    from dtccl.world.routes import get_route

    splits = (NOMINAL, "hotspot", *HOTSPOT_KINDS)
    if args.split not in splits:
        raise UserError(f"unknown split {args.split!r}; use one of {', '.join(splits)}")
    if args.scenarios < 1:
        raise UserError(f"--scenarios must be >= 1, got {args.scenarios}")
    routes = None
    if args.route:
        routes = [get_route(args.route).name]
    try:
        return split_plan(args.split, args.scenarios, args.seed, routes)
    except ValueError as e:  # e.g. no place of that kind holds its cue
        raise UserError(str(e)) from e


def _skipped_doc(plan) -> list[dict]:
    return [
        {"route": p.route, "place": p.place, "kind": p.kind, "reason": p.reason}
        for p in plan.skipped
    ]


def _report_doc(report, args: argparse.Namespace, extra: dict | None = None) -> dict:
    summary = report.summary()
    doc = {
        "planner": getattr(args, "planner", "expert"),
        "split": args.split,
        "scenarios": len(report.scenarios),
        "reactive": report.reactive,
        "seed": args.seed,
        **summary,
        "per_scenario": [
            {
                "id": sc.id,
                "kind": sc.kind,
                "place": sc.place,
                "route": sc.route,
                "score": s.score,
                "metrics": {name: r.value for name, r in s.results.items()},
                "bus_rules": {n: r.value if r.valid else None for n, r in rules.items()},
            }
            for sc, s, rules in zip(report.scenarios, report.scores, _rules_of(report), strict=True)
        ],
        # Beside nuPlan's composite, never in it (dtccl.metrics.bus_rules).
        "bus_rules": report.rules_summary() if report.rules else None,
    }
    if extra:
        doc.update(extra)
    return doc


def _rules_of(report) -> tuple:
    return report.rules or tuple({} for _ in report.scenarios)


def bus_rules_table_text(summary: dict | None) -> str:
    """The bus rules (×100, over the runs each applies to; n = how many) per scenario kind."""
    from dtccl.metrics.bus_rules import BUS_RULE_NAMES

    if not summary:
        return ""
    groups = summary.get("groups", {})

    def cell(table: dict, name: str) -> str:
        v, n = table["mean"].get(name), table["count"].get(name, 0)
        return "-" if v is None else f"{100 * v:.1f} ({n})"

    rows = [["bus rule (n)", "all", *groups]]
    for name in BUS_RULE_NAMES:
        rows.append([name, cell(summary, name), *(cell(groups[g], name) for g in groups)])
    return _fmt_table(rows)


def metric_table_text(summary: dict) -> str:
    """Per-metric table (×100): overall and per scenario kind (``aggregate``'s output)."""
    from dtccl.metrics.config import METRIC_NAMES, SCORE

    groups = summary.get("groups", {})
    rows = [["metric", "all", *groups]]
    for name in (*METRIC_NAMES, SCORE):
        row = [name, f"{100 * summary['mean'][name]:.2f}"]
        row += [f"{100 * groups[g]['mean'][name]:.2f}" for g in groups]
        rows.append(row)
    counts = ["scenarios", str(summary["num_scenarios"])]
    counts += [str(groups[g]["num_scenarios"]) for g in groups]
    rows.append(counts)
    return _fmt_table(rows)


def _render_violations(report, out_dir: Path) -> dict[str, str]:
    """A picture of the first violation of each bus rule in ``report`` (at its frame where the
    rule names one, else the run's last), ``{rule: png}``."""
    from dtccl.evaluation import rollout_index
    from dtccl.metrics.bus_rules import BUS_RULE_NAMES
    from dtccl.render import render_scenario
    from dtccl.world.networks import load_network

    out_dir.mkdir(parents=True, exist_ok=True)
    written: dict[str, str] = {}
    for name in BUS_RULE_NAMES:
        for i, (sc, rules) in enumerate(zip(report.scenarios, _rules_of(report), strict=True)):
            r = rules.get(name)
            if r is None or not r.valid or r.value >= 1.0:
                continue
            result, b = rollout_index(report, i)
            a = sc.agents.num_agents
            agents = (result.agent_xy[b, :a], result.agent_yaw[b, :a], result.agent_valid[b, :a])
            hits = r.details.get("violations") or [{}]
            frame = sc.history_steps + int(hits[0].get("frame", sc.horizon_steps))
            png = out_dir / f"{name}.png"
            render_scenario(
                load_network(sc.network),
                sc,
                png,
                ego_states=result.ego[b],
                agent_states=agents,
                frame=min(frame, sc.num_frames - 1),
                title=f"{name} violated: {sc.place or sc.kind} on {sc.route}",
                metrics={n: x.value for n, x in rules.items() if x.valid},
            )
            written[name] = str(png)
            break
    return written


def _render(report, out_dir: Path, gifs: int = 3) -> list[str]:
    from dtccl.evaluation import rollout_index
    from dtccl.render import render_gif, render_scenario
    from dtccl.world.networks import load_network

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for i, (sc, score) in enumerate(zip(report.scenarios, report.scores, strict=True)):
        result, b = rollout_index(report, i)
        ego = result.ego[b]
        a = sc.agents.num_agents
        # What the agents did in this run (differs from the log in reactive mode).
        agents = (result.agent_xy[b, :a], result.agent_yaw[b, :a], result.agent_valid[b, :a])
        road_map = load_network(sc.network)
        name = f"{sc.route}_{sc.kind}_{sc.seed}"
        png = out_dir / f"{i:03d}_{name}.png"
        render_scenario(
            road_map,
            sc,
            png,
            ego_states=ego,
            agent_states=agents,
            frame=sc.num_frames - 1,
            title=f"{sc.place or sc.kind} on {sc.route} · score {100 * score.score:.1f}",
            metrics={n: r.value for n, r in score.results.items()},
        )
        written.append(str(png))
        if i < gifs:
            gif = out_dir / f"{i:03d}_{name}.gif"
            render_gif(road_map, sc, ego, gif, agent_states=agents)
            written.append(str(gif))
    return written


def cmd_sim(args: argparse.Namespace) -> int:
    from dtccl.evaluation import evaluate_planner

    planner = _make_planner(args.planner, getattr(args, "policy", None))
    scenarios = _scenarios(args)
    t0 = time.perf_counter()
    report = evaluate_planner(
        planner,
        scenarios,
        reactive=args.reactive,
        keep_rollouts=bool(args.render or args.render_violations),
        progress=True,
    )
    extra: dict[str, Any] = {"seconds": round(time.perf_counter() - t0, 2)}
    if args.render:
        extra["renders"] = _render(report, Path(args.render))
    if args.render_violations:
        extra["violation_renders"] = _render_violations(report, Path(args.render_violations))
    doc = _report_doc(report, args, extra)
    _emit(args, doc, metric_table_text(doc) + "\n\n" + bus_rules_table_text(doc["bus_rules"]))
    return 0


def _policy_info(path: str | None) -> dict:
    from dtccl.planners.learned.checkpoint import checkpoint_sha256
    from dtccl.planners.learned.planner import default_policy_path

    where = Path(path) if path else default_policy_path()
    return {"policy": str(where), "policy_sha256": checkpoint_sha256(where)}


def cmd_evaluate(args: argparse.Namespace) -> int:
    from dtccl.evaluation import evaluate_planner

    args.planner = "learned"
    planner = _make_planner("learned", args.policy)
    scenarios = _scenarios(args)
    t0 = time.perf_counter()
    report = evaluate_planner(
        planner,
        scenarios,
        reactive=args.reactive,
        keep_rollouts=bool(args.render or args.render_violations),
        progress=True,
    )
    extra: dict[str, Any] = {"seconds": round(time.perf_counter() - t0, 2)}
    extra.update(_policy_info(args.policy))
    text_parts = []
    if args.compare_expert:
        expert = evaluate_planner(
            _make_planner("expert"), scenarios, reactive=args.reactive, progress=True
        )
        extra["expert"] = expert.summary()
        extra["expert_bus_rules"] = expert.rules_summary()
        text_parts.append(
            "expert on the same scenarios:\n"
            + metric_table_text(extra["expert"])
            + "\n\n"
            + bus_rules_table_text(extra["expert_bus_rules"])
        )
    if args.render:
        extra["renders"] = _render(report, Path(args.render))
    if args.render_violations:
        extra["violation_renders"] = _render_violations(report, Path(args.render_violations))
    if args.plot:
        from dtccl.planners.learned.plots import plot_score_by_kind

        tables = {"learned": report.summary()}
        if "expert" in extra:
            tables["expert"] = extra["expert"]
        title = f"{args.split} · {len(scenarios)} scenarios" + (" · reactive" * args.reactive)
        extra["plot"] = str(plot_score_by_kind(tables, Path(args.plot), title))
    doc = _report_doc(report, args, extra)
    text = "\n\n".join(
        [
            f"learned policy {extra['policy']}:\n"
            + metric_table_text(doc)
            + "\n\n"
            + bus_rules_table_text(doc["bus_rules"])
        ]
        + text_parts
    )
    _emit(args, doc, text)
    return 0


def _dataset_config(args: argparse.Namespace):
    from dtccl.planners.learned.dataset import DatasetConfig
    from dtccl.world.routes import get_route

    for name in args.route or ():
        get_route(name)  # unknown route -> a clear error before any work
    return DatasetConfig(
        samples=args.samples,
        hotspot_fraction=args.hotspot_fraction,
        seed=args.seed,
        frame_stride=args.frame_stride,
        scenarios_per_shard=args.shard_scenarios,
        routes=tuple(args.route or ()),
    )


def _emit_dataset(args: argparse.Namespace, manifest: dict, t0: float, **extra: Any) -> int:
    from dtccl.planners.learned.dataset import dataset_summary

    doc = {
        "out": args.out,
        **extra,
        **dataset_summary(manifest),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    _emit(args, doc, "\n".join(f"{k}: {v}" for k, v in doc.items()))
    return 0


def cmd_dataset_build(args: argparse.Namespace) -> int:
    from dtccl.planners.learned.dataset import build_dataset

    config = _dataset_config(args)
    t0 = time.perf_counter()
    manifest = build_dataset(args.out, config, workers=args.workers, progress=True)
    return _emit_dataset(args, manifest, t0)


def cmd_dataset_dagger(args: argparse.Namespace) -> int:
    from dtccl.planners.learned.dagger import build_dagger_dataset
    from dtccl.planners.learned.planner import default_policy_path

    config = _dataset_config(args)
    policy = args.policy or str(default_policy_path())
    t0 = time.perf_counter()
    manifest = build_dagger_dataset(args.out, policy, config, workers=args.workers, progress=True)
    return _emit_dataset(args, manifest, t0, policy=policy)


def cmd_dataset_info(args: argparse.Namespace) -> int:
    from dtccl.planners.learned.dataset import _read_manifest, dataset_summary

    doc = {"dir": args.dir, **dataset_summary(_read_manifest(Path(args.dir)))}
    _emit(args, doc, "\n".join(f"{k}: {v}" for k, v in doc.items()))
    return 0


def cmd_pretrain(args: argparse.Namespace) -> int:
    from services.trainer.pretrain import PretrainConfig, pretrain

    config = PretrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        max_train_samples=args.max_train_samples,
        threads=args.threads,
    )
    from dtccl.planners.learned.config import ModelConfig

    model_config = ModelConfig(trajectory_frame=args.trajectory_frame)
    command = "dtccl " + " ".join(sys.argv[1:]) if sys.argv[1:] else "dtccl pretrain"
    doc = pretrain(
        args.data,
        args.out,
        config,
        model_config,
        resume=args.resume,
        progress=True,
        command=command,
    )
    last = doc["epochs"][-1] if doc["epochs"] else {}
    text = "\n".join(
        f"epoch {r['epoch']}: train {r['train']['loss']:.4f}  val {r['val']['loss']:.4f}  "
        f"val ade {r['val'].get('ade', float('nan')):.2f} m  "
        f"{r['samples_per_second']:.0f} samples/s"
        for r in doc["epochs"]
    )
    doc["last"] = last
    _emit(args, doc, text)
    return 0


def cmd_scenarios_generate(args: argparse.Namespace) -> int:
    from dtccl.world.generator import generate_scenarios
    from dtccl.world.serialization import save_scenario, save_trajectory

    plan = _split_plan(args)
    scenarios = generate_scenarios(list(plan.specs), progress=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for i, sc in enumerate(scenarios):
        name = f"{i:03d}_{sc.route}_{sc.kind}_{sc.seed}"
        path = out / f"{name}.scenario.json"
        save_scenario(sc, path)
        files.append(str(path))
        if args.with_expert:
            tpath = out / f"{name}.expert.trajectory.json"
            save_trajectory(sc.id, sc.ego_log[sc.history_steps :], tpath, dt=sc.dt)
            files.append(str(tpath))
    skipped = _skipped_doc(plan)
    text = "\n".join(
        files + [f"skipped {p['place']} ({p['route']}): {p['reason']}" for p in skipped]
    )
    _emit(args, {"files": files, "skipped_places": skipped}, text)
    return 0


def cmd_scenarios_check(args: argparse.Namespace) -> int:
    """Per kind, how many scenes hold their decisive cue (``dtccl.world.cue_check``): the
    scenario files given, or the split the options name, generated here."""
    from dtccl.world.cue_check import check_cue, cue_summary
    from dtccl.world.generator import generate_scenarios, route_world

    skipped: list[dict] = []
    if args.files:
        from dtccl.world.serialization import load_scenario

        scenarios = [load_scenario(f) for f in args.files]
    else:
        plan = _split_plan(args)
        skipped = _skipped_doc(plan)
        scenarios = generate_scenarios(list(plan.specs), progress=True)

    def place_of(sc):
        try:
            route = route_world(sc.route)[1]
        except (KeyError, ValueError):
            return None  # a route this install does not know: judge the scene alone
        return next((p for p in route.places if p.name == sc.place), None)

    summary = cue_summary(check_cue(sc, place_of(sc)) for sc in scenarios)
    missing = sum(len(row["without"]) for row in summary.values())
    doc = {"kinds": summary, "scenes": len(scenarios), "without_cue": missing}
    doc["skipped_places"] = skipped
    lines = [f"{'kind':22s} {'scenes':>6s} {'with cue':>8s}"]
    lines += [f"{k:22s} {r['scenes']:6d} {r['with_cue']:8d}" for k, r in summary.items()]
    lines += [
        f"  without: {w['scenario_id']}: {w['reason']}"
        for r in summary.values()
        for w in r["without"]
    ]
    lines += [f"skipped {p['place']} ({p['route']}): {p['reason']}" for p in skipped]
    _emit(args, doc, "\n".join(lines))
    return 1 if missing else 0


def cmd_metrics(args: argparse.Namespace) -> int:
    from dtccl.metrics.inputs import MetricInput
    from dtccl.metrics.score import evaluate_run
    from dtccl.world.networks import load_network
    from dtccl.world.serialization import load_scenario, load_trajectory

    scenario = load_scenario(args.scenario)
    # With the scenario given, the loader checks id, dt and frame count against it.
    _, _, states = load_trajectory(args.trajectory, scenario=scenario)
    inp = MetricInput.from_scenario(scenario, load_network(scenario.network), states)
    score = evaluate_run(inp)
    doc = {"scenario_id": scenario.id, **score.as_dict()}
    from dtccl.metrics.bus_rules import scenario_bus_rules

    # Beside nuPlan's composite, never in it.
    rules = scenario_bus_rules(scenario, inp)
    doc["bus_rules"] = {
        n: {"value": r.value, "valid": r.valid, "details": r.details} for n, r in rules.items()
    }
    rows = [["metric", "value"]] + [[n, f"{r.value:.4f}"] for n, r in score.results.items()]
    rows.append(["score", f"{score.score:.4f}"])
    rows += [[f"{n} (bus rule)", f"{r.value:.4f}" if r.valid else "n/a"] for n, r in rules.items()]
    _emit(args, doc, _fmt_table(rows))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    if args.target == "sim":
        from dtccl.benchmarks import bench_sim

        if args.rounds < 1:
            raise UserError(f"--rounds must be >= 1, got {args.rounds}")
        if not 1 <= args.single <= args.scenarios:
            raise UserError(
                f"--single must be between 1 and --scenarios ({args.scenarios}), got {args.single}"
            )
        doc = bench_sim(
            scenarios=args.scenarios, single=args.single, seed=args.seed, rounds=args.rounds
        )
    elif args.target == "policy":
        from dtccl.planners.learned.bench import bench_policy

        doc = bench_policy(args.policy, scenarios=args.scenarios, seed=args.seed)
    elif args.target == "augment":
        from services.augment.bench import bench_augment

        doc = bench_augment(args.clips, seed=args.seed)
    elif args.target == "link":
        from dtccl.cli_link import bench_link_doc

        try:
            args.buses = 4 if args.buses is None else int(args.buses)
        except ValueError:
            raise UserError(f"--buses must be a count for link, got {args.buses!r}") from None
        doc = bench_link_doc(args)
    elif args.target == "ingest":
        from services.ingest.bench import bench_ingest_doc

        doc = bench_ingest_doc(args)
    elif args.target == "bombs":
        from services.ingest.bench_bombs import bench_bombs_doc

        doc = bench_bombs_doc(args)
    elif args.target == "fleet":
        doc = _bench_fleet_doc(args)
    else:
        raise UserError(
            f"unknown benchmark {args.target!r}; available: sim, policy, augment, link, ingest, "
            "fleet, bombs"
        )
    text = "\n".join(f"{k}: {v}" for k, v in doc.items() if not isinstance(v, dict | list))
    _emit(args, doc, text)
    return 0


def _bench_fleet_doc(args: argparse.Namespace) -> dict:
    """``bench fleet``: bus-km per hour at each ``--buses`` size (docs/BENCHMARKS.md)."""
    from dtccl.fleet.bench import bench_fleet
    from dtccl.world.routes import get_route

    try:
        sizes = [int(x) for x in (args.buses or "1,16,64,256").split(",") if x.strip()]
    except ValueError:
        raise UserError(
            f"--buses must be a comma-separated list of counts, got {args.buses!r}"
        ) from None
    if not sizes or min(sizes) < 1:
        raise UserError(f"--buses must be >= 1, got {args.buses}")
    if not args.km > 0:
        raise UserError(f"--km must be > 0, got {args.km}")
    if args.workers < 0:
        raise UserError(f"--workers must be >= 0, got {args.workers}")
    routes = tuple(get_route(r).name for r in args.route or ())
    _load_policy(args.policy)
    return bench_fleet(
        buses=sizes,
        km=args.km,
        policy=args.policy,
        seed=args.seed,
        workers=args.workers,
        threads=args.threads or 1,
        routes=routes,
    )


def _load_policy(policy: str | None) -> tuple[Any, Path]:
    """The learned planner at ``--policy`` (default: the base policy) and its path; a policy
    that does not load is a user error, not a traceback."""
    from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path

    path = Path(policy) if policy else default_policy_path()
    try:
        return LearnedPlanner.from_checkpoint(path), path
    except Exception as exc:  # whatever the failure: the input is the user's
        raise UserError(f"--policy {str(path)!r} does not load: {exc}") from None


def cmd_demo(args: argparse.Namespace) -> int:
    from dtccl.demo import run_demo

    doc = run_demo(Path(args.out), scenarios=args.scenarios, seed=args.seed)
    _emit(args, doc, doc["text"])
    return 0


# ---------------------------------------------------------------------------------------------
# clips (docs/CLIPS.md)


def cmd_clips_inspect(args: argparse.Namespace) -> int:
    from dtccl.clips import ClipError, inspect_clip

    try:
        s = inspect_clip(args.file, salvage=args.salvage)
    except ClipError as e:
        raise UserError(str(e)) from None  # names the file and the reason
    m = s.metadata
    rate = f"{1 / s.dt:.0f} Hz" if s.dt > 0 else "?"
    lines = [
        f"clip      {m.clip_id}  ({s.format_version}, {s.file_bytes:,} bytes, {s.chunks} chunks)",
        f"bus       {m.bus_id}  route {m.route}  place {m.place or '-'}  ({m.scenario_kind})",
        f"policy    {m.policy_version or '-'}  software {m.software_version}",
        f"takeover  frame {m.takeover_frame} ({m.takeover_frame * s.dt:.1f} s), "
        f"trigger {m.trigger_reason or '-'}",
        f"frames    {s.frames} of {s.declared_frames} ({s.duration_s:.1f} s at {rate}), "
        f"replay from frame {s.history_steps}",
        "status    " + ", ".join(f"{k} {v}" for k, v in s.status_counts.items()),
        f"triggers  {', '.join(s.triggers) or '-'}",
        f"salvaged  {'yes: ' + (s.problem or '') if s.salvaged else 'no'}",
        "",
        _fmt_table(
            [["topic", "schema", "messages"]]
            + [[c.topic, c.schema, str(c.messages)] for c in s.channels]
        ),
    ]
    _emit(args, s.as_dict(), "\n".join(lines))
    return 0


def cmd_clips_render(args: argparse.Namespace) -> int:
    from dtccl.clips import ClipError, read_clip, render_clip
    from dtccl.clips.reader import SalvagedClip

    try:
        record = read_clip(args.file, salvage=args.salvage)
    except ClipError as e:
        raise UserError(str(e)) from None  # names the file and the reason
    if isinstance(record, SalvagedClip):
        print(
            f"salvaged: {record.num_frames} of {record.declared_frames} frames ({record.problem})",
            file=sys.stderr,
        )
    frame = record.metadata.takeover_frame if args.frame is None else args.frame
    if not 0 <= frame < record.num_frames:
        raise UserError(f"--frame {frame} outside the clip's frames 0..{record.num_frames - 1}")
    out = render_clip(record, args.out, frame=frame)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_clips_replay(args: argparse.Namespace) -> int:
    from dtccl.clips import ClipError, read_clip
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path
    from services.augment.replay_filter import ReplayConfig, replay_verdicts, unusable

    if args.runs < 1:
        raise UserError(f"--runs must be >= 1, got {args.runs}")
    records, verdicts = [], {}
    for path in args.files:
        try:
            records.append(read_clip(path))
        except ClipError as e:  # an unreadable clip is a verdict, not a crash
            verdicts[path] = unusable(Path(path).stem, str(e))
    policy = Path(args.policy) if args.policy else default_policy_path()
    planner = LearnedPlanner.from_checkpoint(policy)
    config = ReplayConfig(runs=args.runs)
    replayed = replay_verdicts(records, planner, ExpertPlanner(), config=config, seed=args.seed)
    readable = [p for p in args.files if p not in verdicts]
    verdicts.update(zip(readable, replayed, strict=True))
    docs = [{"file": p, **verdicts[p].as_dict()} for p in args.files]
    rows = [["clip", "verdict", "failed", "reasons"]]
    for d in docs:
        reasons = ", ".join(f"{k} ({v})" for k, v in d["reasons"].items()) or "-"
        rows.append([d["clip_id"], d["verdict"], f"{d['failures']}/{d['runs']}", reasons])
    text = _fmt_table(rows) + "".join(
        f"\n{d['clip_id']}: {d['detail']}" for d in docs if d["verdict"] == "unusable"
    )
    _emit(args, {"policy": str(policy), "runs": args.runs, "seed": args.seed, "clips": docs}, text)
    return 0


def _add_clips_parser(sub) -> None:
    p = sub.add_parser("clips", help="MCAP clips of disengagements (docs/CLIPS.md)")
    csub = p.add_subparsers(dest="clips_command", required=True)
    c = csub.add_parser("inspect", help="validate a clip and summarise it")
    c.add_argument("file", help="CLIP.mcap")
    c.add_argument("--salvage", action="store_true", help="keep the complete frames if damaged")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_clips_inspect)
    c = csub.add_parser("render", help="draw a clip's scene (default: at the takeover) to a PNG")
    c.add_argument("file", help="CLIP.mcap")
    c.add_argument("out", help="OUT.png")
    c.add_argument("--frame", type=int, default=None, help="clip frame (default: the takeover)")
    c.add_argument("--salvage", action="store_true", help="keep the complete frames if damaged")
    c.set_defaults(func=cmd_clips_render)
    c = csub.add_parser("replay", help="replay clips with the policy: planner failure or casual?")
    c.add_argument("files", nargs="+", help="CLIP.mcap ...")
    c.add_argument("--policy", default=None, help="the deployed policy (default: base policy)")
    c.add_argument("--runs", type=int, default=5, help="perturbed replays per clip")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_clips_replay)


# ---------------------------------------------------------------------------------------------
# fleet (fake buses, the safety driver, disengagement mining; docs/FLEET.md)


def cmd_fleet_drive(args: argparse.Namespace) -> int:
    from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet, policy_version
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.world.routes import get_route

    if args.buses < 1:
        raise UserError(f"--buses must be >= 1, got {args.buses}")
    if not args.km > 0:
        raise UserError(f"--km must be > 0, got {args.km}")
    if args.scene_workers < 0:
        raise UserError(f"--scene-workers must be >= 0, got {args.scene_workers}")
    routes = tuple(get_route(r).name for r in args.route or ())
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    planner, policy = _load_policy(args.policy)
    version = policy_version(policy)
    out = Path(args.out)
    t0 = time.perf_counter()
    from dtccl.fleet.scene_source import InlineScenes, SceneSource, WorkerScenes

    source: SceneSource = WorkerScenes(args.scene_workers) if args.scene_workers else InlineScenes()
    try:
        report = drive_fleet(
            planner,
            ExpertPlanner(),
            version,
            FleetConfig(buses=args.buses, km=args.km, seed=args.seed, routes=routes),
            clip_sink(out),
            progress=True,
            scenes=source,
        )
    finally:
        source.close()
    doc = {
        "policy": str(policy),
        "policy_version": version,
        "seed": args.seed,
        "km_per_bus": args.km,
        "rounds": report.rounds,
        "out": str(out),
        "totals": report.totals(),
        "buses": report.buses,
        "clips": list(report.clips),
        "seconds": round(time.perf_counter() - t0, 2),
    }
    from dtccl.atomic import write_json_atomic

    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "fleet-report.json", doc)
    rows = [["bus", "route", "km", "takeovers", "events", "km / event"]]
    for bus_id, b in report.buses.items():
        c = b["policies"][version]
        per = c["km_per_disengagement"]
        rows.append(
            [
                bus_id,
                b["route"],
                f"{c['km']:.2f}",
                str(c["takeovers"]),
                str(c["events"]),
                "-" if per is None else f"{per:.2f}",
            ]
        )
    tot = doc["totals"]
    text = (
        f"policy {version}: {tot['km']:.2f} km, {tot['takeovers']} takeovers, "
        f"{tot['events']} events, {len(report.clips)} clips in {out}\n" + _fmt_table(rows)
    )
    _emit(args, doc, text)
    return 0


def _add_fleet_parser(sub) -> None:
    p = sub.add_parser("fleet", help="fake buses driving their routes (docs/FLEET.md)")
    fsub = p.add_subparsers(dest="fleet_command", required=True)
    from dtccl.cli_identity import add_identity_parsers  # ca, enroll, router-config

    add_identity_parsers(fsub)
    d = fsub.add_parser("drive", help="drive N fake buses, mine disengagements, write clips")
    d.add_argument("--buses", type=int, default=2)
    d.add_argument("--km", type=float, default=1.0, help="km each bus drives")
    d.add_argument("--policy", default=None, help="checkpoint dir (default: the base policy)")
    d.add_argument("--out", required=True, help="clips go to OUT/<bus>/<clip>.mcap")
    d.add_argument("--route", action="append", help="only these routes (repeatable)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    d.add_argument(
        "--scene-workers", type=int, default=0, help="processes building scenes ahead (0: here)"
    )
    d.add_argument("--json", action="store_true")
    _add_world_arg(d)
    d.set_defaults(func=cmd_fleet_drive)


# ---------------------------------------------------------------------------------------------
# augment (disengagement-triggered augmentation: triplets from a clip; docs/AUGMENT.md)


def cmd_augment(args: argparse.Namespace) -> int:
    from services.augment.pipeline import AugmentConfig, augment_clip_file, config_for_policy

    if args.seed < 0:
        raise UserError(f"--seed must be >= 0, got {args.seed}")
    if args.stride < 1:
        raise UserError(f"--stride must be >= 1, got {args.stride}")
    if args.policy:
        config = config_for_policy(args.policy, stride=args.stride)
    else:
        config = AugmentConfig(stride=args.stride)
    t0 = time.perf_counter()
    result = augment_clip_file(args.clip, config, seed=args.seed)
    seconds = time.perf_counter() - t0
    clip = result.clips[0]
    doc: dict[str, Any] = {
        "clip": str(args.clip),
        **clip.summary(),
        "seed": args.seed,
        "stride": args.stride,
        "seconds": round(seconds, 3),
        "shard": None,
        "variants": None,
        "render": None,
    }
    if args.out and clip.triplets:
        from dtccl.paths import UnsafeNameError, child_path
        from services.augment.triplets import save_variants, write_shard

        out = Path(args.out)
        try:  # the clip id names the outputs: they must stay in --out
            shard, variants = (
                child_path(out, clip.clip_id, ".triplets.safetensors"),
                child_path(out, clip.clip_id),
            )
        except UnsafeNameError as e:
            raise UserError(f"clip id {clip.clip_id!r} cannot name outputs in --out: {e}") from None
        doc["shard"] = str(write_shard(result.batch, shard))
        save_variants(clip.triplets, variants)
        doc["variants"] = str(variants)
    if args.render:
        if not clip.triplets:
            print(f"nothing to render: {clip.verdict}", file=sys.stderr)
        else:
            from services.augment.render import render_triplet

            chosen = clip.triplets[0]
            if args.frame is not None:
                hits = [t for t in clip.triplets if t.frame == args.frame]
                if not hits:
                    frames = ", ".join(str(t.frame) for t in clip.triplets)
                    raise UserError(f"--frame {args.frame} has no triplet; frames: {frames}")
                chosen = hits[0]
            doc["render"] = str(render_triplet(chosen, args.render))
            print(f"wrote {doc['render']}", file=sys.stderr)
    rows = [["frame", "positive", "tries", "negative", "tries", "negative check"]]
    for t in clip.triplets:
        rows.append(
            [
                str(t.frame),
                t.positive.operator,
                str(t.positive.tries),
                t.negative.operator,
                str(t.negative.tries),
                "+".join(t.negative.check.get("failed", [])) or "pass (cue removed)",
            ]
        )
    head = f"clip {clip.clip_id}: {clip.verdict}, {len(clip.triplets)} triplets in {seconds:.2f} s"
    lines = [head]
    if clip.triplets:
        lines.append(_fmt_table(rows))
    lines += [f"skipped frame {s.frame}: {s.reason}" for s in clip.skipped]
    _emit(args, doc, "\n".join(lines))
    return 0 if clip.verdict.usable else 1


def _add_augment_parser(sub) -> None:
    p = sub.add_parser(
        "augment", help="triplets (anchor, positive, negative) from a clip (docs/AUGMENT.md)"
    )
    p.add_argument("clip", help="CLIP.mcap")
    p.add_argument("--render", default=None, help="OUT.png: anchor | positive | negative")
    p.add_argument("--frame", type=int, default=None, help="clip frame to render (default: first)")
    p.add_argument("--out", default=None, help="DIR: the triplet shard and the variant scenes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stride", type=int, default=5, help="use every N-th pre-takeover frame")
    p.add_argument("--policy", default=None, help="checkpoint dir whose features to build")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_augment)


# ---------------------------------------------------------------------------------------------
# finetune (continual fine-tuning on disengagement triplets; docs/LEARNING.md)


def cmd_finetune(args: argparse.Namespace) -> int:
    from services.augment.triplets import ShardError
    from services.trainer.finetune import FinetuneConfig, FinetuneError, finetune

    kw: dict[str, Any] = {"method": args.method, "steps": args.steps, "seed": args.seed}
    for name in ("w1", "w2", "w3", "tau", "replay_ratio", "stab_l2", "batch_size", "lr"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    if args.threads:
        kw["threads"] = args.threads
    config = FinetuneConfig(**kw)
    try:
        result = finetune(
            args.policy, args.triplets, args.replay or [], args.out, config,
            command=" ".join(sys.argv),
        )  # fmt: skip
    except (FinetuneError, ShardError) as exc:
        raise UserError(str(exc)) from exc
    m = result.metrics
    doc = {
        "candidate": str(result.candidate),
        "metrics": str(result.metrics_path),
        **{k: v for k, v in m.items() if k != "steps"},
    }
    final = ", ".join(f"{k} {v:.4g}" for k, v in m["final"].items() if k not in ("lr",))
    text = (
        f"{m['method']}: {config.steps} steps of {m['triplets_per_step']} triplets "
        f"+ {m['replay_per_step']} replay samples in {m['seconds']:.1f} s\n"
        f"final (mean of the last steps): {final}\n"
        f"candidate: {result.candidate}"
    )
    _emit(args, doc, text)
    return 0


def _add_finetune_parser(sub) -> None:
    p = sub.add_parser(
        "finetune", help="fine-tune a policy on disengagement triplets (docs/LEARNING.md)"
    )
    p.add_argument("--policy", required=True, help="checkpoint dir of pi_t")
    p.add_argument("--triplets", action="append", required=True, help="triplet shard, repeatable")
    p.add_argument("--replay", action="append", default=None, help="pretraining DATA_DIR")
    p.add_argument(
        "--method", choices=("direct-il", "augmented-il", "dtccl", "dtccl-plus"), default="dtccl"
    )
    p.add_argument("--steps", type=int, default=200, help="the budget, same for every method")
    p.add_argument("--out", required=True, help="DIR: candidate/ checkpoint + metrics.json")
    p.add_argument("--batch-size", dest="batch_size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--w1", type=float, default=None, help="imitation weight (dtccl)")
    p.add_argument("--w2", type=float, default=None, help="contrastive weight (dtccl)")
    p.add_argument(
        "--w3", type=float, default=None, help="stability weight (default: 1 for dtccl[-plus])"
    )
    p.add_argument("--tau", type=float, default=None, help="InfoNCE temperature")
    p.add_argument("--replay-ratio", dest="replay_ratio", type=float, default=None)
    p.add_argument("--stab-l2", dest="stab_l2", type=float, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_finetune)


# ---------------------------------------------------------------------------------------------
# parser


def _add_scenario_args(p: argparse.ArgumentParser, default_n: int = 16) -> None:
    p.add_argument(
        "--split",
        default="nominal",
        help="nominal, hotspot, or one hotspot kind (e.g. red_light)",
    )
    p.add_argument("--scenarios", type=int, default=default_n, help="how many scenarios")
    p.add_argument("--route", default=None, help="only this route (default: all routes)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario split")
    _add_world_arg(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dtccl", description="Disengagement-triggered continual learning for bus planners"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("routes", help="list the bus routes")
    p.add_argument("--json", action="store_true")
    _add_world_arg(p)
    p.set_defaults(func=cmd_routes)
    _add_routes_parsers(p)
    _add_world_parsers(sub)

    p = sub.add_parser("render-route", help="draw a route to a PNG")
    p.add_argument("name")
    p.add_argument("out")
    _add_world_arg(p)
    p.set_defaults(func=cmd_render_route)

    p = sub.add_parser("sim", help="closed-loop simulation with the nuPlan-style metric table")
    p.add_argument("--planner", default="expert", help="expert or learned")
    p.add_argument("--policy", default=None, help="checkpoint dir (learned; default: shipped)")
    _add_scenario_args(p)
    p.add_argument("--reactive", action="store_true", help="IDM agents instead of log replay")
    p.add_argument("--render", default=None, metavar="DIR", help="PNG per scenario + GIFs")
    p.add_argument(
        "--render-violations", default=None, metavar="DIR", help="a PNG per bus rule violated"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("evaluate", help="closed-loop evaluation of a learned policy")
    p.add_argument("--policy", default=None, help="checkpoint dir (default: the base policy)")
    _add_scenario_args(p)
    p.add_argument("--reactive", action="store_true", help="IDM agents instead of log replay")
    p.add_argument("--compare-expert", action="store_true", help="also run the expert")
    p.add_argument("--plot", default=None, metavar="PNG", help="score per kind as bars")
    p.add_argument("--render", default=None, metavar="DIR", help="PNG per scenario + GIFs")
    p.add_argument(
        "--render-violations", default=None, metavar="DIR", help="a PNG per bus rule violated"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("dataset", help="the imitation dataset")
    dsub = p.add_subparsers(dest="dataset_command", required=True)
    d = dsub.add_parser("build", help="drive the expert over the routes, write sharded samples")
    d.add_argument("--out", required=True)
    d.add_argument("--samples", type=int, default=100_000)
    d.add_argument("--hotspot-fraction", type=float, default=0.04)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--frame-stride", type=int, default=2)
    d.add_argument("--shard-scenarios", type=int, default=64, help="scenarios per shard")
    d.add_argument("--route", action="append", help="only these routes (repeatable)")
    d.add_argument("--workers", type=int, default=1, help="processes building shards")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_dataset_build)
    d = dsub.add_parser("dagger", help="expert labels on the states a policy visits (DAgger)")
    d.add_argument("--out", required=True)
    d.add_argument("--policy", default=None, help="checkpoint dir (default: the base policy)")
    d.add_argument("--samples", type=int, default=30_000)
    d.add_argument("--hotspot-fraction", type=float, default=0.04)
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--frame-stride", type=int, default=3)
    d.add_argument("--shard-scenarios", type=int, default=64, help="scenarios per shard")
    d.add_argument("--route", action="append", help="only these routes (repeatable)")
    d.add_argument("--workers", type=int, default=1, help="processes building shards")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_dataset_dagger)
    d = dsub.add_parser("info", help="summarise a built dataset")
    d.add_argument("dir")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_dataset_info)

    p = sub.add_parser("pretrain", help="imitation pretraining of the learned planner")
    p.add_argument("--data", required=True, action="append", help="dataset dir (repeatable: union)")
    p.add_argument("--out", required=True, help="run dir: last/, best/, metrics.json")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-train-samples", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--trajectory-frame",
        choices=["reference", "ego"],
        default="reference",
        help="decode modes along their reference line (default) or in the ego frame",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_pretrain)

    p = sub.add_parser("scenarios", help="scenario files")
    ssub = p.add_subparsers(dest="scenarios_command", required=True)
    g = ssub.add_parser("generate", help="generate scenarios and write them as JSON")
    _add_scenario_args(g, default_n=4)
    g.add_argument("--out", required=True)
    g.add_argument("--with-expert", action="store_true", help="also write the expert's drive")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_scenarios_generate)
    c = ssub.add_parser(
        "check", help="per kind, how many scenes hold their decisive cue (exit 1 if any not)"
    )
    c.add_argument("files", nargs="*", help="SCENARIO.json files (default: generate the split)")
    _add_scenario_args(c, default_n=64)
    c.set_defaults(split="hotspot")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_scenarios_check)

    p = sub.add_parser("metrics", help="score an ego trajectory for a serialised scenario")
    p.add_argument("scenario", help="SCENARIO.json (docs/FORMATS.md)")
    p.add_argument("trajectory", help="TRAJECTORY.json (docs/FORMATS.md)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_metrics)

    p = sub.add_parser("bench", help="benchmarks that print figures")
    p.add_argument(
        "target", choices=["sim", "policy", "augment", "link", "ingest", "fleet", "bombs"]
    )
    # --buses is shared: link takes one count (default 4), fleet a list (default 1,16,64,256)
    p.add_argument("--buses", default=None, help="link: buses; fleet: sizes, comma-separated")
    p.add_argument("--km", type=float, default=0.1, help="fleet: km each bus drives")
    p.add_argument("--workers", type=int, default=0, help="fleet: scene-building processes")
    p.add_argument("--route", action="append", help="fleet: only these routes (repeatable)")
    p.add_argument("--threads", type=int, default=None, help="fleet: torch CPU threads (1)")
    p.add_argument("--policy", default=None, help="policy: checkpoint dir (default: shipped)")
    p.add_argument("--scenarios", type=int, default=256)
    p.add_argument("--single", type=int, default=8, help="scenarios run one at a time")
    p.add_argument(
        "--rounds", type=int, default=1, help="sim: batched / one-at-a-time pairs; bombs: rounds"
    )
    p.add_argument("--clips", default=None, help="augment: clip folder (made by a drive if empty)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("demo", help="the demo: the expert on real routes, table and pictures")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--scenarios", type=int, default=6, help="scenarios per split")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demo)

    _add_clips_parser(sub)
    _add_fleet_parser(sub)
    _add_augment_parser(sub)
    _add_finetune_parser(sub)
    from dtccl.cli_experiment import add_experiment_parsers

    add_experiment_parsers(sub)
    from dtccl.cli_link import add_link_parsers

    add_link_parsers(sub)
    return parser


@contextlib.contextmanager
def _world_selected(world: str | None) -> Iterator[None]:
    """``--world DIR`` as ``$DTCCL_WORLD`` while the command runs: one switch for every
    lookup of a network or route (``dtccl.world.user_world``) and for worker processes."""
    import os

    from dtccl.world.user_world import WORLD_ENV

    if not world:
        yield
        return
    old = os.environ.get(WORLD_ENV)
    os.environ[WORLD_ENV] = str(Path(world).expanduser().resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(WORLD_ENV, None)
        else:
            os.environ[WORLD_ENV] = old


# What the CLI reports as one ``error:`` line (exit 2) instead of a traceback: every project
# error marked user-facing (``dtccl.errors``: no lookup by name, so an error that moves stays
# caught), and the OS's "no such file" family, whose message names the path.
USER_ERROR_TYPES: tuple[type[BaseException], ...] = (
    UserFacingError,
    FileNotFoundError,
    IsADirectoryError,
    FileExistsError,
    FloatingPointError,  # a NaN / inf loss: the run stops, the last good checkpoint stays
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command line is a process of its own: let its rollouts reuse freed memory
    # (``keep_freed_memory``; a library user opts in with ``Simulator(tune_allocator=True)``).
    from dtccl.sim.simulator import keep_freed_memory

    keep_freed_memory()
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        with _world_selected(getattr(args, "world", None)):
            return func(args)
    except BrokenPipeError:
        # The reader went away (`dtccl ... | head`): not an error. Point stdout at /dev/null
        # so that the interpreter's final flush does not raise again.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except USER_ERROR_TYPES as exc:
        msg = str(exc)
        if isinstance(exc, FileNotFoundError) and exc.filename:
            msg = f"{exc.filename}: no such file"
        print(f"error: {msg}", file=sys.stderr)
        return EXIT_USER_ERROR


def run() -> NoReturn:
    """The ``dtccl`` console entry: ``main``, then the exit. A command that opened a Zenoh
    session (``bench link``, ``bench ingest``, the demo) has closed its links by the time
    ``main`` returns, and leaves through ``exit_after_close`` so that no Zenoh thread meets
    the finalizing interpreter (a SIGABRT at exit, see there); any other command exits
    normally. The link module is looked up, not imported: a command that never imported it
    opened no session."""
    code = main()
    link = sys.modules.get("dtccl.protocol.link")
    if link is not None and link.zenoh_was_used():
        link.exit_after_close(code)
    sys.exit(code)


if __name__ == "__main__":
    run()
