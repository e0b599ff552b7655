"""Benchmarks behind ``dtccl bench``: figures, not pass/fail tests (see docs/BENCHMARKS.md)."""

from __future__ import annotations

import os
import platform
import sys
import time

import numpy as np


def machine() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        numba = version("numba")  # the compiled kernels (without it: the numpy references)
    except PackageNotFoundError:
        numba = None
    return {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "numpy": np.__version__,
        "numba": numba,
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],  # 1, 5, 15 min
    }


def bench_sim(*, scenarios: int = 256, single: int = 8, seed: int = 0) -> dict:
    """Closed-loop scenario-steps per second of the expert: one batch of ``scenarios`` vs
    ``single`` scenarios run one at a time, and the expert's per-call latency.

    Rates are wall-clock; the ``*_cpu_*`` figures divide by this process's CPU time instead,
    which other processes on a shared machine inflate far less (on an idle machine the two
    agree: the loop is single-threaded numpy). The process opts in to
    ``keep_freed_memory()`` first (as the simulator's callers may).
    """
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.sim.simulator import Simulator, keep_freed_memory
    from dtccl.world.generator import generate_scenarios, split_specs

    # The allocator keeps freed pages (process-wide; the library leaves it to programs).
    keep_freed_memory()
    half = scenarios // 2
    specs = split_specs("nominal", scenarios - half, seed) + split_specs("hotspot", half, seed)
    print(f"generating {len(specs)} scenarios ...", file=sys.stderr)
    pool = generate_scenarios(specs, progress=True)
    sim = Simulator(tune_allocator=True)
    steps = pool[0].horizon_steps

    planner = ExpertPlanner()
    # The generation above already ran the expert; one more batched call makes sure every
    # compiled kernel is loaded (or compiled) before the timed part.
    planner.compute_trajectories(sim.planner_input(sim.reset(pool)))
    planner.call_seconds.clear()
    t0, c0 = time.perf_counter(), time.process_time()
    sim.rollout(planner, pool, progress=True, desc="batched")
    batched_s, batched_cpu = time.perf_counter() - t0, time.process_time() - c0
    batched_calls = np.array(planner.call_seconds)

    planner1 = ExpertPlanner()
    t0, c0 = time.perf_counter(), time.process_time()
    for sc in pool[:single]:
        sim.rollout(planner1, [sc])
    single_s, single_cpu = time.perf_counter() - t0, time.process_time() - c0
    calls1 = np.array(planner1.call_seconds)

    batched_rate = len(pool) * steps / batched_s
    single_rate = single * steps / single_s
    batched_cpu_rate = len(pool) * steps / batched_cpu
    single_cpu_rate = single * steps / single_cpu
    return {
        "benchmark": "sim",
        "scenarios_batched": len(pool),
        "scenarios_single": single,
        "steps_per_scenario": steps,
        "batched_scenario_steps_per_s": round(batched_rate, 1),
        "single_scenario_steps_per_s": round(single_rate, 1),
        "speedup_batched_over_single": round(batched_rate / single_rate, 2),
        "batched_wall_s": round(batched_s, 2),
        "batched_scenario_steps_per_cpu_s": round(batched_cpu_rate, 1),
        "single_scenario_steps_per_cpu_s": round(single_cpu_rate, 1),
        "speedup_batched_over_single_cpu": round(batched_cpu_rate / single_cpu_rate, 2),
        "expert_share_of_batched_wall": round(float(batched_calls.sum()) / batched_s, 3),
        "expert_latency_ms_batch1_p50": round(1e3 * float(np.percentile(calls1, 50)), 2),
        "expert_latency_ms_batch1_p95": round(1e3 * float(np.percentile(calls1, 95)), 2),
        f"expert_latency_ms_batch{len(pool)}_p50": round(
            1e3 * float(np.percentile(batched_calls, 50)), 2
        ),
        "machine": machine(),
    }
