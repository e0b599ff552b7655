"""``dtccl bench sim | policy | augment | link | ingest | fleet | bombs``: benchmarks that print
figures (``--json``: one document; docs/BENCHMARKS.md)."""

from __future__ import annotations

import argparse
from typing import Any

from dtccl_cli.common import UserError, emit, load_policy


def cmd_bench(args: argparse.Namespace) -> int:
    if args.target == "sim":
        from dtccl.sim_bench import bench_sim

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
        from dtccl.imitation.bench import bench_policy

        doc = bench_policy(args.policy, scenarios=args.scenarios, seed=args.seed)
    elif args.target == "augment":
        from services.augment.bench import bench_augment

        doc = bench_augment(args.clips, seed=args.seed)
    elif args.target == "link":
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
    emit(args, doc, text)
    return 0


def _bench_fleet_doc(args: argparse.Namespace) -> dict:
    """``bench fleet``: bus-km per hour at each ``--buses`` size (docs/BENCHMARKS.md)."""
    from dtccl.fleet.bench import bench_fleet
    from dtccl.world.catalogue.routes import get_route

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
    load_policy(args.policy)
    return bench_fleet(
        buses=sizes,
        km=args.km,
        policy=args.policy,
        seed=args.seed,
        workers=args.workers,
        threads=args.threads or 1,
        routes=routes,
    )


def bench_link_doc(args: argparse.Namespace) -> dict[str, Any]:
    """``dtccl bench link``: see ``edge_agent.bench``."""
    from edge_agent.bench import bench_link

    try:
        return bench_link(
            buses=args.buses,
            per_bus=args.per_bus,
            payload_bytes=round(args.payload_kb * 1000),
            clip_file=args.clip_file,
            max_in_flight=args.max_in_flight,
            workers=args.receiver_workers,
            repeats=args.repeats,
            seed=args.seed,
            spool_dir=args.spool_dir,
            tls=getattr(args, "link_tls", False),
        )
    except ValueError as exc:
        raise UserError(str(exc)) from None


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``bench TARGET``: one parser, the options of every target (named for it in --help)."""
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
    b = p.add_argument_group("link")
    b.add_argument("--per-bus", type=int, default=25, help="link: clips per bus")
    b.add_argument("--payload-kb", type=float, default=650.0, help="link: clip size, kB")
    b.add_argument("--clip-file", default=None, help="link: send this clip file instead")
    b.add_argument("--max-in-flight", type=int, default=16, help="link: unacked per bus")
    b.add_argument("--receiver-workers", type=int, default=2, help="link: hash threads")
    b.add_argument("--repeats", type=int, default=3, help="link: runs; median shown")
    b.add_argument("--spool-dir", default=None, help="link: the buses' spools (default: temp)")
    b.add_argument(
        "--link-tls",
        action="store_true",
        help="link: mutual TLS + the fleet's ACL (a throwaway CA)",
    )
