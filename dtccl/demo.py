"""``make demo`` until the full loop exists: the expert and the shipped base policy drive a
real route in closed loop on the same scenarios, then two fake buses drive it with the base
policy under the safety driver and write their disengagements as MCAP clips.

Writes the metric tables (JSON + markdown), a render of the route, pictures of a few runs, a
bar chart of the two planners' scores per scenario kind, the fleet report, the clips and a
picture of the first clip's takeover.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dtccl.world.routes.types import NOMINAL


def run_demo(out: Path, *, scenarios: int = 6, seed: int = 0, route: str | None = None) -> dict:
    from dtccl.evaluation import evaluate_planner
    from dtccl.generation.generator import generate_scenarios, split_specs
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner, default_policy_path
    from dtccl.planners.learned.plots import plot_score_by_kind
    from dtccl.render import render_scenario
    from dtccl.sim.planner_interface import Planner
    from dtccl.tables import metric_table_text
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.catalogue.routes import get_route, list_routes
    from dtccl.world.render import render_route

    out.mkdir(parents=True, exist_ok=True)
    chosen = (
        get_route(route) if route else next(r for r in list_routes() if r.network != "corridor")
    )
    road_map = load_network(chosen.network)
    render_route(road_map, chosen, out / f"route_{chosen.name}.png")
    doc: dict = {"route": chosen.name, "network": chosen.network, "splits": {}, "files": []}
    doc["files"].append(str(out / f"route_{chosen.name}.png"))
    text = [f"Closed loop on route {chosen.name} ({chosen.network}); map {road_map.attribution}"]
    planners: dict[str, Planner] = {"expert": ExpertPlanner()}
    policy = default_policy_path()
    if (policy / "config.json").exists():
        planners["learned"] = LearnedPlanner.from_checkpoint(policy)
    else:
        text.append(f"(no base policy at {policy}: the learned planner is skipped)")
    for split in (NOMINAL, "hotspot"):
        specs = split_specs(split, scenarios, seed, [chosen.name])
        pool = generate_scenarios(specs, progress=True)
        doc["splits"][split] = {}
        for name, planner in planners.items():
            report = evaluate_planner(planner, pool, keep_rollouts=True, progress=True)
            summary = report.summary()
            doc["splits"][split][name] = summary
            text.append(f"\n[{split} · {name}] {len(pool)} scenarios (metrics x100)")
            text.append(metric_table_text(summary))
            for i in range(min(3, len(pool))):
                r = report.rollouts[0]
                png = out / f"{split}_{name}_{i}_{pool[i].kind}.png"
                render_scenario(
                    road_map,
                    pool[i],
                    png,
                    ego_states=r.ego[i],
                    frame=pool[i].num_frames - 1,
                    title=f"{name} · {pool[i].kind} · score {100 * report.scores[i].score:.1f}",
                )
                doc["files"].append(str(png))
        bars = out / f"scores_{split}.png"
        plot_score_by_kind(doc["splits"][split], bars, f"{split} on {chosen.name}")
        doc["files"].append(str(bars))
    if "learned" in planners:
        doc["fleet"] = _fleet(out / "fleet", planners["learned"], policy, chosen.name, seed)
        text.append(doc["fleet"].pop("text"))
        doc["files"] += doc["fleet"]["files"]
    (out / "metrics.json").write_text(json.dumps(doc["splits"], indent=2))
    (out / "metrics.md").write_text("```\n" + "\n".join(text) + "\n```\n")
    doc["files"] += [str(out / "metrics.json"), str(out / "metrics.md")]
    text.append("\nwrote:\n  " + "\n  ".join(doc["files"]))
    doc["text"] = "\n".join(text)
    print(f"demo written to {out}", file=sys.stderr)
    return doc


def _fleet(out: Path, planner, policy: Path, route: str, seed: int, km: float = 0.4) -> dict:
    """Two fake buses drive ``route`` with the base policy; clips, report and one picture."""
    from dtccl.atomic import write_json_atomic
    from dtccl.clips import read_clip, render_clip
    from dtccl.fleet.fleet import FleetConfig, clip_sink, drive_fleet, policy_version
    from dtccl.planners.expert import ExpertPlanner

    out.mkdir(parents=True, exist_ok=True)
    version = policy_version(policy)
    report = drive_fleet(
        planner,
        ExpertPlanner(),
        version,
        FleetConfig(buses=2, km=km, seed=seed, routes=(route,)),
        clip_sink(out),
        progress=True,
    )
    totals = report.totals()
    doc = {"policy_version": version, "totals": totals, "buses": report.buses}
    write_json_atomic(out / "fleet-report.json", doc)
    files = [str(out / "fleet-report.json"), *report.clips]
    per = totals["km_per_disengagement"]
    text = (
        f"\n[fleet] 2 buses on {route} with {version}: {totals['km']:.2f} km, "
        f"{totals['takeovers']} takeovers, {totals['events']} disengagement events "
        f"({'no event' if per is None else f'{per:.2f} km per event'}), clips in {out}"
    )
    if report.clips:
        png = render_clip(read_clip(report.clips[0]), out / "first_clip_takeover.png")
        files.append(str(png))
    return {**doc, "files": files, "text": text}
