"""The ``dtccl`` parser, built in one place from each command group's ``add_parsers``."""

from __future__ import annotations

import argparse

from dtccl_cli import (
    bench,
    clips,
    closed_loop,
    experiment,
    fleet,
    learning,
    releases,
    scenarios,
    world,
)

# The order of ``dtccl --help``: the world, driving and scoring it, learning, the experiment,
# the fleet's clips and buses, benchmarks, releases.
GROUPS = (world, closed_loop, scenarios, learning, experiment, clips, fleet, bench, releases)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dtccl", description="Disengagement-triggered continual learning for bus planners"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.add_parsers(sub)
    return parser
