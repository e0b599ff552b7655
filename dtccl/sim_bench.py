"""``dtccl bench sim``: closed-loop simulation throughput of the expert, batched vs one at a time
(docs/BENCHMARKS.md)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from dtccl.benchmarks import machine


def bench_sim(*, scenarios: int = 256, single: int = 8, seed: int = 0, rounds: int = 1) -> dict:
    """Closed-loop scenario-steps per second of the expert: one batch of ``scenarios`` vs
    ``single`` scenarios run one at a time, and the expert's per-call latency.

    Rates are wall-clock; the ``*_cpu_*`` figures divide by this process's CPU time instead,
    which other processes on a shared machine inflate far less (on an idle machine the two
    agree: the loop is single-threaded numpy). The process opts in to
    ``keep_freed_memory()`` first (as programs may; the library never does).

    A shared host's speed drifts by tens of percent within minutes, so each of the
    ``rounds`` runs half of the one-at-a-time scenarios just before the batch and half just
    after it (the two sides see the same host to first order); the top-level figures are
    the medians over the rounds (each round's ratio from its own pair), ``rounds`` lists
    every round's.
    """
    from dtccl.allocator import keep_freed_memory
    from dtccl.generation.generator import generate_scenarios, split_specs
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.sim.simulator import Simulator

    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    if not 1 <= single <= scenarios:
        raise ValueError(f"single must be between 1 and scenarios ({scenarios}), got {single}")
    # The allocator keeps freed pages (process-wide; the library leaves it to programs).
    keep_freed_memory()
    half = scenarios // 2
    specs = split_specs("nominal", scenarios - half, seed) + split_specs("hotspot", half, seed)
    print(f"generating {len(specs)} scenarios ...", file=sys.stderr)
    pool = generate_scenarios(specs, progress=True)
    sim = Simulator()
    steps = pool[0].horizon_steps
    ones = pool[:single]
    before, after = ones[: len(ones) // 2], ones[len(ones) // 2 :]

    planner = ExpertPlanner()
    # The generation above already ran the expert; one more batched call makes sure every
    # compiled kernel is loaded (or compiled) before the timed part.
    planner.compute_trajectories(sim.planner_input(sim.reset(pool)))
    planner.call_seconds.clear()
    planner1 = ExpertPlanner()

    def one_at_a_time(part: list) -> tuple[float, float]:
        t0, c0 = time.perf_counter(), time.process_time()
        for sc in part:
            sim.rollout(planner1, [sc])
        return time.perf_counter() - t0, time.process_time() - c0

    per_round = []
    batched_walls = []
    for r in range(rounds):
        w1, c1 = one_at_a_time(before)
        t0, c0 = time.perf_counter(), time.process_time()
        sim.rollout(planner, pool, progress=True, desc=f"batched, round {r + 1}/{rounds}")
        batched_s, batched_cpu = time.perf_counter() - t0, time.process_time() - c0
        w2, c2 = one_at_a_time(after)
        batched_rate = len(pool) * steps / batched_s
        batched_cpu_rate = len(pool) * steps / batched_cpu
        single_rate = len(ones) * steps / (w1 + w2)
        single_cpu_rate = len(ones) * steps / (c1 + c2)
        batched_walls.append(batched_s)
        per_round.append(
            {
                "batched_scenario_steps_per_s": round(batched_rate, 1),
                "single_scenario_steps_per_s": round(single_rate, 1),
                "speedup_batched_over_single": round(batched_rate / single_rate, 2),
                "batched_scenario_steps_per_cpu_s": round(batched_cpu_rate, 1),
                "single_scenario_steps_per_cpu_s": round(single_cpu_rate, 1),
                "speedup_batched_over_single_cpu": round(batched_cpu_rate / single_cpu_rate, 2),
                "load_average_at_end": round(os.getloadavg()[0], 2),
            }
        )
    batched_calls = np.array(planner.call_seconds)
    calls1 = np.array(planner1.call_seconds)

    def median(key: str) -> float:
        return round(float(np.median([x[key] for x in per_round])), 2)

    return {
        "benchmark": "sim",
        "scenarios_batched": len(pool),
        "scenarios_single": len(ones),
        "steps_per_scenario": steps,
        **{k: median(k) for k in per_round[0] if k != "load_average_at_end"},
        "batched_wall_s": round(float(np.median(batched_walls)), 2),
        "expert_share_of_batched_wall": round(
            float(batched_calls.sum()) / float(np.sum(batched_walls)), 3
        ),
        "expert_latency_ms_batch1_p50": round(1e3 * float(np.percentile(calls1, 50)), 2),
        "expert_latency_ms_batch1_p95": round(1e3 * float(np.percentile(calls1, 95)), 2),
        f"expert_latency_ms_batch{len(pool)}_p50": round(
            1e3 * float(np.percentile(batched_calls, 50)), 2
        ),
        "rounds": per_round,
        "machine": machine(),
    }
