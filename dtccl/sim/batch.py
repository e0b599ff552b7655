"""Pad many scenarios into one batch of arrays, so the simulator runs them together.

``B`` scenarios, padded to the largest agent count ``A``, path length ``P``, reference length
``N``, light count ``L`` and stop / crosswalk counts. Every padded value carries a mask
(``*_valid``) or a NaN / -1 sentinel documented on the field.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.sim.errors import SimulationError
from dtccl.world.map.types import LIGHT_UNKNOWN
from dtccl.world.scenes.types import AGENT_STATIC, PATH_STEP, Scenario


@dataclass(frozen=True)
class ScenarioBatch:
    """Static, padded arrays of ``B`` scenarios sharing ``T`` frames and ``history_steps``.

    Log (what happened when the scenario was generated):
    - ``ego_log (B, T, 6)``; ``log_xy (B, A, T, 2)``, ``log_yaw``, ``log_speed``,
      ``log_valid (B, A, T)``; ``agent_kind (B, A)`` (padding: ``AGENT_STATIC``),
      ``agent_size (B, A, 2)``, ``agent_present (B, A)`` (False on padding)
    Reactive behaviour:
    - ``path_xy (B, A, P, 2)`` uniform ``PATH_STEP`` spacing (built on first use: only
      reactive runs read it), ``path_len (B, A)`` points,
      ``desired_speed (B, A)``, ``reactive (B, A)``, ``stop_s (B, A, K)`` (NaN pad),
      ``stop_light (B, A, K)`` (-1 pad), ``yield_s (B, A)`` (NaN = none)
    Lights: ``light_states (B, L, T)`` (``LIGHT_UNKNOWN`` pad)
    Route reference (``ref_valid (B, N)``; padding repeats the last sample):
    - ``ref_xy (B, N, 2)``, ``ref_yaw``, ``ref_s``, ``ref_speed_limit``,
      ``ref_left_clearance``, ``ref_right_clearance``, ``ref_guardrail_left`` /
      ``ref_guardrail_right`` (bool: that side's limit is a guardrail)
    - ``stop_s_route (B, K2)`` (NaN pad), ``stop_light_route (B, K2)`` row into light_states
      (-1 = unsignalled or pad); ``crosswalk_s (B, C, 2)``, ``bus_stop_s (B, S, 2)`` (NaN pad)
    """

    scenarios: tuple[Scenario, ...]
    history_steps: int
    num_frames: int
    dt: float
    ego_log: FloatArray
    agent_kind: np.ndarray
    agent_size: FloatArray
    agent_present: np.ndarray
    log_xy: FloatArray
    log_yaw: FloatArray
    log_speed: FloatArray
    log_valid: np.ndarray
    path_len: np.ndarray
    desired_speed: FloatArray
    reactive: np.ndarray
    stop_s: FloatArray
    stop_light: np.ndarray
    yield_s: FloatArray
    light_states: np.ndarray
    ref_xy: FloatArray
    ref_yaw: FloatArray
    ref_s: FloatArray
    ref_speed_limit: FloatArray
    ref_left_clearance: FloatArray
    ref_right_clearance: FloatArray
    ref_guardrail_left: np.ndarray
    ref_guardrail_right: np.ndarray
    ref_valid: np.ndarray
    stop_s_route: FloatArray
    stop_light_route: np.ndarray
    crosswalk_s: FloatArray
    bus_stop_s: FloatArray

    @cached_property
    def path_xy(self) -> FloatArray:
        """``(B, A, P, 2)``: each agent's path, padded by repeating its last point (an agent
        "parks" at its end); ``P`` the longest path (at least 2 points)."""
        be = [s.behavior for s in self.scenarios]
        p = max(2, max(b.path_xy.shape[1] for b in be))
        path_xy = np.zeros((len(be), self.agent_kind.shape[1], p, 2))
        for i, b in enumerate(be):
            if b.path_xy.shape[0]:
                path_xy[i, : b.path_xy.shape[0], : b.path_xy.shape[1]] = b.path_xy
                path_xy[i, : b.path_xy.shape[0], b.path_xy.shape[1] :] = b.path_xy[:, -1:]
        return path_xy

    @property
    def batch_size(self) -> int:
        return len(self.scenarios)

    @property
    def scenario_ids(self) -> tuple[str, ...]:
        return tuple(s.id for s in self.scenarios)


def _pad(arrays: Sequence[np.ndarray], axis_sizes: Sequence[int], fill: object) -> np.ndarray:
    """Stack arrays of equal rank, padding each leading axis up to ``axis_sizes``."""
    first = np.asarray(arrays[0])
    out = np.full((len(arrays), *axis_sizes), fill, dtype=first.dtype)
    for i, arr in enumerate(arrays):
        arr = np.asarray(arr)
        index: tuple[int | slice, ...] = (i, *(slice(0, n) for n in arr.shape))
        out[index] = arr
    return out


def _pad_edge(arrays: Sequence[np.ndarray], length: int) -> np.ndarray:
    """Stack arrays ``(n_i, ...)`` to ``(B, length, ...)`` repeating each one's last row."""
    out = []
    for arr in arrays:
        arr = np.asarray(arr)
        if len(arr) < length:
            arr = np.concatenate([arr, np.repeat(arr[-1:], length - len(arr), axis=0)])
        out.append(arr)
    return np.stack(out)


def batch_scenarios(scenarios: Sequence[Scenario]) -> ScenarioBatch:
    """Pad and stack ``scenarios`` (all with the same frame count and history)."""
    if not scenarios:
        raise SimulationError("batch_scenarios needs at least one scenario")
    t = scenarios[0].num_frames
    h = scenarios[0].history_steps
    for s in scenarios:
        if s.num_frames != t or s.history_steps != h:
            raise SimulationError(
                f"scenario {s.id!r} has {s.num_frames} frames / {s.history_steps} history; "
                f"the batch has {t} / {h}"
            )
    a = max(1, max(s.agents.num_agents for s in scenarios))
    k = max(1, max(s.behavior.stop_s.shape[1] for s in scenarios))
    n = max(len(s.reference.s) for s in scenarios)
    lights = max(1, max(len(s.light_lane_ids) for s in scenarios))
    k2 = max(1, max(len(s.reference.stop_s) for s in scenarios))
    c = max(1, max(len(s.reference.crosswalk_s) for s in scenarios))
    nb = max(1, max(len(s.reference.bus_stop_s) for s in scenarios))

    ag = [s.agents for s in scenarios]
    be = [s.behavior for s in scenarios]
    refs = [s.reference for s in scenarios]
    present = _pad([np.ones(x.num_agents, bool) for x in ag], (a,), False)

    stop_light_route = []
    for s in scenarios:
        rows = [
            s.light_lane_ids.index(x) if x in s.light_lane_ids else -1
            for x in s.reference.stop_light_lane
        ]
        stop_light_route.append(np.asarray(rows, dtype=np.int64))

    return ScenarioBatch(
        scenarios=tuple(scenarios),
        history_steps=h,
        num_frames=t,
        dt=scenarios[0].dt,
        ego_log=np.stack([s.ego_log for s in scenarios]),
        agent_kind=_pad([x.kind for x in ag], (a,), AGENT_STATIC),
        agent_size=_pad([x.size.reshape(-1, 2) for x in ag], (a, 2), 0.0),
        agent_present=present,
        log_xy=_pad([x.xy.reshape(-1, t, 2) for x in ag], (a, t, 2), 0.0),
        log_yaw=_pad([x.yaw.reshape(-1, t) for x in ag], (a, t), 0.0),
        log_speed=_pad([x.speed.reshape(-1, t) for x in ag], (a, t), 0.0),
        log_valid=_pad([x.valid.reshape(-1, t) for x in ag], (a, t), False),
        path_len=_pad([b.path_len for b in be], (a,), 0),
        desired_speed=_pad([b.desired_speed for b in be], (a,), 0.0),
        reactive=_pad([b.reactive for b in be], (a,), False),
        stop_s=_pad([b.stop_s.reshape(len(b.path_len), -1) for b in be], (a, k), np.nan),
        stop_light=_pad([b.stop_light.reshape(len(b.path_len), -1) for b in be], (a, k), -1),
        yield_s=_pad([b.yield_s for b in be], (a,), np.nan),
        light_states=_pad(
            [s.light_states.reshape(-1, t) for s in scenarios], (lights, t), LIGHT_UNKNOWN
        ),
        ref_xy=_pad_edge([r.xy for r in refs], n),
        ref_yaw=_pad_edge([r.yaw for r in refs], n),
        ref_s=_pad_edge([r.s for r in refs], n),
        ref_speed_limit=_pad_edge([r.speed_limit for r in refs], n),
        ref_left_clearance=_pad_edge([r.left_clearance for r in refs], n),
        ref_right_clearance=_pad_edge([r.right_clearance for r in refs], n),
        ref_guardrail_left=_pad_edge([r.guardrail_left for r in refs], n),
        ref_guardrail_right=_pad_edge([r.guardrail_right for r in refs], n),
        ref_valid=_pad([np.ones(len(r.s), bool) for r in refs], (n,), False),
        stop_s_route=_pad([r.stop_s for r in refs], (k2,), np.nan),
        stop_light_route=_pad(stop_light_route, (k2,), -1),
        crosswalk_s=_pad([r.crosswalk_s.reshape(-1, 2) for r in refs], (c, 2), np.nan),
        bus_stop_s=_pad([r.bus_stop_s.reshape(-1, 2) for r in refs], (nb, 2), np.nan),
    )


def path_arc_length(batch: ScenarioBatch) -> FloatArray:
    """Usable length (m) of each agent's path ``(B, A)``."""
    return np.maximum(batch.path_len - 1, 0) * PATH_STEP
