"""``python -m services.demo [--out out/demo] [--json] [--max-minutes M] [--small]``: the whole
loop embedded on this machine, one round (docs/DEMO.md). Progress on stderr; the summary on
stdout (text, or one JSON document with ``--json``) and in ``OUT/summary.json``. Exits 0
when the round completed (promoted or rejected), 1 when it stopped (a child died, or the
optional ``--max-minutes`` passed while a stage waited), 2 on bad options. No time limit
unless one is asked for: a slow machine makes the demo slow, not failed."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from services.demo.config import DemoConfig, small

    parser = argparse.ArgumentParser(prog="python -m services.demo", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--max-minutes",
        "--budget-min",  # the old name
        dest="max_minutes",
        type=float,
        default=None,
        help="stop the round after this many minutes (default: no limit)",
    )
    parser.add_argument("--small", action="store_true", help="the test's size (recorded logs)")
    parser.add_argument("--buses", type=int, default=None)
    parser.add_argument(
        "--bus-km", type=float, default=None, help="km before a bus parks (0: drives on)"
    )
    parser.add_argument("--finetune-steps", type=int, default=None)
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args(argv)

    config = small(args.out) if args.small else DemoConfig(out=args.out)
    overrides = {
        "max_minutes": args.max_minutes,
        "buses": args.buses,
        "bus_km": args.bus_km,
        "finetune_steps": args.finetune_steps,
        "seed": args.seed,
    }
    if args.bus_km == 0:
        overrides["bus_km"] = None
        config = replace(config, bus_km=None)
    try:
        config = replace(config, **{k: v for k, v in overrides.items() if v is not None})
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    from services.demo.loop import render, run

    summary = run(config)
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        print(render(summary))
    return 0 if summary.get("completed") else 1


if __name__ == "__main__":
    sys.exit(main())
