"""Negative operators: variants on the unsafe side of the decision boundary (contrastive only).

The anchor's plan lost its causal validity in a negative. Each operator either makes the
anchor's own plan unsafe, which the safety checker must confirm, or removes the cue that the
anchor's plan answers; the expert's own plan in the negative scene is then the action the
scene asks for (its label, where the checker passes it), and a negative whose expert plan
equals the anchor's label is marked as not distinct (lead removal far behind a free road,
say, asks for the same action):

1. ``lead_insertion``: a slow (``speed_fraction`` × the bus's speed, PLUTO's U(0, 0.8)) or
   braking vehicle placed on the bus's path, so far ahead that the anchor's plan runs into
   it within the checker's horizon, at a drawn time ``hit_time_s``: confirmed when the
   checker finds the anchor's plan colliding. Its track is scripted (constant speed, or
   braking to a stand from now on) along the bus's own path, history included.
2. ``lead_removal``: the lead vehicle is gone (the cue: something to follow or stop for).
3. ``interactive_dropout``: every interactive / priority agent is gone, the lead included.
4. ``ego_perturbation``: a large ``(δx, δy, δψ, δv)`` (magnitudes in ``[large_min,
   large_max]``, random signs), grown by ``growth`` per retry until the anchor's plan,
   carried rigidly to the perturbed state, collides or leaves the drivable area
   (``max_tries``): the bus pushed into a state the anchor's answer does not save.
5. ``light_inversion``: the bus approaches or waits at a red light with no lead between it
   and the line, and its plan stops before the line; the red turns green (PLUTO's
   traffic-light inversion, the paper's case 1): the stop loses its reason.

Pure: every draw comes from the generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from dtccl.geometry import FloatArray
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput
from dtccl.vehicle import VehicleParams
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED
from dtccl.world.scenes.types import AGENT_VEHICLE, EGO_V, Scenario
from services.augment.scenes import append_agent, invert_light, perturb_ego, select_agents

LEAD_INSERTION = "lead_insertion"
LEAD_REMOVAL = "lead_removal"
INTERACTIVE_DROPOUT = "interactive_dropout"
EGO_PERTURBATION = "ego_perturbation"
LIGHT_INVERSION = "light_inversion"
NEGATIVE_OPERATORS = (
    LEAD_INSERTION,
    LEAD_REMOVAL,
    INTERACTIVE_DROPOUT,
    EGO_PERTURBATION,
    LIGHT_INVERSION,
)
INSERTED_ID = "inserted-lead"


@dataclass(frozen=True)
class NegativeConfig:
    """Negative operators, in rotation order, and their parameters (SI units)."""

    operators: tuple[str, ...] = NEGATIVE_OPERATORS
    speed_fraction: tuple[float, float] = (0.0, 0.8)  # PLUTO's leading-agent insertion
    braking_probability: float = 0.5
    braking_decel: tuple[float, float] = (1.5, 3.0)  # m/s²
    hit_time_s: tuple[float, float] = (1.0, 2.5)  # within the checker's horizon
    insert_size: tuple[float, float] = (4.6, 1.9)  # m: a car
    insert_min_gap: float = 3.0  # m between the front bumper and the inserted car now
    insert_overlap: float = 0.5  # m the plan's front runs into it at the hit time
    min_speed: float = 2.0  # m/s: a bus slower than this cannot be made to run into a car
    # Above the positives' ranges on every axis (PositiveConfig.perturbation: 1 m, 0.4 m,
    # 0.08 rad, 1 m/s; AugmentConfig checks it): a perturbation is safe-and-small or
    # large-and-unsafe, never both (the ranges overlapped in δx and δv before).
    large_min: tuple[float, float, float, float] = (1.5, 1.2, 0.12, 1.5)
    large_max: tuple[float, float, float, float] = (3.0, 2.0, 0.25, 2.5)
    growth: float = 1.5
    max_tries: int = 4
    light_range: float = 60.0  # m from the front bumper to the red stop line
    # m: a negative whose expert plan stays this close to the anchor's label over the
    # interaction horizon asks for the anchor's own action: not a negative of that action
    # (``Variant`` keeps it, ``TripletBatch.negative_distinct`` marks it False).
    same_action_tolerance: float = 0.5

    def __post_init__(self) -> None:
        if not self.operators or len(set(self.operators)) != len(self.operators):
            raise ValueError(f"NegativeConfig.operators must be distinct, got {self.operators}")
        unknown = set(self.operators) - set(NEGATIVE_OPERATORS)
        if unknown:
            raise ValueError(
                f"NegativeConfig.operators: unknown {sorted(unknown)}; known {NEGATIVE_OPERATORS}"
            )
        for name in ("speed_fraction", "braking_decel", "hit_time_s"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"NegativeConfig.{name} must be (lo, hi), 0 <= lo <= hi")
        if not 0 <= self.braking_probability <= 1:
            raise ValueError("NegativeConfig.braking_probability must be in [0, 1]")
        if len(self.large_min) != 4 or len(self.large_max) != 4:
            raise ValueError("NegativeConfig.large_min / large_max need 4 values (x, y, yaw, v)")
        if any(not 0 <= lo <= hi for lo, hi in zip(self.large_min, self.large_max, strict=True)):
            raise ValueError("NegativeConfig.large_min must be <= large_max, both >= 0")
        if self.growth < 1:
            raise ValueError(f"NegativeConfig.growth must be >= 1, got {self.growth}")
        if self.max_tries < 1:
            raise ValueError(f"NegativeConfig.max_tries must be >= 1, got {self.max_tries}")
        for name in (
            "insert_min_gap",
            "insert_overlap",
            "min_speed",
            "light_range",
            "same_action_tolerance",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"NegativeConfig.{name} must be >= 0")
        if min(self.insert_size) <= 0:
            raise ValueError("NegativeConfig.insert_size must be positive")


@dataclass(frozen=True)
class NegativeDraws:
    """Everything random about one frame's negative, drawn at once (so a retry or another
    operator never shifts the stream): insertion ``fraction``, ``braking``, ``decel``,
    ``hit_u`` (the hit time's place in its range) and the large perturbation's ``large_u
    (4,)`` magnitudes in [0, 1] and ``signs (4,)``."""

    fraction: float
    braking: bool
    decel: float
    hit_u: float
    large_u: FloatArray
    signs: FloatArray


def draw(rng: np.random.Generator, config: NegativeConfig) -> NegativeDraws:
    u = rng.random(8)
    signs = np.where(rng.random(4) < 0.5, -1.0, 1.0)
    lo, hi = config.speed_fraction
    dlo, dhi = config.braking_decel
    return NegativeDraws(
        fraction=float(lo + u[0] * (hi - lo)),
        braking=bool(u[1] < config.braking_probability),
        decel=float(dlo + u[2] * (dhi - dlo)),
        hit_u=float(u[3]),
        large_u=u[4:8],
        signs=signs,
    )


# ---------------------------------------------------------------------------------------------
# Lead insertion


def _path(anchor: Scenario, plan: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The bus's path: its history then the plan, as points ``(N, 2)``, arc lengths ``(N,)``
    with 0 at the ego now, and the plan's arc length ``(81,)`` at its steps 0..80."""
    h = anchor.history_steps
    pts = np.concatenate([anchor.ego_log[: h + 1, :2], np.asarray(plan)[:, :2]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s -= s[h]
    # Repeated points (a standing bus) would make the arc length non-increasing.
    keep = np.r_[True, seg > 1e-6]
    return pts[keep], s[keep], s[h:].copy()


def _along(points: FloatArray, s: FloatArray, query: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points ``(Q, 2)`` and headings ``(Q,)`` at arc lengths ``query`` on a polyline,
    extended straight past both ends."""
    if len(s) < 2:
        raise ValueError("path needs two distinct points")
    i = np.clip(np.searchsorted(s, query) - 1, 0, len(s) - 2)
    seg = points[i + 1] - points[i]
    length = s[i + 1] - s[i]
    t = (query - s[i]) / length
    xy = points[i] + t[:, None] * seg
    return xy, np.arctan2(seg[:, 1], seg[:, 0])


def insertion_track(
    anchor: Scenario,
    plan: FloatArray,
    draws: NegativeDraws,
    config: NegativeConfig,
    vehicle: VehicleParams,
    horizon_s: float,
    lead_gap: float,
) -> tuple[FloatArray, FloatArray, FloatArray, dict[str, float]] | None:
    """Track ``xy (T, 2)``, ``yaw (T,)``, ``speed (T,)`` of a car inserted ahead of the bus
    that the anchor's ``plan (80, 3)`` runs into within ``horizon_s``, and its parameters;
    ``None`` when no such place exists (the bus too slow, its plan stopping short, or a real
    lead, ``lead_gap`` m ahead, in the way)."""
    h, dt = anchor.history_steps, anchor.dt
    v_ego = float(anchor.ego_log[h, EGO_V])
    if v_ego < config.min_speed:
        return None
    length = config.insert_size[0]
    v_a = draws.fraction * v_ego
    decel = draws.decel if draws.braking else 0.0
    t = dt * np.arange(-h, anchor.num_frames - h)  # frame times relative to now

    def travelled(time: npt.ArrayLike) -> FloatArray:
        tt = np.asarray(time, dtype=np.float64)
        if decel <= 0:
            return v_a * tt
        stop = v_a / decel
        tb = np.clip(tt, 0.0, stop)
        return np.where(tt <= 0, v_a * tt, v_a * tb - 0.5 * decel * tb * tb)

    points, s, s_plan = _path(anchor, plan)
    front0 = vehicle.front_offset
    lo, hi = config.hit_time_s
    hi = min(hi, horizon_s - 0.2)
    if hi < lo:
        return None
    # The drawn hit time first, then later ones: the first where the car fits ahead now.
    candidates = np.concatenate([[lo + draws.hit_u * (hi - lo)], np.arange(lo, hi + 1e-9, 0.1)])
    for t_hit in candidates:
        k = min(round(t_hit / dt), len(s_plan) - 1)
        front = s_plan[k] + front0
        centre0 = front - float(travelled(t_hit)) + 0.5 * length - config.insert_overlap
        rear0 = centre0 - 0.5 * length
        if rear0 - front0 >= config.insert_min_gap and rear0 - front0 < lead_gap - length:
            break
    else:
        return None
    xy, yaw = _along(points, s, centre0 + travelled(t))
    speed = np.gradient(travelled(t), dt)
    params = {
        "speed": round(v_a, 3),
        "decel": round(decel, 3),
        "gap_m": round(float(rear0 - front0), 3),
        "hit_time_s": round(float(t_hit), 3),
    }
    return xy, yaw, np.maximum(speed, 0.0), params


def inserted(
    anchor: Scenario, track: tuple[FloatArray, FloatArray, FloatArray], config: NegativeConfig
) -> Scenario:
    xy, yaw, speed = track
    return append_agent(anchor, INSERTED_ID, AGENT_VEHICLE, config.insert_size, xy, yaw, speed)


# ---------------------------------------------------------------------------------------------
# Removals


def removed(anchor: Scenario, drop: np.ndarray) -> Scenario:
    """The anchor scene without the agents in ``drop (A,)``."""
    return select_agents(anchor, ~np.asarray(drop, dtype=bool))


# ---------------------------------------------------------------------------------------------
# Large ego perturbation


def large_perturbation(draws: NegativeDraws, config: NegativeConfig, attempt: int) -> FloatArray:
    """``(δx, δy, δψ, δv)`` of try ``attempt`` (0-based), grown per retry."""
    lo, hi = np.asarray(config.large_min), np.asarray(config.large_max)
    return draws.signs * (lo + draws.large_u * (hi - lo)) * config.growth**attempt


def perturbed(anchor: Scenario, delta: FloatArray) -> Scenario:
    return perturb_ego(anchor, delta)


# ---------------------------------------------------------------------------------------------
# Traffic-light inversion


def red_stops(
    inputs: PlannerInput,
    stop_light_rows: np.ndarray,
    frame: RouteFrame,
    plans: FloatArray,
    lead_gap: FloatArray,
    config: NegativeConfig,
) -> tuple[np.ndarray, FloatArray]:
    """Per scene ``(B,)``: the light row (into ``light_states``; -1: none) of a red stop line
    the bus approaches or waits at, within ``light_range`` of its front bumper, that its
    ``plans (B, 80, 3)`` stop before, with no lead in between; and that line's gap (m)."""
    b = inputs.batch_size
    stop_s = np.asarray(inputs.stop_s, dtype=np.float64).reshape(b, -1)
    state = np.asarray(inputs.stop_state).reshape(b, -1)
    rows = np.asarray(stop_light_rows).reshape(b, -1)
    ego = np.asarray(inputs.ego, dtype=np.float64)
    s_ego, _ = frame.project_ego(ego)
    front = s_ego + inputs.vehicle.front_offset
    path = np.concatenate([ego[:, None, :2], np.asarray(plans)[:, :, :2]], 1)
    reach = np.linalg.norm(np.diff(path, axis=1), axis=-1).sum(1)  # plan length (m)
    gap = stop_s - front[:, None]
    ok = (state == LIGHT_RED) & np.isfinite(stop_s) & (rows >= 0)
    ok &= (gap > -0.5) & (gap <= config.light_range)
    ok &= (reach[:, None] <= gap + 0.5) & (lead_gap[:, None] > gap)
    gap = np.where(ok, gap, np.inf)
    best = np.argmin(gap, axis=1)
    found = np.isfinite(gap[np.arange(b), best])
    return np.where(found, rows[np.arange(b), best], -1), np.where(
        found, gap[np.arange(b), best], np.inf
    )


def light_inverted(anchor: Scenario, row: int) -> Scenario:
    """The anchor scene with light ``row``'s red turned green over the whole crop."""
    return invert_light(anchor, row, LIGHT_RED, LIGHT_GREEN)


__all__ = [
    "EGO_PERTURBATION",
    "INSERTED_ID",
    "INTERACTIVE_DROPOUT",
    "LEAD_INSERTION",
    "LEAD_REMOVAL",
    "LIGHT_INVERSION",
    "NEGATIVE_OPERATORS",
    "NegativeConfig",
    "NegativeDraws",
    "draw",
    "inserted",
    "insertion_track",
    "large_perturbation",
    "light_inverted",
    "perturbed",
    "red_stops",
    "removed",
]
