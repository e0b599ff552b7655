"""``dtccl fleet drive``: fake buses driving their routes, the safety driver, disengagement
mining (docs/FLEET.md). ``fleet ca | enroll | router-config`` are in ``dtccl_cli.identity``."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dtccl.tables import format_table
from dtccl_cli.common import UserError, add_world_arg, emit, load_policy
from dtccl_cli.identity import add_identity_parsers


def cmd_fleet_drive(args: argparse.Namespace) -> int:
    from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet, policy_version
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.world.catalogue.routes import get_route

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
    planner, policy = load_policy(args.policy)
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
        f"{tot['events']} events, {len(report.clips)} clips in {out}\n" + format_table(rows)
    )
    emit(args, doc, text)
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``fleet drive``, and the fleet's identities (``dtccl_cli.identity``)."""
    p = sub.add_parser("fleet", help="fake buses driving their routes (docs/FLEET.md)")
    fsub = p.add_subparsers(dest="fleet_command", required=True)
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
    add_world_arg(d)
    d.set_defaults(func=cmd_fleet_drive)
