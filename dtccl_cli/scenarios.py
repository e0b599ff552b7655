"""The scenario split a command's options name (``--split/--scenarios/--seed/--route``) and
``dtccl scenarios generate | check``."""

from __future__ import annotations

import argparse
from pathlib import Path

from dtccl_cli.common import UserError, add_world_arg, emit


def add_scenario_args(p: argparse.ArgumentParser, default_n: int = 16) -> None:
    p.add_argument(
        "--split",
        default="nominal",
        help="nominal, hotspot, or one hotspot kind (e.g. red_light)",
    )
    p.add_argument("--scenarios", type=int, default=default_n, help="how many scenarios")
    p.add_argument("--route", default=None, help="only this route (default: all routes)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario split")
    add_world_arg(p)


def scenarios_of(args: argparse.Namespace):
    from dtccl.generation.generator import generate_scenarios

    return generate_scenarios(list(split_plan_of(args).specs), progress=True)


def split_plan_of(args: argparse.Namespace):
    """The split the scenario options name (``--split/--scenarios/--seed/--route``), with the
    hotspot places it left out for want of their cue."""
    from dtccl.generation.generator import split_plan
    from dtccl.world.catalogue.routes import get_route
    from dtccl.world.routes.types import HOTSPOT_KINDS, NOMINAL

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


def skipped_doc(plan) -> list[dict]:
    return [
        {"route": p.route, "place": p.place, "kind": p.kind, "reason": p.reason}
        for p in plan.skipped
    ]


def cmd_scenarios_generate(args: argparse.Namespace) -> int:
    from dtccl.generation.generator import generate_scenarios
    from dtccl.world.scenes.serialization import save_scenario, save_trajectory

    plan = split_plan_of(args)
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
    skipped = skipped_doc(plan)
    text = "\n".join(
        files + [f"skipped {p['place']} ({p['route']}): {p['reason']}" for p in skipped]
    )
    emit(args, {"files": files, "skipped_places": skipped}, text)
    return 0


def cmd_scenarios_check(args: argparse.Namespace) -> int:
    """Per kind, how many scenes hold their decisive cue (``dtccl.generation.cue_check``): the
    scenario files given, or the split the options name, generated here."""
    from dtccl.generation.cue_check import check_cue, cue_summary
    from dtccl.generation.generator import generate_scenarios, route_world

    skipped: list[dict] = []
    if args.files:
        from dtccl.world.scenes.serialization import load_scenario

        scenarios = [load_scenario(f) for f in args.files]
    else:
        plan = split_plan_of(args)
        skipped = skipped_doc(plan)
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
    emit(args, doc, "\n".join(lines))
    return 1 if missing else 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``scenarios generate`` and ``scenarios check``."""
    p = sub.add_parser("scenarios", help="scenario files")
    ssub = p.add_subparsers(dest="scenarios_command", required=True)
    g = ssub.add_parser("generate", help="generate scenarios and write them as JSON")
    add_scenario_args(g, default_n=4)
    g.add_argument("--out", required=True)
    g.add_argument("--with-expert", action="store_true", help="also write the expert's drive")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_scenarios_generate)
    c = ssub.add_parser(
        "check", help="per kind, how many scenes hold their decisive cue (exit 1 if any not)"
    )
    c.add_argument("files", nargs="*", help="SCENARIO.json files (default: generate the split)")
    add_scenario_args(c, default_n=64)
    c.set_defaults(split="hotspot")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_scenarios_check)
