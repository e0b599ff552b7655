"""Scenario data types: 15 s at 10 Hz with 2 s of history, frozen, shapes documented.

Time axis ``T = history_steps + 1 + horizon_steps`` (default 20 + 1 + 150 = 171 frames);
frame ``history_steps`` is "now" when the closed-loop run starts. ``A`` is the number of
agents (vehicles, pedestrians, bicycles, static objects), padded with ``valid = False``.

The log (``ego_log``, ``agents``) is what the expert ("human") and the traffic did when the
scenario was generated; closed-loop replays agents from it (non-reactive) or re-simulates them
with IDM from their initial state along ``behavior.path_xy`` (reactive).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl import DT
from dtccl.geometry import FloatArray
from dtccl.world.routes.types import SCENARIO_KINDS, RouteReference

AGENT_VEHICLE, AGENT_PEDESTRIAN, AGENT_BICYCLE, AGENT_STATIC = 0, 1, 2, 3
AGENT_KIND_NAMES = ("vehicle", "pedestrian", "bicycle", "static")

# Ego state channels (rear-axle reference point).
EGO_X, EGO_Y, EGO_YAW, EGO_V, EGO_A, EGO_STEER = range(6)
EGO_STATE_DIM = 6

HISTORY_STEPS = 20
HORIZON_STEPS = 150
# Agent paths are resampled at this uniform arc-length step (m) so that the batched simulator
# can interpolate them by index arithmetic instead of a search.
PATH_STEP = 0.5


@dataclass(frozen=True)
class AgentTracks:
    """Logged agent tracks.

    - ``xy (A, T, 2)``: box centre (m); ``yaw (A, T)`` (rad); ``speed (A, T)`` (m/s, along yaw)
    - ``valid (A, T)`` bool; ``size (A, 2)``: [length, width] (m); ``kind (A,)``: ``AGENT_*``
    - ``ids``: A stable agent ids
    """

    ids: tuple[str, ...]
    kind: np.ndarray
    size: FloatArray
    xy: FloatArray
    yaw: FloatArray
    speed: FloatArray
    valid: np.ndarray

    @property
    def num_agents(self) -> int:
        return len(self.ids)

    @property
    def velocity(self) -> FloatArray:
        """``(A, T, 2)`` velocity vectors."""
        return self.speed[..., None] * np.stack([np.cos(self.yaw), np.sin(self.yaw)], -1)

    def validate(self, num_frames: int) -> None:
        a = self.num_agents
        want = {
            "kind": (a,),
            "size": (a, 2),
            "xy": (a, num_frames, 2),
            "yaw": (a, num_frames),
            "speed": (a, num_frames),
            "valid": (a, num_frames),
        }
        for name, shape in want.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"agents.{name} has shape {got}, want {shape}")
        if np.any((self.kind < 0) | (self.kind >= len(AGENT_KIND_NAMES))):
            raise ValueError("agents.kind holds an unknown agent kind")
        if not np.all(np.isfinite(self.xy[self.valid])):
            raise ValueError("agents.xy holds non-finite values at valid frames")


@dataclass(frozen=True)
class AgentBehavior:
    """What the reactive (IDM) mode needs to re-simulate each agent.

    - ``path_xy (A, P, 2)``: the path each agent's box centre follows (lane centerlines
      joined), resampled every ``PATH_STEP`` m and padded by repeating the last point;
      ``path_len (A,)`` valid points per path (0 for agents without a path)
    - ``desired_speed (A,)`` (m/s); ``reactive (A,)``: True for IDM vehicles; pedestrians,
      static objects and scripted agents replay their log in both modes
    - ``stop_s (A, K)``: arc lengths along the path of signalled stop lines (NaN = none);
      ``stop_light (A, K)``: row of ``Scenario.light_states`` that governs each one (-1 = none)
    - ``yield_s (A,)``: arc length where the agent waits for a gap before crossing (NaN = none)
    """

    path_xy: FloatArray
    path_len: np.ndarray
    desired_speed: FloatArray
    reactive: np.ndarray
    stop_s: FloatArray
    stop_light: np.ndarray
    yield_s: FloatArray


@dataclass(frozen=True)
class Scenario:
    """One closed-loop scenario on route ``route`` of network ``network``.

    - ``ego_log (T, 6)``: the expert's drive, channels ``EGO_*`` (x, y, yaw, v, a, steer) at
      the rear axle; ``ego_log[history_steps]`` is the initial state of a closed-loop run
    - ``reference``: the route cropped around the scenario (route-absolute arc lengths)
    - ``light_lane_ids (L,)``: connector lanes whose signal the scenario tracks;
      ``light_states (L, T)``: their ``LIGHT_*`` state per frame
    - ``kind`` in ``SCENARIO_KINDS``, ``place``: the route place name ("" for nominal)
    """

    id: str
    network: str
    route: str
    kind: str
    place: str
    seed: int
    ego_log: FloatArray
    agents: AgentTracks
    behavior: AgentBehavior
    reference: RouteReference
    light_lane_ids: tuple[str, ...]
    light_states: np.ndarray
    history_steps: int = HISTORY_STEPS
    dt: float = DT

    @property
    def num_frames(self) -> int:
        return self.ego_log.shape[0]

    @property
    def horizon_steps(self) -> int:
        return self.num_frames - 1 - self.history_steps

    @property
    def tags(self) -> dict[str, str]:
        return {"kind": self.kind, "place": self.place, "route": self.route}

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field whose shape or value is wrong."""
        if self.kind not in SCENARIO_KINDS:
            raise ValueError(f"scenario {self.id!r}: unknown kind {self.kind!r}")
        t = self.num_frames
        if self.ego_log.ndim != 2 or self.ego_log.shape[1] != 6:
            raise ValueError(f"ego_log has shape {self.ego_log.shape}, want (T, 6)")
        if t < self.history_steps + 2:
            raise ValueError(f"ego_log has {t} frames, fewer than history_steps + 2")
        if not np.all(np.isfinite(self.ego_log)):
            raise ValueError("ego_log holds non-finite values")
        self.agents.validate(t)
        self.reference.validate()
        if self.light_states.shape != (len(self.light_lane_ids), t):
            raise ValueError(
                f"light_states has shape {self.light_states.shape}, "
                f"want ({len(self.light_lane_ids)}, {t})"
            )
        a = self.agents.num_agents
        b = self.behavior
        if b.path_xy.ndim != 3 or b.path_xy.shape[0] != a or b.path_xy.shape[2] != 2:
            raise ValueError(f"behavior.path_xy has shape {b.path_xy.shape}, want ({a}, P, 2)")
        for name in ("path_len", "desired_speed", "reactive", "yield_s"):
            if np.shape(getattr(b, name)) != (a,):
                raise ValueError(f"behavior.{name} has shape {np.shape(getattr(b, name))}")
        if b.stop_s.shape != b.stop_light.shape or b.stop_s.shape[:1] != (a,):
            raise ValueError("behavior.stop_s / stop_light must both be (A, K)")
