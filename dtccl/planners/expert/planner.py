"""The expert planner: ``plan_expert`` runs the stages (see the package docstring) and
returns the whole decision (``ExpertPlan``); ``ExpertPlanner`` is the ``Planner``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray, wrap_angle
from dtccl.planners.expert.agents import agents_in_frame
from dtccl.planners.expert.config import ExpertConfig
from dtccl.planners.expert.frame import route_frame
from dtccl.planners.expert.obstacles import build_obstacles
from dtccl.planners.expert.paths import build_paths
from dtccl.planners.expert.proposals import chosen_profile, simulate_proposals
from dtccl.planners.expert.score import choose, score_proposals
from dtccl.planners.route_frame import uniform_interp_many
from dtccl.sim.planner_interface import Planner, PlannerInput


@dataclass(frozen=True)
class ExpertPlan:
    """What ``plan_expert`` decided, batched over ``B`` (``Q`` = proposals, path-major).

    - ``poses (B, 80, 3)``: rear-axle ``[x, y, yaw]`` at ``t + 0.1 k``, ``k = 1..80``
    - ``speed (B, 81)``, ``accel (B, 81)``: the chosen profile, index 0 = now
    - ``chosen (B,)`` proposal index (``path * F + f`` with ``F`` = speed fractions, plus one
      for the emergency stop); ``offset (B,)`` its lateral offset (m) and ``fraction (B,)``
      its speed fraction (0 = the emergency stop)
    - ``scores (B, Q)``; ``multiplier (B, Q)``; ``progress (B, Q)`` (m in the scoring horizon)
    - ``terms``: each scoring term ``(B, Q)`` by name (``no_collision``, ``drivable``,
      ``offset_feasible``, ``progress``, ``ttc``, ``speed_limit``, ``comfort``, ``clearance``)
    - ``s0, d0 (B,)``: the ego's route arc length and lateral offset
    - ``stop_light``, ``stop_crosswalk (B,)``: a light / crosswalk stop was active
    - ``yielding (B, P)``: some crossing agent made that path yield; ``yield_agent (B, P)``
      the agent index whose conflict zone is nearest (-1 if none)
    """

    poses: FloatArray
    speed: FloatArray
    accel: FloatArray
    chosen: np.ndarray
    offset: FloatArray
    fraction: FloatArray
    scores: FloatArray
    multiplier: FloatArray
    progress: FloatArray
    terms: dict[str, FloatArray]
    s0: FloatArray
    d0: FloatArray
    stop_light: np.ndarray
    stop_crosswalk: np.ndarray
    yielding: np.ndarray
    yield_agent: np.ndarray


def plan_expert(inputs: PlannerInput, config: ExpertConfig | None = None) -> ExpertPlan:
    """Plan all ``B`` scenarios of ``inputs``; see ``dtccl.planners.expert`` for the method."""
    cfg = config or ExpertConfig()
    vehicle = inputs.vehicle
    ego = np.asarray(inputs.ego, dtype=np.float64)
    ego = np.where(np.isfinite(ego), ego, 0.0)
    b = ego.shape[0]
    frame = route_frame(inputs, ego)
    s0, d0 = frame.project_ego(ego)
    paths = build_paths(frame, ego, s0, d0, vehicle, cfg, True)
    ag = agents_in_frame(inputs, frame, s0, cfg)
    obs = build_obstacles(inputs, frame, s0, paths, ag, vehicle, cfg)
    props = simulate_proposals(ego, paths, obs, vehicle, cfg)
    score, mult, progress, fallback, terms = score_proposals(
        inputs, frame, s0, paths, ag, props.sigma, props.v, props.a, vehicle, cfg
    )
    flat_score = score.reshape(b, -1)
    best = choose(flat_score, fallback, cfg)
    sig, spd, acc = chosen_profile(props, best, cfg)

    rows = np.arange(b)
    f_count = len(props.fractions)
    p_idx = best // f_count
    f_idx = best % f_count
    px, py, pyaw = uniform_interp_many(
        (paths.x[rows, p_idx], paths.y[rows, p_idx], paths.yaw[rows, p_idx]),
        cfg.path_ds,
        sig[:, 1:],
    )
    poses = np.stack([px, py, wrap_angle(pyaw)], -1)
    return ExpertPlan(
        poses=poses,
        speed=spd,
        accel=acc,
        chosen=best,
        offset=np.asarray(cfg.lateral_offsets, dtype=np.float64)[p_idx],
        fraction=props.fractions[f_idx],
        scores=flat_score,
        multiplier=mult.reshape(b, -1),
        progress=progress.reshape(b, -1),
        terms={k: np.broadcast_to(v, score.shape).reshape(b, -1) for k, v in terms.items()},
        s0=s0,
        d0=d0,
        stop_light=obs.stop_light,
        stop_crosswalk=obs.stop_crosswalk,
        yielding=obs.yielding,
        yield_agent=obs.yield_agent,
    )


class ExpertPlanner(Planner):
    """The "human driver": PDM-Closed style proposals and scoring, adapted to a 12 m bus."""

    name = "expert"
    may_see_future = False

    def __init__(self, config: ExpertConfig | None = None) -> None:
        super().__init__()
        self.config = config or ExpertConfig()

    def plan(self, inputs: PlannerInput) -> ExpertPlan:
        """The full decision (poses, chosen proposal, scores) for ``inputs``."""
        return plan_expert(inputs, self.config)

    def compute_planner_trajectories(self, inputs: PlannerInput) -> FloatArray:
        return plan_expert(inputs, self.config).poses
