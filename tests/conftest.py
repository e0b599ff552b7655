"""Shared fixtures: a tiny hand-made road map and a scenario on it.

The map: one eastbound road lane ``r0_0`` (x = 0..120 m, 3.5 m wide) into a signalled
connector ``c0`` (x = 120..180 m) through junction ``j0``, with a crosswalk at x = 60..64 m,
a stop line at x = 120 m, a kerb on the left, a guardrail on the right (x = 40..80 m) and a bus
stop at x = 20..40 m. The scenario (default 20 + 1 + 150 frames): the bus drives east at
8 m/s behind a 6 m/s lead car; a pedestrian crosses from frame 30 on (NaN before); a static
cone sits on the right; the light turns yellow at frame 80 and red at 110.

Also ``router``: a started in-process Zenoh router per test (real Zenoh on 127.0.0.1), for
the protocol, edge-agent, bridge and gate tests.
"""

from __future__ import annotations

import numpy as np
import pytest

from dtccl import DT
from dtccl.world.map.types import (
    LIGHT_GREEN,
    LIGHT_RED,
    LIGHT_YELLOW,
    BusStop,
    Crosswalk,
    Junction,
    Lane,
    RoadEdge,
    RoadMap,
    StopLine,
    TrafficLightGroup,
    TrafficLightLink,
)
from dtccl.world.routes.types import RED_LIGHT, RouteReference
from dtccl.world.scenes.types import (
    AGENT_PEDESTRIAN,
    AGENT_STATIC,
    AGENT_VEHICLE,
    HISTORY_STEPS,
    HORIZON_STEPS,
    PATH_STEP,
    AgentBehavior,
    AgentTracks,
    Scenario,
)

WIDTH = 3.5
ROAD_END, MAP_END = 120.0, 180.0


def _straight_lane(lane_id: str, x0: float, x1: float, **kw) -> Lane:
    x = np.linspace(x0, x1, int((x1 - x0) // 5) + 1)
    zeros = np.zeros_like(x)
    return Lane(
        id=lane_id,
        centerline=np.stack([x, zeros], 1),
        left_boundary=np.stack([x, zeros + WIDTH / 2], 1),
        right_boundary=np.stack([x, zeros - WIDTH / 2], 1),
        width=WIDTH,
        speed_limit=13.9,
        **kw,
    )


@pytest.fixture(scope="session")
def tiny_map() -> RoadMap:
    link = TrafficLightLink(group_id="tl0", index=0)
    road = _straight_lane("r0_0", 0.0, ROAD_END, successors=("c0",), road_id="r0")
    conn = _straight_lane(
        "c0",
        ROAD_END,
        MAP_END,
        predecessors=("r0_0",),
        is_connector=True,
        junction_id="j0",
        traffic_light=link,
        turn="straight",
    )
    return RoadMap(
        name="tiny",
        lanes={"r0_0": road, "c0": conn},
        crosswalks=(
            Crosswalk("cw0", np.array([[60.0, -4], [64, -4], [64, 4], [60, 4]]), ("r0_0",)),
        ),
        stop_lines=(
            StopLine("sl0", "r0_0", np.array([[ROAD_END, -1.75], [ROAD_END, 1.75]]), link),
        ),
        lights={"tl0": TrafficLightGroup("tl0", (8.0, 3.0, 10.0), ("G", "y", "r"))},
        road_edges=(
            RoadEdge("kerb_l", np.array([[0.0, 2.0], [MAP_END, 2.0]])),
            RoadEdge("rail_r", np.array([[40.0, -2.2], [80.0, -2.2]]), kind="guardrail"),
        ),
        junctions=(Junction("j0", np.array([[120.0, -6], [135, -6], [135, 6], [120, 6]])),),
        bus_stops=(BusStop("bs0", "Tiny Square", "r0_0", 20.0, 40.0),),
        attribution="hand-made test map",
    )


def _reference() -> RouteReference:
    s = np.arange(0.0, MAP_END + 0.5, 1.0)  # (N,) route-absolute, 1 m step
    n = len(s)
    return RouteReference(
        route="tiny_route",
        lane_ids=("r0_0", "c0"),
        step=1.0,
        xy=np.stack([s, np.zeros(n)], 1),
        yaw=np.zeros(n),
        s=s,
        lane_index=(s > ROAD_END).astype(np.int64),
        speed_limit=np.full(n, 13.9),
        left_clearance=np.full(n, 2.0),
        right_clearance=np.where((s >= 40) & (s <= 80), 2.2, 3.0),
        guardrail_left=np.zeros(n, dtype=bool),
        guardrail_right=(s >= 40) & (s <= 80),
        stop_s=np.array([ROAD_END]),
        stop_light_lane=("c0",),
        crosswalk_s=np.array([[60.0, 64.0]]),
        bus_stop_s=np.array([[20.0, 40.0]]),
    )


@pytest.fixture(scope="session")
def tiny_scenario() -> Scenario:
    t_frames = HISTORY_STEPS + 1 + HORIZON_STEPS
    t = np.arange(t_frames) * DT
    ego = np.zeros((t_frames, 6))
    ego[:, 0] = 5.0 + 8.0 * t  # x: east at 8 m/s
    ego[:, 3] = 8.0  # v

    a = 3
    xy = np.full((a, t_frames, 2), np.nan)
    yaw = np.full((a, t_frames), np.nan)
    speed = np.full((a, t_frames), np.nan)
    valid = np.zeros((a, t_frames), dtype=bool)
    # 0: lead car, 35 m ahead of the bus's rear axle at frame 0.
    xy[0, :, 0], xy[0, :, 1], yaw[0], speed[0], valid[0] = 40.0 + 6.0 * t, 0.0, 0.0, 6.0, True
    # 1: pedestrian crossing the crosswalk northwards from frame 30 on.
    on = np.arange(t_frames) >= 30
    xy[1, on, 0], xy[1, on, 1] = 62.0, -5.0 + 1.3 * (t[on] - t[30])
    yaw[1, on], speed[1, on], valid[1, on] = np.pi / 2, 1.3, True
    # 2: static cone on the right of the lane.
    xy[2, :, 0], xy[2, :, 1], yaw[2], speed[2], valid[2] = 90.0, -1.3, 0.0, 0.0, True

    # Paths every PATH_STEP m, padded by repeating the last point; the cone has none.
    car = np.arange(40.0, MAP_END + 1e-9, PATH_STEP)
    ped = np.arange(-5.0, 5.0 + 1e-9, PATH_STEP)
    p = len(car)
    path = np.zeros((a, p, 2))
    path[0, :, 0] = car
    path[1, :, 0], path[1, : len(ped), 1], path[1, len(ped) :, 1] = 62.0, ped, ped[-1]
    path[2, :, 0], path[2, :, 1] = 90.0, -1.3
    lights = np.full((1, t_frames), LIGHT_GREEN, dtype=np.int64)
    lights[0, 80:110], lights[0, 110:] = LIGHT_YELLOW, LIGHT_RED
    s = Scenario(
        id="tiny-red_light-0007",
        network="tiny",
        route="tiny_route",
        kind=RED_LIGHT,
        place="tiny_signal",
        seed=7,
        ego_log=ego,
        agents=AgentTracks(
            ids=("car_0", "ped_0", "cone_0"),
            kind=np.array([AGENT_VEHICLE, AGENT_PEDESTRIAN, AGENT_STATIC]),
            size=np.array([[4.6, 1.9], [0.6, 0.6], [0.4, 0.4]]),
            xy=xy,
            yaw=yaw,
            speed=speed,
            valid=valid,
        ),
        behavior=AgentBehavior(
            path_xy=path,
            path_len=np.array([p, len(ped), 0]),
            desired_speed=np.array([6.0, 1.3, 0.0]),
            reactive=np.array([True, False, False]),
            stop_s=np.array([[ROAD_END - 40.0], [np.nan], [np.nan]]),
            stop_light=np.array([[0], [-1], [-1]]),
            yield_s=np.array([np.nan, np.nan, np.nan]),
        ),
        reference=_reference(),
        light_lane_ids=("c0",),
        light_states=lights,
    )
    s.validate()
    return s


# ---------------------------------------------------------------------------------------------
# Generated scenarios on the procedural corridor (the expert drives them), shared by the
# simulator, generator and CLI tests. One nominal scenario and one per hotspot kind.

CORRIDOR_ROUTE = "corridor-main"


@pytest.fixture(scope="session")
def corridor_specs():
    from dtccl.generation.generator import split_specs
    from dtccl.world.routes.types import HOTSPOT_KINDS

    specs = split_specs("nominal", 1, seed=7, routes=[CORRIDOR_ROUTE])
    for k, kind in enumerate(HOTSPOT_KINDS):
        specs += split_specs(kind, 1, seed=11 + k, routes=[CORRIDOR_ROUTE])
    return specs


@pytest.fixture(scope="session")
def corridor_scenarios(corridor_specs):
    from dtccl.generation.generator import generate_scenarios

    return generate_scenarios(corridor_specs)


# ---------------------------------------------------------------------------------------------
# The tiny learning run: a real dataset build (the expert drives corridor scenarios) and a real
# two-epoch pretraining, shared by the learning and CLI tests.


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    from learning_setup import TINY

    from dtccl.imitation.dataset import build_dataset

    out = tmp_path_factory.mktemp("data") / "tiny"
    return out, build_dataset(out, TINY)


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset, tmp_path_factory):
    from learning_setup import TRAIN

    from services.trainer.pretrain import pretrain

    out = tmp_path_factory.mktemp("runs") / "run"
    return out, pretrain(tiny_dataset[0], out, TRAIN)


@pytest.fixture(scope="session")
def tiny_policy(tiny_run):
    """The tiny pretrained policy's checkpoint dir (2 epochs: it fails for real)."""
    return tiny_run[0] / "last"


@pytest.fixture
def router():
    from dtccl.protocol.router import InProcessRouter

    with InProcessRouter() as r:
        yield r


@pytest.fixture(scope="session")
def pki(tmp_path_factory):
    """A fleet CA with router / ingest / gate identities and buses bus-07, bus-08 (class
    ebus-12m) and bus-09 (ebus-18m), made once (tests/protocol/link_testing.py)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent / "protocol"))
    from link_testing import FleetPKI

    return FleetPKI(tmp_path_factory.mktemp("pki"))


@pytest.fixture
def secure_router(pki):
    """A started in-process router with mutual TLS and the roster's access control."""
    with pki.router() as r:
        yield r
