"""The stateless, batched closed-loop simulator.

``reset(scenarios) -> SimState``, ``step(state, trajectories) -> SimState`` and
``rollout(planner, scenarios)`` run many scenarios in lockstep with numpy. The simulator
object holds configuration only (vehicle, dynamics, tracker, IDM parameters); every bit of
changing state lives in the frozen ``SimState`` that ``step`` returns anew.

Per step (10 Hz), as in nuPlan: the planner returns an 80 x 0.1 s trajectory, the LQR
tracker turns it into (accel, steer rate), the kinematic bicycle moves the bus; agents either
replay their log (non-reactive) or drive with IDM along their paths (reactive); pedestrians
and static objects are always open loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.sim.agents import IDMParams, Obstacles, idm_step, path_pose
from dtccl.sim.batch import ScenarioBatch, batch_scenarios
from dtccl.sim.dynamics import KinematicBicycle
from dtccl.sim.errors import SimulationError
from dtccl.sim.planner_interface import Planner, PlannerInput
from dtccl.sim.tracker import LQRTracker
from dtccl.vehicle import BUS, VehicleParams, footprint_center
from dtccl.world.map.types import LIGHT_UNKNOWN
from dtccl.world.scenes.types import AGENT_BICYCLE, AGENT_VEHICLE, PATH_STEP, Scenario


@dataclass(frozen=True)
class SimState:
    """Everything that changes during a run, batched over ``B`` (``H`` = history frames).

    - ``frame``: index into the scenarios' time axis of "now"
    - ``ego (B, 6)``, ``ego_history (B, H + 1, 6)`` (last = now)
    - ``agent_xy (B, A, 2)``, ``agent_yaw``, ``agent_speed``, ``agent_valid (B, A)``,
      ``agent_s (B, A)`` arc length along the agent's path (reactive mode; 0 in log replay)
    - ``agent_history_xy (B, A, H + 1, 2)``, ``agent_history_yaw``, ``agent_history_valid``
    """

    batch: ScenarioBatch
    frame: int
    reactive: bool
    ego: FloatArray
    ego_history: FloatArray
    agent_xy: FloatArray
    agent_yaw: FloatArray
    agent_speed: FloatArray
    agent_valid: np.ndarray
    agent_s: FloatArray
    agent_history_xy: FloatArray
    agent_history_yaw: FloatArray
    agent_history_valid: np.ndarray

    @property
    def time_s(self) -> float:
        return self.frame * self.batch.dt

    @property
    def done(self) -> bool:
        return self.frame >= self.batch.num_frames - 1


@dataclass(frozen=True)
class RolloutResult:
    """A closed-loop run from frame ``start_frame`` to the end (``F`` = frames incl. start).

    ``ego (B, F, 6)``; ``agent_xy (B, A, F, 2)``, ``agent_yaw``, ``agent_speed``,
    ``agent_valid (B, A, F)``; ``plans (B, F - 1, 80, 3)`` when kept, else ``None``.
    """

    batch: ScenarioBatch
    start_frame: int
    ego: FloatArray
    agent_xy: FloatArray
    agent_yaw: FloatArray
    agent_speed: FloatArray
    agent_valid: np.ndarray
    plans: FloatArray | None = None


def _project_on_paths(batch: ScenarioBatch, xy: FloatArray) -> FloatArray:
    """Arc length ``(B, A)`` of each agent position ``(B, A, 2)`` projected on its path.

    Nearest path point, then refined along the local path direction, so a run restarted from
    a logged frame continues from the exact arc length rather than a 0.5 m grid point.
    """
    i = nearest_path_point(batch.path_xy, batch.path_len, xy)
    last = np.maximum(batch.path_len - 1, 1)
    best_s = i * PATH_STEP
    best_d = np.full(i.shape, np.inf)
    for shift in (-1, 0):  # the segments before and after the nearest point
        i0 = np.clip(i + shift, 0, last - 1)
        idx0 = np.repeat(i0[..., None, None], 2, -1)
        p0 = np.take_along_axis(batch.path_xy, idx0, 2)[..., 0, :]
        p1 = np.take_along_axis(batch.path_xy, idx0 + 1, 2)[..., 0, :]
        seg = p1 - p0
        t = np.sum((xy - p0) * seg, -1) / np.maximum(np.sum(seg * seg, -1), 1e-12)
        # Past the path's end the pose is extrapolated along the last segment: allow t > 1.
        t = np.clip(t, 0.0, np.where(i0 == last - 1, np.inf, 1.0))
        dist = np.linalg.norm(xy - (p0 + t[..., None] * seg), axis=-1)
        better = dist < best_d
        best_s = np.where(better, (i0 + t) * PATH_STEP, best_s)
        best_d = np.where(better, dist, best_d)
    s = best_s
    return np.maximum(s, 0.0)


def nearest_path_point(path_xy: FloatArray, path_len: np.ndarray, xy: FloatArray) -> np.ndarray:
    """Index ``(B, A)`` of the path point nearest to each position (0 for empty paths).

    Squared distances over each path's own points only, agent by agent in chunks that stay
    in the cache (the padded ``(B, A, P)`` tensor is mostly padding).
    """
    b, a = path_xy.shape[:2]
    out = np.zeros((b, a), dtype=np.int64)
    rb, ra = np.nonzero(path_len > 0)
    if not rb.size:
        return out
    # Agents sorted by path length, so each chunk only scans as far as its longest path.
    lens = path_len[rb, ra]
    order = np.argsort(lens, kind="stable")
    rb, ra, lens = rb[order], ra[order], lens[order]
    start = 0
    while start < rb.size:
        stop = min(start + 256, rb.size)
        width = int(lens[stop - 1])
        qb, qa = rb[start:stop], ra[start:stop]
        pts = path_xy[qb, qa, :width]  # (Q, W, 2)
        dx = pts[..., 0] - xy[qb, qa, 0][:, None]
        dy = pts[..., 1] - xy[qb, qa, 1][:, None]
        d2 = dx * dx + dy * dy
        d2[np.arange(width)[None, :] >= lens[start:stop, None]] = np.inf
        out[qb, qa] = np.argmin(d2, axis=-1)
        start = stop
    return out


@dataclass(frozen=True)
class Simulator:
    """Configuration of the closed loop; methods are pure functions of their arguments."""

    vehicle: VehicleParams = BUS
    idm: IDMParams = field(default_factory=IDMParams)
    ego_preview_s: tuple[float, ...] = (1.0, 2.0)  # s: predicted bus poses traffic yields to
    dynamics: KinematicBicycle = field(init=False, repr=False, compare=False)
    tracker: LQRTracker = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Built once from ``vehicle``; both are configuration, not state.
        object.__setattr__(self, "dynamics", KinematicBicycle(self.vehicle))
        object.__setattr__(self, "tracker", LQRTracker(self.vehicle))

    def reset(
        self,
        scenarios: Sequence[Scenario] | ScenarioBatch,
        *,
        reactive: bool = False,
        start_frame: int | None = None,
    ) -> SimState:
        """Initial state at ``start_frame`` (default: the scenarios' ``history_steps``)."""
        batch = scenarios if isinstance(scenarios, ScenarioBatch) else batch_scenarios(scenarios)
        f = batch.history_steps if start_frame is None else start_frame
        if not 0 <= f < batch.num_frames - 1:
            raise SimulationError(f"start_frame {f} outside [0, {batch.num_frames - 1})")
        h = batch.history_steps
        lo = max(0, f - h)
        pad = h - (f - lo)  # frames before the log starts: repeat the first one, invalid

        def window(x: np.ndarray, axis: int) -> np.ndarray:
            w = np.take(x, np.arange(lo, f + 1), axis=axis)
            if pad:
                first = np.take(w, [0], axis=axis)
                w = np.concatenate([np.repeat(first, pad, axis=axis), w], axis=axis)
            return w

        hist_valid = window(batch.log_valid, 2)
        if pad:
            hist_valid[:, :, :pad] = False
        xy = batch.log_xy[:, :, f]
        return SimState(
            batch=batch,
            frame=f,
            reactive=reactive,
            ego=batch.ego_log[:, f].copy(),
            ego_history=window(batch.ego_log, 1),
            agent_xy=xy.copy(),
            agent_yaw=batch.log_yaw[:, :, f].copy(),
            agent_speed=batch.log_speed[:, :, f].copy(),
            agent_valid=batch.log_valid[:, :, f].copy(),
            # Only reactive agents move along their paths (log replay never reads it).
            agent_s=_project_on_paths(batch, xy) if reactive else np.zeros(xy.shape[:2]),
            agent_history_xy=window(batch.log_xy, 2),
            agent_history_yaw=window(batch.log_yaw, 2),
            agent_history_valid=hist_valid,
        )

    def planner_input(self, state: SimState, *, with_future: bool = False) -> PlannerInput:
        """What a planner may see now (the future only when ``with_future``)."""
        b = state.batch
        rows = b.stop_light_route
        lights_now = b.light_states[:, :, state.frame]
        stop_state = np.where(
            rows >= 0,
            np.take_along_axis(lights_now, np.maximum(rows, 0), axis=1),
            LIGHT_UNKNOWN,
        )
        return PlannerInput(
            ego=state.ego,
            ego_history=state.ego_history,
            agent_xy=state.agent_xy,
            agent_yaw=state.agent_yaw,
            agent_speed=state.agent_speed,
            agent_valid=state.agent_valid,
            agent_size=b.agent_size,
            agent_kind=b.agent_kind,
            agent_history_xy=state.agent_history_xy,
            agent_history_yaw=state.agent_history_yaw,
            agent_history_valid=state.agent_history_valid,
            ref_xy=b.ref_xy,
            ref_yaw=b.ref_yaw,
            ref_s=b.ref_s,
            ref_speed_limit=b.ref_speed_limit,
            ref_left_clearance=b.ref_left_clearance,
            ref_right_clearance=b.ref_right_clearance,
            ref_valid=b.ref_valid,
            ref_guardrail_left=b.ref_guardrail_left,
            ref_guardrail_right=b.ref_guardrail_right,
            stop_s=b.stop_s_route,
            stop_state=stop_state,
            crosswalk_s=b.crosswalk_s,
            bus_stop_s=b.bus_stop_s,
            time_s=state.time_s,
            vehicle=self.vehicle,
            scenario_ids=b.scenario_ids,
            networks=tuple(sc.network for sc in b.scenarios),
            routes=tuple(sc.route for sc in b.scenarios),
            light_lane_ids=tuple(sc.light_lane_ids for sc in b.scenarios),
            light_state=lights_now,
            future=b if with_future else None,
        )

    def step(self, state: SimState, trajectories: FloatArray) -> SimState:
        """Advance every scenario by one frame, the ego tracking ``trajectories (B, 80, 3)``."""
        if state.done:
            raise SimulationError(f"scenarios are over: frame {state.frame} is the last")
        b = state.batch
        dt = b.dt
        actions = self.tracker.track(state.ego, trajectories, dt)
        ego = self.dynamics.forward(state.ego, actions, dt)
        nxt = state.frame + 1

        log_xy = b.log_xy[:, :, nxt]
        log_yaw = b.log_yaw[:, :, nxt]
        log_speed = b.log_speed[:, :, nxt]
        log_valid = b.log_valid[:, :, nxt]
        if state.reactive:
            xy, yaw, speed, valid, s = self._step_reactive(state, ego)
            use_idm = b.reactive
            xy = np.where(use_idm[..., None], xy, log_xy)
            yaw = np.where(use_idm, yaw, log_yaw)
            speed = np.where(use_idm, speed, log_speed)
            valid = np.where(use_idm, valid, log_valid)
        else:
            xy, yaw, speed, valid, s = log_xy, log_yaw, log_speed, log_valid, state.agent_s

        def roll(hist: np.ndarray, new: np.ndarray, axis: int) -> np.ndarray:
            """A new history: the oldest frame dropped, ``new`` appended (one copy)."""
            out = np.empty_like(hist, dtype=np.result_type(hist, new))
            lead: tuple[slice, ...] = (slice(None),) * axis
            out[(*lead, slice(0, -1))] = hist[(*lead, slice(1, None))]
            last: tuple[slice | int, ...] = (*lead, -1)
            out[last] = new
            return out

        return replace(
            state,
            frame=nxt,
            ego=ego,
            ego_history=roll(state.ego_history, ego, 1),
            agent_xy=xy,
            agent_yaw=yaw,
            agent_speed=speed,
            agent_valid=valid,
            agent_s=s,
            agent_history_xy=roll(state.agent_history_xy, xy, 2),
            agent_history_yaw=roll(state.agent_history_yaw, yaw, 2),
            agent_history_valid=roll(state.agent_history_valid, valid, 2),
        )

    def _step_reactive(
        self, state: SimState, ego_next: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, np.ndarray, FloatArray]:
        b = state.batch
        bs, a = state.agent_s.shape
        # Obstacles: all agents as they are now, plus the bus (its footprint centre).
        # Obstacles: all agents as they are now, plus the bus now and where it will be in
        # ``ego_preview_s`` seconds at constant velocity, so traffic gives way to a bus that is
        # about to enter its path (a merging or turning bus), as drivers do.
        ego_c, ego_yaw = footprint_center(state.ego, self.vehicle)
        heading = np.stack([np.cos(ego_yaw), np.sin(ego_yaw)], -1)
        ahead = np.asarray(self.ego_preview_s)[None, :, None] * state.ego[:, None, 3:4]
        bus_xy = np.concatenate([ego_c[:, None], ego_c[:, None] + ahead * heading[:, None]], 1)
        nb = bus_xy.shape[1]
        is_vehicle = np.isin(b.agent_kind, (AGENT_VEHICLE, AGENT_BICYCLE))
        obs = Obstacles(
            xy=np.concatenate([state.agent_xy, bus_xy], 1),
            yaw=np.concatenate([state.agent_yaw, np.repeat(ego_yaw[:, None], nb, 1)], 1),
            speed=np.concatenate([state.agent_speed, np.repeat(state.ego[:, 3:4], nb, 1)], 1),
            length=np.concatenate(
                [b.agent_size[..., 0], np.full((bs, nb), self.vehicle.length)], 1
            ),
            width=np.concatenate([b.agent_size[..., 1], np.full((bs, nb), self.vehicle.width)], 1),
            valid=np.concatenate([state.agent_valid, np.ones((bs, nb), bool)], 1),
            is_vehicle=np.concatenate([is_vehicle, np.ones((bs, nb), bool)], 1),
        )
        lights_now = b.light_states[:, :, state.frame]  # (B, L)
        rows = np.maximum(b.stop_light, 0).reshape(bs, -1)
        stop_state = np.take_along_axis(lights_now, rows, axis=1).reshape(b.stop_light.shape)
        stop_state = np.where(b.stop_light >= 0, stop_state, LIGHT_UNKNOWN)
        active = b.reactive & state.agent_valid
        s, v, _ = idm_step(
            s=state.agent_s,
            v=state.agent_speed,
            active=active,
            path_xy=b.path_xy,
            path_len=b.path_len,
            desired_speed=b.desired_speed,
            length=b.agent_size[..., 0],
            width=b.agent_size[..., 1],
            stop_s=b.stop_s,
            stop_state=stop_state,
            yield_s=b.yield_s,
            obstacles=obs,
            self_index=np.broadcast_to(np.arange(a), (bs, a)),
            dt=b.dt,
            params=self.idm,
        )
        xy, yaw = path_pose(b.path_xy, b.path_len, s)
        # An agent that reaches the end of its path leaves the scene.
        end = (b.path_len - 1) * PATH_STEP
        valid = state.agent_valid & (s < end - 0.5)
        xy = np.where(active[..., None], xy, state.agent_xy)
        yaw = np.where(active, yaw, state.agent_yaw)
        return xy, yaw, v, valid, s

    def rollout(
        self,
        planner: Planner,
        scenarios: Sequence[Scenario] | ScenarioBatch,
        *,
        reactive: bool = False,
        start_frame: int | None = None,
        keep_plans: bool = False,
        progress: bool = False,
        desc: str = "closed loop",
    ) -> RolloutResult:
        """Run ``planner`` in closed loop from ``start_frame`` to the scenarios' last frame."""
        state = self.reset(scenarios, reactive=reactive, start_frame=start_frame)
        start = state.frame
        ego, axy, ayaw, aspd, aval = (
            [state.ego],
            [state.agent_xy],
            [state.agent_yaw],
            [state.agent_speed],
            [state.agent_valid],
        )
        plans = []
        steps = range(state.batch.num_frames - 1 - start)
        if progress:
            from tqdm import tqdm

            steps = tqdm(steps, desc=desc, unit="step", leave=False)
        for _ in steps:
            inputs = self.planner_input(state, with_future=planner.may_see_future)
            traj = planner.compute_trajectories(inputs)
            if keep_plans:
                plans.append(traj)
            state = self.step(state, traj)
            ego.append(state.ego)
            axy.append(state.agent_xy)
            ayaw.append(state.agent_yaw)
            aspd.append(state.agent_speed)
            aval.append(state.agent_valid)
        return RolloutResult(
            batch=state.batch,
            start_frame=start,
            ego=np.stack(ego, 1),
            agent_xy=np.stack(axy, 2),
            agent_yaw=np.stack(ayaw, 2),
            agent_speed=np.stack(aspd, 2),
            agent_valid=np.stack(aval, 2),
            plans=np.stack(plans, 1) if keep_plans else None,
        )
