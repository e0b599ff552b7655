"""The scenario generator: nominal scenes and hotspot templates at fixed places on routes.

A ``ScenarioSpec`` (route, kind, place, seed) becomes a ``Scenario`` in three steps:

1. the template builds the initial scene (bus, traffic, pedestrians, light wishes) from the
   spec's seed alone (``dtccl.generation.templates``);
2. the light programs get offsets (random, searched so that a template's wish holds, or
   pinned by the template);
3. a hotspot whose decisive cue must happen at a given point of the bus's approach (a light
   turning yellow where stopping takes 2.3-2.8 m/s^2, a cut-in at < 1 s headway) carries a
   ``cue``: the expert first drives the scene without it (the *probe*, at most
   ``cue_frames`` frames, stopped as soon as every cue is placed: the expert cannot see the
   future, so up to the cue this is how the bus approaches, unless an agent that the cue
   adds is already visible before it), and the template places the cue against that drive;
4. the expert ("human driver") drives the bus through the scene in the reactive simulator,
   from frame 0 (2 s before "now") to the end; what everybody did is the scenario's log.

Everything is seeded: the same specs give the same scenarios. Many specs run in one batched
rollout.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from dtccl import DT
from dtccl.generation.templates import (
    TEMPLATES,
    LightWish,
    Scene,
    SceneContext,
    cue_problem,
    scene_holds_cue,
    trim_agents,
)
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.sim.agents import path_pose
from dtccl.sim.planner_interface import Planner, PlannerInput
from dtccl.vehicle import BUS, VehicleParams
from dtccl.world.map.types import RoadMap, TrafficLightLink
from dtccl.world.routes.types import HOTSPOT_KINDS, NOMINAL, BusRoute, RoutePlace, RouteReference
from dtccl.world.scenes.types import (
    HISTORY_STEPS,
    HORIZON_STEPS,
    AgentBehavior,
    AgentTracks,
    Scenario,
)

if TYPE_CHECKING:
    from dtccl.sim.simulator import Simulator


@dataclass(frozen=True)
class ScenarioSpec:
    """What to generate: ``kind`` at ``place`` (a place name of ``route``; "" for nominal,
    which starts at route arc length ``start_s``)."""

    route: str
    kind: str
    seed: int
    place: str = ""
    start_s: float | None = None

    @property
    def id(self) -> str:
        where = self.place or f"s{int(self.start_s or 0)}"
        return f"{self.route}/{self.kind}/{where}/{self.seed}"


@dataclass(frozen=True)
class GeneratorConfig:
    history_steps: int = HISTORY_STEPS
    horizon_steps: int = HORIZON_STEPS
    dt: float = DT
    max_agents: int = 32
    window_behind: float = 30.0  # m of route kept behind the bus's frame-0 position
    window_ahead: float = 380.0  # m kept ahead: 17 s at 50 km/h plus the 8 s plan
    nominal_margin: float = 250.0  # nominal starts at least this far from the route end

    @property
    def num_frames(self) -> int:
        return self.history_steps + 1 + self.horizon_steps


def route_world(route_name: str) -> tuple[RoadMap, BusRoute, RouteReference]:
    """(map, route, full reference) of a named route: the catalogue's, else the active user
    world's (``dtccl.world.catalogue.add``), loaded once per process and world."""
    from dtccl.world.catalogue.user_world import world_token

    return _route_world(route_name, world_token())


@lru_cache(maxsize=16)
def _route_world(route_name: str, world: str) -> tuple[RoadMap, BusRoute, RouteReference]:
    from dtccl.world.catalogue.networks import load_network
    from dtccl.world.catalogue.references import route_reference
    from dtccl.world.catalogue.routes import get_route

    route = get_route(route_name)
    return load_network(route.network), route, route_reference(route.name)


# ---------------------------------------------------------------------------------------------
# Splits


def scene_context(
    world: tuple[RoadMap, BusRoute, RouteReference],
    place: RoutePlace | None,
    vehicle: VehicleParams,
    config: GeneratorConfig,
    start_s: float | None = None,
) -> SceneContext:
    """What a template sees of ``world`` (map, route, full reference) at ``place``."""
    road_map, route, reference = world
    return SceneContext(
        road_map=road_map,
        route=route,
        reference=reference,
        place=place,
        vehicle=vehicle,
        num_frames=config.num_frames,
        history_steps=config.history_steps,
        dt=config.dt,
        max_agents=config.max_agents,
        start_s=start_s,
    )


@dataclass(frozen=True)
class SkippedPlace:
    """A hotspot place that cannot hold its template's decisive cue, and why."""

    route: str
    place: str
    kind: str
    reason: str


def skipped_places(route_name: str) -> tuple[SkippedPlace, ...]:
    """The places of ``route_name`` whose template cannot place its decisive cue
    (``templates.cue_problem``), computed once per process and world."""
    from dtccl.world.catalogue.user_world import world_token

    return _skipped_places(route_name, world_token())


def forget_skipped_places() -> None:
    """Drop what ``skipped_places`` computed (a test that swaps a route's world does)."""
    _skipped_places.cache_clear()


@lru_cache(maxsize=64)
def _skipped_places(route_name: str, token: str) -> tuple[SkippedPlace, ...]:
    world = route_world(route_name)
    route = world[1]
    out = []
    for place in route.places:
        reason = cue_problem(scene_context(world, place, BUS, GeneratorConfig()))
        if reason is not None:
            out.append(SkippedPlace(route.name, place.name, place.kind, reason))
    return tuple(out)


@dataclass(frozen=True)
class SplitPlan:
    """A split's specs and the hotspot places it left out (``SkippedPlace``)."""

    specs: tuple[ScenarioSpec, ...]
    skipped: tuple[SkippedPlace, ...]

    def skipped_counts(self) -> dict[str, int]:
        """Skipped places per hotspot kind."""
        counts: dict[str, int] = {}
        for p in self.skipped:
            counts[p.kind] = counts.get(p.kind, 0) + 1
        return counts


def split_specs(
    split: str,
    count: int,
    seed: int,
    routes: Sequence[str] | None = None,
    config: GeneratorConfig = GeneratorConfig(),
) -> list[ScenarioSpec]:
    """``count`` specs of split ``nominal`` or ``hotspot`` (or one hotspot kind) over
    ``routes`` (default: every route), deterministic in ``seed``; places that cannot hold
    their cue are left out (``split_plan`` says which and why)."""
    return list(split_plan(split, count, seed, routes, config).specs)


def split_plan(
    split: str,
    count: int,
    seed: int,
    routes: Sequence[str] | None = None,
    config: GeneratorConfig = GeneratorConfig(),
) -> SplitPlan:
    """``split_specs`` with the hotspot places it skipped and why."""
    from dtccl.world.catalogue.add import default_route_names

    names = list(routes) if routes else default_route_names()
    rng = np.random.default_rng(seed)
    specs: list[ScenarioSpec] = []
    if split == NOMINAL:
        for i in range(count):
            name = names[i % len(names)]
            _, _, ref = route_world(name)
            lo = ref.s[0] + 10.0
            s0 = float(rng.uniform(lo, max(ref.s[-1] - config.nominal_margin, lo)))
            specs.append(ScenarioSpec(name, NOMINAL, int(rng.integers(2**31)), start_s=s0))
        return SplitPlan(tuple(specs), ())
    kinds = HOTSPOT_KINDS if split == "hotspot" else (split,)
    if split != "hotspot" and split not in HOTSPOT_KINDS:
        raise ValueError(f"unknown split {split!r}; use nominal, hotspot or one of {HOTSPOT_KINDS}")
    skipped = tuple(p for name in names for p in skipped_places(name) if p.kind in kinds)
    left_out = {(p.route, p.place) for p in skipped}
    pairs = [
        (name, place.name, place.kind)
        for name in names
        for place in route_world(name)[1].places
        if place.kind in kinds and (name, place.name) not in left_out
    ]
    if not pairs:
        why = "".join(f"; {p.place} skipped: {p.reason}" for p in skipped)
        raise ValueError(f"no place of kind {kinds} on routes {names}{why}")
    # Interleave the kinds (round-robin over kind, then over that kind's places), so that even
    # a small split covers every hotspot kind the routes offer.
    per_kind = {k: [p for p in pairs if p[2] == k] for k in kinds}
    per_kind = {k: v for k, v in per_kind.items() if v}
    longest = max(len(v) for v in per_kind.values())
    pairs = [v[i % len(v)] for i in range(longest) for v in per_kind.values()]
    for i in range(count):
        name, place, kind = pairs[i % len(pairs)]
        specs.append(ScenarioSpec(name, kind, int(rng.integers(2**31)), place=place))
    return SplitPlan(tuple(specs), skipped)


# ---------------------------------------------------------------------------------------------
# Scene -> provisional scenario


def _signal(road_map: RoadMap, lane_id: str) -> TrafficLightLink:
    """The signal of a lane the scenario tracks as signalled."""
    link = road_map.lane(lane_id).traffic_light
    if link is None:
        raise RuntimeError(f"lane {lane_id}: tracked as signalled but has no traffic light")
    return link


def _choose_light_offsets(
    road_map: RoadMap,
    light_lanes: Sequence[str],
    wishes: Sequence[LightWish],
    config: GeneratorConfig,
    rng: np.random.Generator,
) -> dict[str, float]:
    """Cycle offset (s) per light group: random, or the best one for the template's wishes."""
    groups = sorted({_signal(road_map, lid).group_id for lid in light_lanes})
    offsets = {g: float(rng.uniform(0.0, road_map.lights[g].cycle)) for g in groups}
    t = np.arange(config.num_frames) * config.dt
    for wish in wishes:
        if wish.offset is not None:  # pinned by the template (an exact phase boundary)
            link = road_map.lane(wish.lane_id).traffic_light
            if link is not None:
                offsets[link.group_id] = wish.offset
            continue
        link = road_map.lane(wish.lane_id).traffic_light
        if link is None:
            continue
        group = road_map.lights[link.group_id]
        candidates = np.arange(0.0, group.cycle, 0.5)
        window = t[wish.start : wish.end]
        # States at (candidate offset, window time): a phase program shifted by the offset.
        states = group.link_states(window[None, :] - candidates[:, None], link.index)
        fit = np.isin(states, wish.states).mean(1)
        best = np.nonzero(fit >= fit.max() - 1e-9)[0]
        offsets[link.group_id] = -float(candidates[int(rng.choice(best))])
    return offsets


def _ego_state(reference: RouteReference, s: float, v: float, vehicle: VehicleParams) -> FloatArray:
    i = int(np.clip(np.searchsorted(reference.s, s), 1, len(reference.s) - 2))
    f = (s - reference.s[i - 1]) / max(reference.s[i] - reference.s[i - 1], 1e-9)
    xy = reference.xy[i - 1] + f * (reference.xy[i] - reference.xy[i - 1])
    yaw = float(reference.yaw[i])
    curvature = float(wrap_angle(reference.yaw[i + 1] - reference.yaw[i - 1])) / max(
        reference.s[i + 1] - reference.s[i - 1], 1e-6
    )
    steer = float(np.arctan(vehicle.wheelbase * curvature))
    return np.array(
        [xy[0], xy[1], yaw, v, 0.0, np.clip(steer, -vehicle.max_steer, vehicle.max_steer)]
    )


def assemble(
    spec: ScenarioSpec,
    scene: Scene,
    road_map: RoadMap,
    route: BusRoute,
    reference: RouteReference,
    config: GeneratorConfig,
    rng: np.random.Generator,
    vehicle: VehicleParams = BUS,
) -> Scenario:
    """A provisional scenario: initial states everywhere, scripted agents' full scripts."""
    t = config.num_frames
    crop = reference.crop(scene.ego_s - config.window_behind, scene.ego_s + config.window_ahead)
    # Signals the scenario tracks: the route's and those on any agent's path.
    light_lanes = [x for x in crop.stop_light_lane if x]
    for a in scene.agents:
        if a.path is not None:
            light_lanes += [
                lid for _, lid in a.path.connector_entries if road_map.lane(lid).traffic_light
            ]
    light_lanes = list(dict.fromkeys(light_lanes))
    offsets = _choose_light_offsets(road_map, light_lanes, scene.light_wishes, config, rng)
    times = np.arange(t) * config.dt
    light_states = np.zeros((len(light_lanes), t), dtype=np.int64)
    for row, lid in enumerate(light_lanes):
        link = _signal(road_map, lid)
        light_states[row] = road_map.lights[link.group_id].link_states(
            times + offsets[link.group_id], link.index
        )

    n = len(scene.agents)
    p = max([len(a.path.xy) for a in scene.agents if a.path is not None] + [2])
    k = max([len(a.path.connector_entries) for a in scene.agents if a.path is not None] + [1])
    kind = np.array([a.kind for a in scene.agents], dtype=np.int64)
    size = np.array([a.size for a in scene.agents], dtype=np.float64).reshape(n, 2)
    xy = np.zeros((n, t, 2))
    yaw = np.zeros((n, t))
    speed = np.zeros((n, t))
    valid = np.zeros((n, t), dtype=bool)
    path_xy = np.zeros((n, p, 2))
    path_len = np.zeros(n, dtype=np.int64)
    desired = np.zeros(n)
    reactive = np.zeros(n, dtype=bool)
    stop_s = np.full((n, k), np.nan)
    stop_light = np.full((n, k), -1, dtype=np.int64)
    yield_s = np.full(n, np.nan)
    for i, a in enumerate(scene.agents):
        if a.path is not None:
            pts = a.path.xy
            path_xy[i, : len(pts)] = pts
            path_xy[i, len(pts) :] = pts[-1]
            path_len[i] = len(pts)
            (x0,), (h0,) = path_pose(pts[None], np.array([len(pts)]), np.array([a.s0]))
            xy[i], yaw[i], speed[i], valid[i] = x0, h0, a.v0, True
            desired[i] = a.desired_speed
            reactive[i] = a.reactive
            j = 0
            for s_entry, lid in a.path.connector_entries:
                lane = road_map.lane(lid)
                if lane.traffic_light is not None:
                    stop_s[i, j] = s_entry - 0.3
                    stop_light[i, j] = light_lanes.index(lid)
                    j += 1
                if lane.turn == "left" and np.isnan(yield_s[i]) and s_entry > a.s0 + 1.0:
                    yield_s[i] = s_entry - 0.5
        else:
            xy[i], yaw[i] = a.script_xy, a.script_yaw
            speed[i], valid[i] = a.script_speed, a.script_valid
    ego0 = _ego_state(reference, scene.ego_s, scene.ego_speed, vehicle)
    return Scenario(
        id=spec.id,
        network=route.network,
        route=route.name,
        kind=spec.kind,
        place=spec.place,
        seed=spec.seed,
        ego_log=np.repeat(ego0[None], t, 0),
        agents=AgentTracks(
            ids=tuple(f"{a.role}-{i}" for i, a in enumerate(scene.agents)),
            kind=kind,
            size=size,
            xy=xy,
            yaw=yaw,
            speed=speed,
            valid=valid,
        ),
        behavior=AgentBehavior(
            path_xy=path_xy,
            path_len=path_len,
            desired_speed=desired,
            reactive=reactive,
            stop_s=stop_s,
            stop_light=stop_light,
            yield_s=yield_s,
        ),
        reference=crop,
        light_lane_ids=tuple(light_lanes),
        light_states=light_states,
        history_steps=config.history_steps,
        dt=config.dt,
    )


class HoldThenPlan(Planner):
    """Wraps a planner; scenario ``b`` stands still until frame ``hold_frames[b]``."""

    name = "hold-then-plan"

    def __init__(self, inner: Planner, hold_frames: np.ndarray, dt: float) -> None:
        super().__init__()
        self.inner, self.hold_frames, self.dt = inner, hold_frames, dt
        self.may_see_future = inner.may_see_future  # type: ignore[misc]

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        traj = self.inner.compute_trajectories(inputs)
        frame = round(inputs.time_s / self.dt)
        hold = self.hold_frames > frame
        if hold.any():
            traj = traj.copy()
            traj[hold] = inputs.ego[hold, None, :3]
        return traj


def place_cues(
    planner: Planner,
    sim: Simulator,
    scenarios: Sequence[Scenario],
    holds: Sequence[int],
    scenes: Sequence[Scene],
    dt: float,
    check_every: int = 5,
) -> list[Scene]:
    """The probe: ``planner`` drives ``scenarios`` (the cue-less ``scenes``, assembled) from
    frame 0 in the reactive simulator, batched; every ``check_every`` frames each scene's
    ``cue`` gets the ego states so far and either returns the final scene or None (drive on),
    and by frame ``cue_frames`` it must return one. Stops as soon as every cue is placed.

    The same steps as the final rollout, so a cue placed against this drive finds the bus
    where it will be up to the cue (the expert cannot see the future)."""
    driver = HoldThenPlan(planner, np.asarray(holds), dt)
    state = sim.reset(scenarios, reactive=True, start_frame=0)
    egos = [state.ego]
    finals: list[Scene | None] = [None] * len(scenes)
    last = max(sc.cue_frames for sc in scenes)
    for f in range(1, last + 1):
        inputs = sim.planner_input(state, with_future=driver.may_see_future)
        state = sim.step(state, driver.compute_trajectories(inputs))
        egos.append(state.ego)
        due = [
            j
            for j, sc in enumerate(scenes)
            if finals[j] is None and (f % check_every == 0 or f == sc.cue_frames)
        ]
        if not due:
            continue
        drive = np.stack(egos, 1)
        for j in due:
            cue = scenes[j].cue
            assert cue is not None
            finals[j] = cue(drive[j, : min(f, scenes[j].cue_frames) + 1])
            if finals[j] is None and f >= scenes[j].cue_frames:
                raise RuntimeError(f"scene {j}: its cue placed nothing by frame {f}")
        if all(x is not None for x in finals):
            break
    return [x for x in finals if x is not None]


def generate_scenarios(
    specs: Sequence[ScenarioSpec],
    *,
    planner: Planner | None = None,
    config: GeneratorConfig = GeneratorConfig(),
    batch_size: int = 64,
    progress: bool = False,
) -> list[Scenario]:
    """Build ``specs`` into scenarios whose log is the expert driving them (batched)."""
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.sim.simulator import Simulator

    planner = planner or ExpertPlanner()
    sim = Simulator()
    out: list[Scenario] = []
    chunks = [specs[i : i + batch_size] for i in range(0, len(specs), batch_size)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), desc="generating scenarios", unit="scenario")
    for chunk in chunks:
        provisional, holds, pending = [], [], []
        for spec in chunk:
            road_map, route, reference = route_world(spec.route)
            place = next((p for p in route.places if p.name == spec.place), None)
            if spec.kind != NOMINAL and place is None:
                raise ValueError(f"route {route.name!r} has no place {spec.place!r}")
            rng = np.random.default_rng(spec.seed)
            ctx = scene_context(
                (road_map, route, reference), place, sim.vehicle, config, spec.start_s
            )
            scene = TEMPLATES[spec.kind](ctx, rng)  # CueUnavailable: a place without its cue
            scene = trim_agents(ctx, scene)
            if scene.cue is None and not scene_holds_cue(spec.kind, scene):
                raise RuntimeError(f"scenario {spec.id}: the template placed no cue agent")
            rng_state = rng.bit_generator.state  # the final scene gets the same light offsets
            provisional.append(assemble(spec, scene, road_map, route, reference, config, rng))
            holds.append(scene.hold_frames)
            if scene.cue is not None:
                pending.append((len(provisional) - 1, spec, ctx, scene, rng_state))
        if pending:
            # The probe: the expert drives the cue-less scenes; each template then places its
            # cue against where the bus actually is.
            finals = place_cues(
                planner,
                sim,
                [provisional[p[0]] for p in pending],
                [holds[p[0]] for p in pending],
                [p[3] for p in pending],
                config.dt,
            )
            for (i, spec, ctx, _, rng_state), final in zip(pending, finals, strict=True):
                final = trim_agents(ctx, final)
                if not scene_holds_cue(spec.kind, final):  # a template bug, never a scene
                    raise RuntimeError(f"scenario {spec.id}: its cue placed no cue agent")
                rng = np.random.default_rng(spec.seed)
                rng.bit_generator.state = rng_state
                road_map, route, reference = route_world(spec.route)
                provisional[i] = assemble(spec, final, road_map, route, reference, config, rng)
                holds[i] = final.hold_frames
        # Same-length batches keep padding small; each chunk is one batched rollout.
        driver = HoldThenPlan(planner, np.asarray(holds), config.dt)
        result = sim.rollout(driver, provisional, reactive=True, start_frame=0)
        for b, sc in enumerate(provisional):
            a = sc.agents.num_agents
            agents = replace(
                sc.agents,
                xy=result.agent_xy[b, :a],
                yaw=result.agent_yaw[b, :a],
                speed=result.agent_speed[b, :a],
                valid=result.agent_valid[b, :a],
            )
            finished = replace(sc, ego_log=result.ego[b], agents=agents)
            finished.validate()
            out.append(finished)
        if bar is not None:
            bar.update(len(chunk))
    if bar is not None:
        bar.close()
    return out


__all__ = [
    "GeneratorConfig",
    "ScenarioSpec",
    "SkippedPlace",
    "SplitPlan",
    "generate_scenarios",
    "route_world",
    "skipped_places",
    "split_plan",
    "split_specs",
]
