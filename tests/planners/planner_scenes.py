"""Hand-built ``PlannerInput`` batches for planner tests: straight or curved roads."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import BUS
from dtccl.world.map.types import LIGHT_UNKNOWN
from dtccl.world.scenes.types import AGENT_VEHICLE

HISTORY = 20


@dataclass
class Agent:
    x: float
    y: float
    yaw: float = 0.0
    speed: float = 0.0
    length: float = 4.5
    width: float = 1.8
    kind: int = AGENT_VEHICLE


@dataclass
class Scene:
    """One scenario: a road along +x from ``s_start`` (when ``radius`` is set, a quarter
    circle to the left from x = 0, then straight along +y), the ego's rear axle at
    ``(x, y)``."""

    ego_x: float = 0.0
    ego_y: float = 0.0
    ego_yaw: float = 0.0
    ego_v: float = 0.0
    ego_a: float = 0.0
    speed_limit: float = 13.9
    left: float = 1.75 + 0.5
    right: float = 1.75 + 0.5
    radius: float | None = None
    s_start: float = -60.0
    length: float = 360.0
    step: float = 1.0
    agents: list[Agent] = field(default_factory=list)
    stops: list[tuple[float, int]] = field(default_factory=list)
    crosswalks: list[tuple[float, float]] = field(default_factory=list)
    ref_pad: int = 0
    left_profile: tuple[float, float, float] | None = None  # (s_from, s_to, clearance)
    limit_profile: tuple[float, float] | None = None  # (s_from, speed limit beyond)

    def reference(self) -> tuple[np.ndarray, ...]:
        s = self.s_start + self.step * np.arange(int(self.length / self.step) + 1)
        if self.radius is None:
            xy = np.stack([s, np.zeros_like(s)], -1)
            yaw = np.zeros_like(s)
        else:
            r = self.radius
            arc = 0.5 * np.pi * r  # a quarter circle to the left, then straight along +y
            ang = np.clip(s, 0.0, arc) / r
            x = np.where(s < 0, s, r * np.sin(ang))
            y = np.where(s < 0, 0.0, r * (1.0 - np.cos(ang)) + np.clip(s - arc, 0.0, None))
            xy = np.stack([x, y], -1)
            yaw = ang
        left = np.full_like(s, self.left)
        if self.left_profile is not None:
            a, b, c = self.left_profile
            left = np.where((s >= a) & (s <= b), c, left)
        right = np.full_like(s, self.right)
        lim = np.full_like(s, self.speed_limit)
        if self.limit_profile is not None:
            lim = np.where(s >= self.limit_profile[0], self.limit_profile[1], lim)
        return s, xy, yaw, lim, left, right


def stack(scenes: list[Scene]) -> PlannerInput:
    """Batch scenes into one ``PlannerInput`` (padding agents, samples, stops, crosswalks)."""
    b = len(scenes)
    refs = [sc.reference() for sc in scenes]
    n = max(len(r[0]) + sc.ref_pad for r, sc in zip(refs, scenes, strict=True))
    a = max([len(sc.agents) for sc in scenes] + [1])
    k = max([len(sc.stops) for sc in scenes] + [1])
    c = max([len(sc.crosswalks) for sc in scenes] + [1])
    ego = np.zeros((b, 6))
    agent_xy = np.zeros((b, a, 2))
    agent_yaw = np.zeros((b, a))
    agent_speed = np.zeros((b, a))
    agent_valid = np.zeros((b, a), dtype=bool)
    agent_size = np.ones((b, a, 2))
    agent_kind = np.zeros((b, a), dtype=np.int64)
    ref = {name: np.zeros((b, n)) for name in ("s", "yaw", "lim", "left", "right")}
    ref_xy = np.zeros((b, n, 2))
    ref_valid = np.zeros((b, n), dtype=bool)
    stop_s = np.full((b, k), np.nan)
    stop_state = np.full((b, k), LIGHT_UNKNOWN, dtype=np.int64)
    cw = np.full((b, c, 2), np.nan)
    for i, (sc, (s, xy, yaw, lim, left, right)) in enumerate(zip(scenes, refs, strict=True)):
        ego[i] = [sc.ego_x, sc.ego_y, sc.ego_yaw, sc.ego_v, sc.ego_a, 0.0]
        for j, ag in enumerate(sc.agents):
            agent_xy[i, j] = [ag.x, ag.y]
            agent_yaw[i, j] = ag.yaw
            agent_speed[i, j] = ag.speed
            agent_size[i, j] = [ag.length, ag.width]
            agent_kind[i, j] = ag.kind
            agent_valid[i, j] = True
        m = len(s)
        ref["s"][i, :m], ref["yaw"][i, :m], ref["lim"][i, :m] = s, yaw, lim
        ref["left"][i, :m], ref["right"][i, :m] = left, right
        ref_xy[i, :m] = xy
        ref_valid[i, :m] = True
        for j, (ss, st) in enumerate(sc.stops):
            stop_s[i, j], stop_state[i, j] = ss, st
        for j, (e, x) in enumerate(sc.crosswalks):
            cw[i, j] = [e, x]
    hist = np.repeat(ego[:, None], HISTORY + 1, axis=1)
    return PlannerInput(
        ego=ego,
        ego_history=hist,
        agent_xy=agent_xy,
        agent_yaw=agent_yaw,
        agent_speed=agent_speed,
        agent_valid=agent_valid,
        agent_size=agent_size,
        agent_kind=agent_kind,
        agent_history_xy=np.repeat(agent_xy[:, :, None], HISTORY + 1, axis=2),
        agent_history_yaw=np.repeat(agent_yaw[:, :, None], HISTORY + 1, axis=2),
        agent_history_valid=np.repeat(agent_valid[:, :, None], HISTORY + 1, axis=2),
        ref_xy=ref_xy,
        ref_yaw=ref["yaw"],
        ref_s=ref["s"],
        ref_speed_limit=ref["lim"],
        ref_left_clearance=ref["left"],
        ref_right_clearance=ref["right"],
        ref_valid=ref_valid,
        ref_guardrail_left=np.zeros_like(ref_valid),
        ref_guardrail_right=np.zeros_like(ref_valid),
        stop_s=stop_s,
        stop_state=stop_state,
        crosswalk_s=cw,
        bus_stop_s=np.full((b, 1, 2), np.nan),
        time_s=0.0,
        vehicle=BUS,
        scenario_ids=tuple(f"scene{i}" for i in range(b)),
    )


@dataclass
class Rollout:
    """A perfect-tracking closed loop: ``ego (T, 5)`` [x, y, yaw, v, a] per step,
    ``agents (T, A, 5)`` [x, y, yaw, length, width], and the plans."""

    ego: np.ndarray
    agents: np.ndarray
    plans: list


def rollout(scene: Scene, steps: int, plan) -> Rollout:
    """Drive ``scene`` for ``steps`` x 0.1 s: the ego takes the first planned pose, speed and
    acceleration of ``plan(inputs)`` (an ``ExpertPlan``); agents move at constant velocity."""
    sc = replace(scene, agents=[replace(a) for a in scene.agents])
    ego, agents, plans = [], [], []
    for _ in range(steps):
        p = plan(stack([sc]))
        ego.append((sc.ego_x, sc.ego_y, sc.ego_yaw, sc.ego_v, sc.ego_a))
        agents.append([(a.x, a.y, a.yaw, a.length, a.width) for a in sc.agents])
        plans.append(p)
        sc.ego_x, sc.ego_y, sc.ego_yaw = (float(v) for v in p.poses[0, 0])
        sc.ego_v, sc.ego_a = float(p.speed[0, 1]), float(p.accel[0, 1])
        for a in sc.agents:
            a.x += a.speed * np.cos(a.yaw) * 0.1
            a.y += a.speed * np.sin(a.yaw) * 0.1
    return Rollout(np.array(ego), np.array(agents).reshape(steps, len(scene.agents), 5), plans)


def min_clearance(run: Rollout) -> float:
    """Smallest distance (m) between the bus footprint and any agent box over the run."""
    import shapely

    from dtccl.geometry import box_corners
    from dtccl.vehicle import footprint_corners

    best = np.inf
    for t in range(len(run.ego)):
        bus = shapely.Polygon(footprint_corners(run.ego[t, :3], BUS))
        for x, y, yaw, length, width in run.agents[t]:
            box = box_corners(np.array(x), np.array(y), np.array(yaw), length, width)
            best = min(best, bus.distance(shapely.Polygon(box)))
    return float(best)
