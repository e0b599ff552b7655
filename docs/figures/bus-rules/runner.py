"""The red-light violation picture: a red_light scene of the corridor where the bus drives as
the expert did until the light turns yellow, then holds its speed (the run that
tests/metrics/test_bus_rules.py scores 0). Run: .venv/bin/python docs/figures/bus-rules/runner.py
"""

from pathlib import Path

import numpy as np

from dtccl.generation.generator import generate_scenarios, split_specs
from dtccl.geometry import interpolate_polyline, project_to_polyline
from dtccl.metrics.bus_rules import scenario_bus_rules
from dtccl.metrics.inputs import MetricInput
from dtccl.render import render_scenario
from dtccl.world.catalogue.networks import load_network
from dtccl.world.map.types import LIGHT_YELLOW

sc = generate_scenarios(split_specs("red_light", 1, seed=12, routes=["corridor-main"]))[0]
h, ref = sc.history_steps, sc.reference
row = sc.light_lane_ids.index(ref.stop_light_lane[0])
on = int(np.argmax(sc.light_states[row, h:] == LIGHT_YELLOW))
run = sc.ego_log[h:].copy()
s0, _ = project_to_polyline(run[on : on + 1, :2], ref.xy)
v = float(run[on, 3])
s = s0[0] + v * np.arange(len(run) - on) * sc.dt
xy, yaw = interpolate_polyline(ref.xy, ref.s - ref.s[0], s)
run[on:, 0:2], run[on:, 2], run[on:, 3], run[on:, 4] = xy, yaw, v, 0.0
road_map = load_network(sc.network)
rules = scenario_bus_rules(sc, MetricInput.from_scenario(sc, road_map, run))
hit = rules["red_light_compliance"].details["violations"][0]

out = Path(__file__).with_name("runner-red_light_compliance.png")
render_scenario(
    road_map,
    sc,
    out,
    ego_states=run,
    frame=h + hit["frame"],
    title=f"red_light_compliance violated: crossed on {hit['state']} (speed held from the yellow)",
    metrics={n: r.value for n, r in rules.items() if r.valid},
)
print(out, hit)
