"""``dtccl sim``, ``dtccl evaluate``, ``dtccl metrics``, ``dtccl demo``: planners driven
closed-loop and scored with the nuPlan-style metrics and the bus rules."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from dtccl.tables import bus_rules_table_text, format_table, metric_table_text
from dtccl_cli.common import UserError, emit
from dtccl_cli.scenarios import add_scenario_args, scenarios_of


def _make_planner(name: str, policy: str | None = None):
    if name == "expert":
        from dtccl.planners.expert import ExpertPlanner

        return ExpertPlanner()
    if name == "learned":
        from dtccl.planners.learned.planner import LearnedPlanner

        return LearnedPlanner.from_checkpoint(policy)
    raise UserError(f"unknown planner {name!r}; available: expert, learned")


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


def _render_violations(report, out_dir: Path) -> dict[str, str]:
    """A picture of the first violation of each bus rule in ``report`` (at its frame where the
    rule names one, else the run's last), ``{rule: png}``."""
    from dtccl.evaluation import rollout_index
    from dtccl.metrics.bus_rules import BUS_RULE_NAMES
    from dtccl.render import render_scenario
    from dtccl.world.catalogue.networks import load_network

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
    from dtccl.world.catalogue.networks import load_network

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


def _run_closed_loop(planner, scenarios, args: argparse.Namespace):
    """The evaluation of ``planner`` on ``scenarios`` as the options ask, and its seconds."""
    from dtccl.evaluation import evaluate_planner

    t0 = time.perf_counter()
    report = evaluate_planner(
        planner,
        scenarios,
        reactive=args.reactive,
        keep_rollouts=bool(args.render or args.render_violations),
        progress=True,
    )
    return report, {"seconds": round(time.perf_counter() - t0, 2)}


def _add_renders(report, args: argparse.Namespace, extra: dict[str, Any]) -> None:
    """``--render`` (a PNG per scenario and GIFs) and ``--render-violations``, into ``extra``."""
    if args.render:
        extra["renders"] = _render(report, Path(args.render))
    if args.render_violations:
        extra["violation_renders"] = _render_violations(report, Path(args.render_violations))


def cmd_sim(args: argparse.Namespace) -> int:
    planner = _make_planner(args.planner, getattr(args, "policy", None))
    report, extra = _run_closed_loop(planner, scenarios_of(args), args)
    _add_renders(report, args, extra)
    doc = _report_doc(report, args, extra)
    emit(args, doc, metric_table_text(doc) + "\n\n" + bus_rules_table_text(doc["bus_rules"]))
    return 0


def _policy_info(path: str | None) -> dict:
    from dtccl.planners.learned.checkpoint import checkpoint_sha256
    from dtccl.planners.learned.planner import default_policy_path

    where = Path(path) if path else default_policy_path()
    return {"policy": str(where), "policy_sha256": checkpoint_sha256(where)}


def cmd_evaluate(args: argparse.Namespace) -> int:
    from dtccl.evaluation import evaluate_planner

    args.planner = "learned"
    planner = _make_planner("learned", args.policy)  # a policy that does not load: before any work
    scenarios = scenarios_of(args)
    report, extra = _run_closed_loop(planner, scenarios, args)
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
    _add_renders(report, args, extra)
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
    emit(args, doc, text)
    return 0


def cmd_metrics(args: argparse.Namespace) -> int:
    from dtccl.metrics.inputs import MetricInput
    from dtccl.metrics.score import evaluate_run
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.scenes.serialization import load_scenario, load_trajectory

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
    emit(args, doc, format_table(rows))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from dtccl.demo import run_demo

    doc = run_demo(Path(args.out), scenarios=args.scenarios, seed=args.seed)
    emit(args, doc, doc["text"])
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """``sim``, ``evaluate``, ``metrics`` and ``demo``."""
    p = sub.add_parser("sim", help="closed-loop simulation with the nuPlan-style metric table")
    p.add_argument("--planner", default="expert", help="expert or learned")
    p.add_argument("--policy", default=None, help="checkpoint dir (learned; default: shipped)")
    add_scenario_args(p)
    p.add_argument("--reactive", action="store_true", help="IDM agents instead of log replay")
    p.add_argument("--render", default=None, metavar="DIR", help="PNG per scenario + GIFs")
    p.add_argument(
        "--render-violations", default=None, metavar="DIR", help="a PNG per bus rule violated"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("evaluate", help="closed-loop evaluation of a learned policy")
    p.add_argument("--policy", default=None, help="checkpoint dir (default: the base policy)")
    add_scenario_args(p)
    p.add_argument("--reactive", action="store_true", help="IDM agents instead of log replay")
    p.add_argument("--compare-expert", action="store_true", help="also run the expert")
    p.add_argument("--plot", default=None, metavar="PNG", help="score per kind as bars")
    p.add_argument("--render", default=None, metavar="DIR", help="PNG per scenario + GIFs")
    p.add_argument(
        "--render-violations", default=None, metavar="DIR", help="a PNG per bus rule violated"
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("metrics", help="score an ego trajectory for a serialised scenario")
    p.add_argument("scenario", help="SCENARIO.json (docs/FORMATS.md)")
    p.add_argument("trajectory", help="TRAJECTORY.json (docs/FORMATS.md)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_metrics)

    p = sub.add_parser("demo", help="the demo: the expert on real routes, table and pictures")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--scenarios", type=int, default=6, help="scenarios per split")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demo)
