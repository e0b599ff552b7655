"""Hand-built scenes for the metric tests.

The road: two eastbound lanes built directly with ``dtccl.world.map.types``, 3.5 m wide,
x = -100 .. 400: ``L0`` centred on y = 0 (y in [-1.75, 1.75]) and ``L1`` centred on y = 3.5 (y in
[1.75, 5.25]); the drivable area is y in [-1.75, 5.25]. Speed limit 10 m/s.

The ego is the 12 m bus (``BUS``): rear axle at (x, y); footprint x in [x - 3.4, x + 8.6],
y in [y - 1.275, y + 1.275] at yaw 0; footprint centre at x + 2.6.
"""

from __future__ import annotations

import numpy as np

from dtccl.metrics import MetricInput
from dtccl.vehicle import BUS
from dtccl.world.map.types import Junction, Lane, RoadMap
from dtccl.world.scenes.types import AGENT_VEHICLE

DT = 0.1
WIDTH = 3.5
LIMIT = 10.0
X0, X1 = -100.0, 400.0
HALF_LEN, HALF_WID = BUS.length / 2, BUS.width / 2  # 6.0, 1.275
FRONT, REAR = BUS.front_offset, BUS.rear_overhang  # 8.6 ahead of, 3.4 behind the rear axle


def straight_lane(
    lane_id: str, y: float, x0: float = X0, x1: float = X1, limit: float = LIMIT, **kw
) -> Lane:
    """An eastbound straight lane centred on ``y``, vertices every 10 m."""
    x = np.linspace(x0, x1, round((x1 - x0) / 10.0) + 1)
    one = np.ones_like(x)
    return Lane(
        id=lane_id,
        centerline=np.stack([x, y * one], 1),
        left_boundary=np.stack([x, (y + WIDTH / 2) * one], 1),
        right_boundary=np.stack([x, (y - WIDTH / 2) * one], 1),
        width=WIDTH,
        speed_limit=limit,
        **kw,
    )


def two_lane_road(limit: float = LIMIT) -> RoadMap:
    l0 = straight_lane("L0", 0.0, limit=limit, road_id="r", lane_index=0, left_neighbor="L1")
    l1 = straight_lane("L1", WIDTH, limit=limit, road_id="r", lane_index=1, right_neighbor="L0")
    return RoadMap(name="two_lane", lanes={"L0": l0, "L1": l1}, attribution="hand-made")


def ego_states(x, y=0.0, yaw=0.0, v=0.0, a=0.0) -> np.ndarray:
    """``(T, 6)`` ego states from per-frame arrays (scalars broadcast to ``len(x)``)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros((len(x), 6))
    for c, val in enumerate((x, y, yaw, v, a)):
        out[:, c] = val
    return out


def constant_speed(t_frames: int, v: float, x0: float = 0.0, y: float = 0.0) -> np.ndarray:
    """Straight eastbound drive at ``v`` m/s from ``x0``."""
    t = np.arange(t_frames) * DT
    return ego_states(x0 + v * t, y, 0.0, v)


def agent(t_frames: int, x, y, yaw=0.0, speed=0.0, size=(4.5, 1.8), kind=AGENT_VEHICLE):
    """One agent track as a dict (scalars broadcast over the frames)."""
    return {
        "xy": np.stack(
            [np.broadcast_to(x, (t_frames,)), np.broadcast_to(y, (t_frames,))], -1
        ).astype(np.float64),
        "yaw": np.broadcast_to(yaw, (t_frames,)).astype(np.float64),
        "speed": np.broadcast_to(speed, (t_frames,)).astype(np.float64),
        "valid": np.ones(t_frames, dtype=bool),
        "size": np.asarray(size, dtype=np.float64),
        "kind": kind,
    }


def make_input(ego, road_map, expert=None, agents=()) -> MetricInput:
    """A ``MetricInput``; the expert defaults to the ego's own drive."""
    ego = np.asarray(ego, dtype=np.float64)
    t = ego.shape[0]
    a = len(agents)
    return MetricInput(
        ego_states=ego,
        expert_states=ego if expert is None else expert,
        agent_xy=np.array([g["xy"] for g in agents]).reshape(a, t, 2),
        agent_yaw=np.array([g["yaw"] for g in agents]).reshape(a, t),
        agent_speed=np.array([g["speed"] for g in agents]).reshape(a, t),
        agent_valid=np.array([g["valid"] for g in agents]).reshape(a, t),
        agent_size=np.array([g["size"] for g in agents]).reshape(a, 2),
        agent_kind=np.array([g["kind"] for g in agents], dtype=np.int64).reshape(a),
        road_map=road_map,
        vehicle=BUS,
        dt=DT,
    )


def grid_map(n: int = 8, block: float = 150.0, lanes_per_dir: int = 2) -> RoadMap:
    """A medium-sized grid town: ``n`` x ``n`` junctions, ``lanes_per_dir`` lanes each way.

    Junction (i, j) is a square polygon at (i * block, j * block) with straight connectors
    through it in four directions; road lanes join neighbouring junctions, with successors
    and predecessors set (road -> connector -> road). Lane k of a direction is centred
    (k + 0.5) * 3.5 m to the right of the road's axis.
    """
    half = lanes_per_dir * WIDTH
    lanes: dict[str, Lane] = {}
    junctions = []

    def add(lane_id, p0, p1, pred, succ, connector=False):
        p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        nrm = np.array([-d[1], d[0]])
        c = np.linspace(p0, p1, max(2, int(np.linalg.norm(p1 - p0) // 10) + 1))
        lanes[lane_id] = Lane(
            id=lane_id,
            centerline=c,
            left_boundary=c + nrm * WIDTH / 2,
            right_boundary=c - nrm * WIDTH / 2,
            width=WIDTH,
            speed_limit=13.9,
            predecessors=(pred,),
            successors=(succ,),
            is_connector=connector,
        )

    for i in range(n):
        for j in range(n):
            cx, cy = i * block, j * block
            corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
            poly = np.array([[cx + a * half, cy + b * half] for a, b in corners])
            junctions.append(Junction(f"j{i}_{j}", poly))
            for k in range(lanes_per_dir):
                o = (k + 0.5) * WIDTH
                lo, hi = -half, half
                # connectors: c{i}_{j}_{dir}{k}, from the road lane before to the one after
                add(f"c{i}_{j}_e{k}", (cx + lo, cy - o), (cx + hi, cy - o),
                    f"r{i - 1}_{j}_e{k}", f"r{i}_{j}_e{k}", True)  # fmt: skip
                add(f"c{i}_{j}_w{k}", (cx + hi, cy + o), (cx + lo, cy + o),
                    f"r{i}_{j}_w{k}", f"r{i - 1}_{j}_w{k}", True)  # fmt: skip
                add(f"c{i}_{j}_n{k}", (cx + o, cy + lo), (cx + o, cy + hi),
                    f"r{i}_{j - 1}_n{k}", f"r{i}_{j}_n{k}", True)  # fmt: skip
                add(f"c{i}_{j}_s{k}", (cx - o, cy + hi), (cx - o, cy + lo),
                    f"r{i}_{j}_s{k}", f"r{i}_{j - 1}_s{k}", True)  # fmt: skip
                if i + 1 < n:  # road lanes between junction (i, j) and (i + 1, j)
                    add(f"r{i}_{j}_e{k}", (cx + hi, cy - o), (cx + block - hi, cy - o),
                        f"c{i}_{j}_e{k}", f"c{i + 1}_{j}_e{k}")  # fmt: skip
                    add(f"r{i}_{j}_w{k}", (cx + block - hi, cy + o), (cx + hi, cy + o),
                        f"c{i + 1}_{j}_w{k}", f"c{i}_{j}_w{k}")  # fmt: skip
                if j + 1 < n:  # road lanes between junction (i, j) and (i, j + 1)
                    add(f"r{i}_{j}_n{k}", (cx + o, cy + hi), (cx + o, cy + block - hi),
                        f"c{i}_{j}_n{k}", f"c{i}_{j + 1}_n{k}")  # fmt: skip
                    add(f"r{i}_{j}_s{k}", (cx - o, cy + block - hi), (cx - o, cy + hi),
                        f"c{i}_{j + 1}_s{k}", f"c{i}_{j}_s{k}")  # fmt: skip
    return RoadMap(name="grid", lanes=lanes, junctions=tuple(junctions), attribution="hand-made")
