"""``make demo`` until the full loop exists: the expert drives a real route in closed loop.

Writes the metric tables (JSON + markdown), a render of the route and pictures of a few runs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dtccl.world.route_types import NOMINAL


def run_demo(out: Path, *, scenarios: int = 6, seed: int = 0, route: str | None = None) -> dict:
    from dtccl.cli import metric_table_text
    from dtccl.evaluation import evaluate_planner
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.render import render_scenario
    from dtccl.world.generator import generate_scenarios, split_specs
    from dtccl.world.networks import load_network
    from dtccl.world.render_map import render_route
    from dtccl.world.routes import get_route, list_routes

    out.mkdir(parents=True, exist_ok=True)
    chosen = (
        get_route(route) if route else next(r for r in list_routes() if r.network != "corridor")
    )
    road_map = load_network(chosen.network)
    render_route(road_map, chosen, out / f"route_{chosen.name}.png")
    doc: dict = {"route": chosen.name, "network": chosen.network, "splits": {}, "files": []}
    doc["files"].append(str(out / f"route_{chosen.name}.png"))
    text = [
        f"Expert closed loop on route {chosen.name} ({chosen.network}); map {road_map.attribution}"
    ]
    for split in (NOMINAL, "hotspot"):
        specs = split_specs(split, scenarios, seed, [chosen.name])
        pool = generate_scenarios(specs, progress=True)
        report = evaluate_planner(ExpertPlanner(), pool, keep_rollouts=True, progress=True)
        summary = report.summary()
        doc["splits"][split] = summary
        text.append(f"\n[{split}] {len(pool)} scenarios (metrics x100)")
        text.append(metric_table_text(summary))
        for i in range(min(3, len(pool))):
            r = report.rollouts[0]
            png = out / f"{split}_{i}_{pool[i].kind}.png"
            render_scenario(
                road_map,
                pool[i],
                png,
                ego_states=r.ego[i],
                frame=pool[i].num_frames - 1,
                title=f"expert · {pool[i].kind} · score {100 * report.scores[i].score:.1f}",
            )
            doc["files"].append(str(png))
    (out / "metrics.json").write_text(json.dumps(doc["splits"], indent=2))
    (out / "metrics.md").write_text("```\n" + "\n".join(text) + "\n```\n")
    doc["files"] += [str(out / "metrics.json"), str(out / "metrics.md")]
    text.append("\nwrote:\n  " + "\n  ".join(doc["files"]))
    doc["text"] = "\n".join(text)
    print(f"demo written to {out}", file=sys.stderr)
    return doc
