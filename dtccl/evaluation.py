"""Closed-loop evaluation: run a planner over scenarios in batches and score every run.

The same function serves ``dtccl sim``, the benchmarks and, later, the gate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.score import ScenarioScore, aggregate, evaluate_run
from dtccl.sim.planner_interface import Planner
from dtccl.sim.simulator import RolloutResult, Simulator
from dtccl.world.map.types import RoadMap
from dtccl.world.scenes.types import Scenario


@dataclass(frozen=True)
class EvaluationReport:
    """Per-scenario scores and the aggregate tables (values in [0, 1]; ``table_x100`` for
    reporting)."""

    scores: tuple[ScenarioScore, ...]
    scenarios: tuple[Scenario, ...]
    reactive: bool
    rollouts: tuple[RolloutResult, ...] = ()
    # The bus rules of each run (``dtccl.metrics.bus_rules``), beside the nuPlan score.
    rules: tuple[dict[str, MetricResult], ...] = ()

    def summary(self) -> dict:
        groups = [s.kind for s in self.scenarios]
        return aggregate(list(self.scores), groups=groups)

    def rules_summary(self) -> dict:
        """``aggregate_rules`` of the bus rules, overall and per scenario kind."""
        from dtccl.metrics.bus_rules import aggregate_rules

        return aggregate_rules(list(self.rules), groups=[s.kind for s in self.scenarios])


def metric_inputs(result: RolloutResult, road_maps: dict[str, RoadMap]) -> list[MetricInput]:
    """One ``MetricInput`` per scenario of a rollout (from its start frame to the end)."""
    out = []
    for b, sc in enumerate(result.batch.scenarios):
        a = sc.agents.num_agents
        out.append(
            MetricInput.from_scenario(
                sc,
                road_maps[sc.network],
                result.ego[b],
                agent_xy=result.agent_xy[b, :a],
                agent_yaw=result.agent_yaw[b, :a],
                agent_speed=result.agent_speed[b, :a],
                agent_valid=result.agent_valid[b, :a],
            )
        )
    return out


def evaluate_planner(
    planner: Planner,
    scenarios: Sequence[Scenario],
    *,
    reactive: bool = False,
    batch_size: int = 64,
    simulator: Simulator | None = None,
    keep_rollouts: bool = False,
    progress: bool = False,
) -> EvaluationReport:
    """Closed-loop runs of ``planner`` on ``scenarios`` from "now" to the end, scored."""
    from dtccl.metrics.bus_rules import scenario_bus_rules
    from dtccl.world.catalogue.networks import load_network

    sim = simulator or Simulator()
    maps = {name: load_network(name) for name in sorted({s.network for s in scenarios})}
    scores: list[ScenarioScore] = []
    rules: list[dict[str, MetricResult]] = []
    rollouts: list[RolloutResult] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(scenarios), desc=f"closed loop ({planner.name})", unit="scenario")
    for i in range(0, len(scenarios), batch_size):
        chunk = list(scenarios[i : i + batch_size])
        result = sim.rollout(planner, chunk, reactive=reactive)
        inputs = metric_inputs(result, maps)
        scores.extend(evaluate_run(inp) for inp in inputs)
        rules.extend(scenario_bus_rules(sc, inp) for sc, inp in zip(chunk, inputs, strict=True))
        if keep_rollouts:
            rollouts.append(result)
        if bar is not None:
            bar.update(len(chunk))
    if bar is not None:
        bar.close()
    return EvaluationReport(
        tuple(scores), tuple(scenarios), reactive, tuple(rollouts), tuple(rules)
    )


def rollout_index(report: EvaluationReport, i: int) -> tuple[RolloutResult, int]:
    """The rollout that holds scenario ``i`` and its row in that rollout's batch."""
    seen = 0
    for r in report.rollouts:
        if i < seen + r.batch.batch_size:
            return r, i - seen
        seen += r.batch.batch_size
    raise IndexError(f"scenario {i} is not in the kept rollouts")
