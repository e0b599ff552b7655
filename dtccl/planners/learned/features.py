"""The feature builder of the learned planner: ``PlannerInput`` -> the ``batch_keys`` tensors.

``FeatureBuilder(config).build(inputs)`` returns exactly ``FEATURE_KEYS`` (shapes and dtypes
in ``batch_keys``), everything in the ego frame at "now": origin at the bus's rear axle, x
forward, y left, angles relative to its heading. It reads only what a planner may see; the
scenario's future (``inputs.future``) is never touched, so features cannot leak the label.

- Agents: the nearest ``max_agents`` agents valid now within ``radius`` of the rear axle,
  nearest first, with their last ``history_steps + 1`` frames (velocities by backward
  difference, the first frame by forward difference, zero where a neighbour frame is
  invalid). Padded agents and invalid frames are all zero.
- Map: the nearest ``max_polylines`` pieces of the network's piece table
  (``map_polylines``), flagged on-route when their lane is one of the route's lanes
  (connectors included) and carrying the current light state of the signal that governs a
  connector (from ``light_lane_ids`` / ``light_state``).
- Reference lines: the route reference (route-absolute arc lengths), the ego projected on it,
  sampled every ``ref_spacing`` m from ``ref_back`` m behind, clamped to the valid reference
  (so samples past its end repeat its last point, with empty event intervals), then shifted
  by each offset. Event flags (stop line red or yellow, crosswalk, bus stop) mark the sample
  whose interval ``[s_k, s_k + ref_spacing)`` holds the stop line / overlaps the area.

Padding is zero everywhere (including ``AGENT_KIND`` / ``MAP_TYPE`` / ``MAP_LIGHT``, whose
zero is a real class: the masks say what is real).

Maps: a network is looked up with ``load_network`` and a route with ``get_route``; maps and
routes outside the registry (hand-built test maps) can be handed to the builder by name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np

from dtccl import DT
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.planners.learned.batch_keys import (
    AGENT_CHANNELS,
    AGENT_FEATURES,
    AGENT_KIND,
    AGENT_MASK,
    EGO_STATE,
    EGO_STATE_CHANNELS,
    FEATURE_KEYS,
    MAP_CHANNELS,
    MAP_LIGHT,
    MAP_MASK,
    MAP_ON_ROUTE,
    MAP_POINTS,
    MAP_SPEED_LIMIT,
    MAP_TYPE,
    POLYLINE_CONNECTOR,
    REF_CHANNELS,
    REF_MASK,
    REF_POINTS,
)
from dtccl.planners.learned.config import FeatureConfig
from dtccl.planners.learned.map_polylines import MapPolylines, map_polylines
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput
from dtccl.world.map.build import map_memo
from dtccl.world.map.types import LIGHT_RED, LIGHT_UNKNOWN, LIGHT_YELLOW, RoadMap
from dtccl.world.scenes.types import EGO_A, EGO_STEER, EGO_V, EGO_X, EGO_Y, EGO_YAW

# The contract's REF_MASK window: a shifted line must keep the bus on the road this far ahead.
REF_MASK_LOOKAHEAD = 40.0  # m


@dataclass(frozen=True)
class FeatureBuilder:
    """Builds the learned planner's features from a batched ``PlannerInput``.

    ``maps`` / ``route_lanes``: networks and routes (lane ids) by name that are not in the
    registries (``load_network`` / ``get_route``), e.g. hand-built test maps; they take
    precedence over the registries.
    """

    config: FeatureConfig = field(default_factory=FeatureConfig)
    maps: Mapping[str, RoadMap] = field(default_factory=dict)
    route_lanes: Mapping[str, Sequence[str]] = field(default_factory=dict)

    def road_map(self, network: str) -> RoadMap:
        if network in self.maps:
            return self.maps[network]
        from dtccl.world.catalogue.networks import load_network

        return load_network(network)

    def route_lane_ids(self, route: str) -> tuple[str, ...]:
        if route in self.route_lanes:
            return tuple(self.route_lanes[route])
        return _catalogue_route_lanes(route)

    def polylines(self, network: str) -> MapPolylines:
        """The piece table of ``network`` at this config's piece size (memoised per map)."""
        cfg = self.config
        return map_polylines(self.road_map(network), cfg.polyline_length, cfg.polyline_points)

    def build(self, inputs: PlannerInput) -> dict[str, np.ndarray]:
        """``FEATURE_KEYS`` -> arrays for the ``B`` scenarios of ``inputs``."""
        cfg = self.config
        ego = _finite(np.asarray(inputs.ego, dtype=np.float64))
        frame = EgoFrame.of(ego)
        out: dict[str, np.ndarray] = {
            EGO_STATE: ego[:, [EGO_V, EGO_A, EGO_STEER]].astype(np.float32),
        }
        out.update(agent_features(inputs, frame, cfg))
        out.update(map_features(inputs, frame, cfg, self.polylines, self.route_lane_ids))
        out.update(reference_features(inputs, frame, cfg))
        return {k: out[k] for k in FEATURE_KEYS}


@cache
def _catalogue_route_lanes(route: str) -> tuple[str, ...]:
    from dtccl.world.catalogue.routes import get_route

    return tuple(get_route(route).lane_ids)


def _finite(x: FloatArray) -> FloatArray:
    return np.where(np.isfinite(x), x, 0.0)


@dataclass(frozen=True)
class EgoFrame:
    """The ego frame of ``B`` rear-axle poses: origin ``(x, y) (B,)``, heading ``yaw (B,)``."""

    x: FloatArray
    y: FloatArray
    yaw: FloatArray
    cos: FloatArray
    sin: FloatArray

    @classmethod
    def of(cls, ego: FloatArray) -> EgoFrame:
        yaw = ego[:, EGO_YAW]
        return cls(ego[:, EGO_X], ego[:, EGO_Y], yaw, np.cos(yaw), np.sin(yaw))

    def _lead(self, ndim: int) -> tuple[FloatArray, ...]:
        shape = (-1,) + (1,) * (ndim - 1)
        return tuple(a.reshape(shape) for a in (self.x, self.y, self.cos, self.sin))

    def points(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """World coordinates ``(B, ...)`` -> ego coordinates (same shape)."""
        ox, oy, c, s = self._lead(np.ndim(x))
        dx, dy = x - ox, y - oy
        return c * dx + s * dy, c * dy - s * dx

    def vectors(self, u: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """World direction / velocity components ``(B, ...)`` -> ego components."""
        _, _, c, s = self._lead(np.ndim(u))
        return c * u + s * v, c * v - s * u

    @property
    def rotation(self) -> FloatArray:
        """``(B, 2, 2)`` with ``v_world @ rotation = v_ego`` for row vectors."""
        return np.stack(
            [np.stack([self.cos, -self.sin], -1), np.stack([self.sin, self.cos], -1)], 1
        )

    def rotate_pairs(self, pairs: FloatArray) -> FloatArray:
        """Rotate ``(B, ..., 2)`` world vectors into the ego frame (one batched matmul)."""
        b = pairs.shape[0]
        return (pairs.reshape(b, -1, 2) @ self.rotation).reshape(pairs.shape)

    def origin(self) -> FloatArray:
        return np.stack([self.x, self.y], -1)

    def rows(self, sel: np.ndarray) -> EgoFrame:
        return EgoFrame(*(a[sel] for a in (self.x, self.y, self.yaw, self.cos, self.sin)))


# ----------------------------------------------------------------------------------------
# Agents
# ----------------------------------------------------------------------------------------


def _last_frames(x: np.ndarray, frames: int, fill: object) -> np.ndarray:
    """The last ``frames`` entries of axis 2 of ``x (B, A, H, ...)``, front-padded with
    ``fill`` when the history is shorter."""
    h = x.shape[2]
    if h >= frames:
        return x[:, :, h - frames :]
    pad = np.full((*x.shape[:2], frames - h, *x.shape[3:]), fill, dtype=x.dtype)
    return np.concatenate([pad, x], axis=2)


def agent_features(
    inputs: PlannerInput, frame: EgoFrame, cfg: FeatureConfig
) -> dict[str, np.ndarray]:
    """``AGENT_FEATURES``, ``AGENT_KIND``, ``AGENT_MASK`` (see ``batch_keys``)."""
    b = frame.x.shape[0]
    na, h1 = cfg.max_agents, cfg.history_steps + 1
    feats = np.zeros((b, na, h1, AGENT_CHANNELS), dtype=np.float32)
    kind = np.zeros((b, na), dtype=np.int64)
    mask = np.zeros((b, na), dtype=bool)
    xy_now = np.asarray(inputs.agent_xy, dtype=np.float64)
    a = xy_now.shape[1] if xy_now.ndim == 3 else 0
    if a == 0:
        return {AGENT_FEATURES: feats, AGENT_KIND: kind, AGENT_MASK: mask}

    valid = np.asarray(inputs.agent_valid, dtype=bool) & np.all(np.isfinite(xy_now), axis=-1)
    dx = np.where(valid, xy_now[..., 0] - frame.x[:, None], 0.0)
    dy = np.where(valid, xy_now[..., 1] - frame.y[:, None], 0.0)
    dist = np.where(valid, np.hypot(dx, dy), np.inf)
    dist = np.where(dist <= cfg.radius, dist, np.inf)
    take = min(na, a)
    order = np.argsort(dist, axis=1, kind="stable")[:, :take]  # (B, n) nearest first
    real = np.isfinite(np.take_along_axis(dist, order, axis=1))
    rows = np.arange(b)[:, None]

    hxy = _last_frames(np.asarray(inputs.agent_history_xy, dtype=np.float64), h1, np.nan)
    hyaw = _last_frames(np.asarray(inputs.agent_history_yaw, dtype=np.float64), h1, np.nan)
    hvalid = _last_frames(np.asarray(inputs.agent_history_valid, dtype=bool), h1, False)
    hxy, hyaw, hvalid = hxy[rows, order], hyaw[rows, order], hvalid[rows, order]  # (B, n, H1)
    ok = hvalid & real[..., None] & np.isfinite(hxy[..., 0] + hxy[..., 1] + hyaw)
    okf = ok.astype(np.float64)
    shift = hxy - frame.origin()[:, None, None, :]
    pos = frame.rotate_pairs(np.where(ok[..., None], shift, 0.0))  # (B, n, H1, 2)
    rel = np.where(ok, hyaw, 0.0) - frame.yaw[:, None, None]
    # Backward differences; the first frame borrows the forward one (its only neighbour).
    vel = np.diff(pos, axis=2) * ((okf[..., 1:] * okf[..., :-1])[..., None] / DT)
    size = np.asarray(inputs.agent_size, dtype=np.float64)[rows, order]  # (B, n, 2)
    size = np.where(np.isfinite(size), size, 0.0)
    chans = np.empty((b, take, h1, AGENT_CHANNELS))  # float64, cast once at the end
    chans[..., 0:2] = pos
    chans[..., 2] = np.cos(rel) * okf
    chans[..., 3] = np.sin(rel) * okf
    chans[..., 4:6] = np.concatenate([vel[:, :, :1], vel], 2)  # H1 >= 2 (config)
    chans[..., 6:8] = size[:, :, None, :] * okf[..., None]
    chans[..., 8] = okf
    feats[:, :take] = chans
    kind[:, :take] = np.where(real, np.asarray(inputs.agent_kind)[rows, order], 0)
    mask[:, :take] = real
    return {AGENT_FEATURES: feats, AGENT_KIND: kind, AGENT_MASK: mask}


# ----------------------------------------------------------------------------------------
# Map pieces
# ----------------------------------------------------------------------------------------


def map_features(
    inputs: PlannerInput,
    frame: EgoFrame,
    cfg: FeatureConfig,
    polylines: Callable[[str], MapPolylines],
    route_lane_ids: Callable[[str], tuple[str, ...]],
) -> dict[str, np.ndarray]:
    """``MAP_*`` (see ``batch_keys``); rows are grouped by network, one query per network."""
    b = frame.x.shape[0]
    nm, p = cfg.max_polylines, cfg.polyline_points
    points = np.zeros((b, nm, p, MAP_CHANNELS), dtype=np.float32)
    kind = np.zeros((b, nm), dtype=np.int64)
    on_route = np.zeros((b, nm), dtype=np.int64)
    light = np.zeros((b, nm), dtype=np.int64)
    limit = np.zeros((b, nm), dtype=np.float32)
    mask = np.zeros((b, nm), dtype=bool)
    networks = tuple(inputs.networks)
    if len(networks) not in (0, b):
        raise ValueError(f"PlannerInput.networks has {len(networks)} names for B = {b}")
    routes = tuple(inputs.routes) if len(inputs.routes) == b else ("",) * b
    light_ids = tuple(inputs.light_lane_ids) if len(inputs.light_lane_ids) == b else ((),) * b
    light_state = None if inputs.light_state is None else np.asarray(inputs.light_state)

    for net in dict.fromkeys(networks):  # unique, in order
        sel = np.flatnonzero(np.asarray([n == net for n in networks]))
        table = polylines(net)
        xy = np.stack([frame.x[sel], frame.y[sel]], -1)
        idx, _ = table.query(xy, nm, cfg.radius)  # (n, NM)
        real = idx >= 0
        safe = np.where(real, idx, 0)
        pts = _map_points_to_ego(table.points[safe], frame.rows(sel))
        pts *= real[..., None, None]
        points[sel] = pts
        kind[sel] = np.where(real, table.kind[safe], 0)
        limit[sel] = np.where(real, table.speed_limit[safe], 0.0)
        mask[sel] = real

        on = np.zeros(idx.shape, dtype=bool)
        for route in dict.fromkeys(routes[i] for i in sel):
            if not route:
                continue
            rows = np.asarray([routes[i] == route for i in sel])
            piece_on = _route_piece_mask(table, route_lane_ids(route))
            on[rows] = piece_on[safe[rows]]
        on_route[sel] = np.where(real, on, 0)

        state = np.full(idx.shape, LIGHT_UNKNOWN, dtype=np.int64)
        if light_state is not None and light_state.size:
            lanes = _light_lane_rows(table, [light_ids[i] for i in sel], light_state.shape[1])
            piece_lane = np.where(real, table.lane[safe], -1)
            hit = (piece_lane[..., None] == lanes[:, None, :]) & (lanes[:, None, :] >= 0)
            found = hit.any(-1) & (kind[sel] == POLYLINE_CONNECTOR) & real
            col = np.argmax(hit, axis=-1)  # first signal naming the piece's lane
            now = np.take_along_axis(light_state[sel], col, axis=1)
            state = np.where(found, now, LIGHT_UNKNOWN)
        light[sel] = np.where(real, state, 0)
    return {
        MAP_POINTS: points,
        MAP_TYPE: kind,
        MAP_ON_ROUTE: on_route,
        MAP_LIGHT: light,
        MAP_SPEED_LIMIT: limit,
        MAP_MASK: mask,
    }


_POSITION_PAIRS = np.array([1.0, 0.0, 1.0, 1.0])[:, None]  # (4, 1): centre, dir, left, right


def _map_points_to_ego(pts: FloatArray, frame: EgoFrame) -> FloatArray:
    """Piece points ``(n, NM, P, 8)`` (a fresh array, changed in place) from the map frame
    into each row's ego frame: the channels are four (x, y) pairs, three of them positions."""
    pairs = pts.reshape(*pts.shape[:-1], 4, 2)
    pairs -= frame.origin()[:, None, None, None, :] * _POSITION_PAIRS
    return frame.rotate_pairs(pairs).reshape(pts.shape)


def _route_piece_mask(table: MapPolylines, lanes: tuple[str, ...]) -> np.ndarray:
    """``(M,)`` True for pieces on a route's ``lanes`` (connectors included), memoised."""
    cache = _table_cache(table)
    key = ("route", lanes)
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = table.lanes_mask(lanes)
    return hit


def _light_lane_rows(table: MapPolylines, ids: list[tuple[str, ...]], width: int) -> np.ndarray:
    """``(n, width)`` lane index (into ``table.lane_ids``) of each row's light lanes, -1 pad.

    The same scenario asks again every step, so each tuple is converted once."""
    cache = _table_cache(table)
    out = np.full((len(ids), width), -1, dtype=np.int64)
    for i, row in enumerate(ids):
        key = ("lights", row)
        hit = cache.get(key)
        if hit is None:
            if len(cache) > 100_000:  # a long training run over many scenarios: start over
                cache.clear()
            hit = cache[key] = np.asarray([table.lane_index.get(x, -1) for x in row], np.int64)
        n = min(len(hit), width)
        out[i, :n] = hit[:n]
    return out


def _table_cache(table: MapPolylines) -> dict:
    """A lookup cache that lives as long as ``table`` (memoised on the table object)."""
    return map_memo(table, "learned.features.cache", dict)


# ----------------------------------------------------------------------------------------
# Reference lines
# ----------------------------------------------------------------------------------------


def reference_features(
    inputs: PlannerInput, frame: EgoFrame, cfg: FeatureConfig
) -> dict[str, np.ndarray]:
    """``REF_POINTS`` and ``REF_MASK`` (see ``batch_keys``)."""
    b = frame.x.shape[0]
    ego_pose = np.stack([frame.x, frame.y, frame.yaw], -1)
    ahead = max(cfg.ref_points * cfg.ref_spacing - cfg.ref_back, REF_MASK_LOOKAHEAD)
    window = _reference_window(
        inputs, ego_pose, cfg.ref_back + _WINDOW_MARGIN, ahead + _WINDOW_MARGIN
    )
    ref_xy, ref_yaw, ref_s, ref_limit, left_c, right_c, ref_valid = window
    ref_valid = (  # as RouteFrame counts them
        ref_valid
        & np.isfinite(ref_s)
        & np.all(np.isfinite(ref_xy), -1)
        & np.isfinite(ref_yaw)
        & np.isfinite(ref_limit)
    )
    route = RouteFrame.from_arrays(
        ref_xy,
        ref_yaw,
        ref_s,
        ref_limit,
        left_c,
        right_c,
        ref_valid,
        ego_pose,
    )
    s_ego, _ = route.project_ego(ego_pose)

    # The valid part of the reference; rows without one get RouteFrame's synthetic road,
    # which needs no clamping.
    has = ref_valid.sum(1) >= 2
    s_lo = np.where(has, np.min(np.where(ref_valid, ref_s, np.inf), 1), -np.inf)
    s_hi = np.where(has, np.max(np.where(ref_valid, ref_s, -np.inf), 1), np.inf)
    grid = s_ego[:, None] + (np.arange(cfg.ref_points + 1) * cfg.ref_spacing - cfg.ref_back)
    grid = np.clip(grid, s_lo[:, None], s_hi[:, None])  # (B, NR + 1): sample k's interval
    s, lo, hi = grid[:, :-1], grid[:, :-1], grid[:, 1:]  # is [grid_k, grid_k+1)

    x, y, _, c, sn = route.pose_parts(s)  # (B, NR)
    speed = route.sample(s, "speed_limit")
    offsets = np.asarray(cfg.ref_offsets, dtype=np.float64)[None, :, None]  # (1, R, 1)
    px = x[:, None] - offsets * sn[:, None]
    py = y[:, None] + offsets * c[:, None]
    ex, ey = frame.points(px, py)  # (B, R, NR)
    ec, es = frame.vectors(c, sn)  # (B, NR)

    stop_s = np.asarray(inputs.stop_s, dtype=np.float64).reshape(b, -1)
    stop_state = np.asarray(inputs.stop_state).reshape(b, -1)
    halt = np.isfinite(stop_s) & np.isin(stop_state, (LIGHT_RED, LIGHT_YELLOW))
    stop_at = np.where(halt, stop_s, np.inf)[:, None, :]  # (B, 1, K); inf: never inside
    stop_flag = np.any((stop_at >= lo[..., None]) & (stop_at < hi[..., None]), -1)
    cross = _overlaps(lo, hi, np.asarray(inputs.crosswalk_s, dtype=np.float64).reshape(b, -1, 2))
    bus_stop = _overlaps(lo, hi, np.asarray(inputs.bus_stop_s, dtype=np.float64).reshape(b, -1, 2))

    r = offsets.shape[1]
    per_sample = np.stack([ec, es, speed, stop_flag, cross, bus_stop], -1)  # (B, NR, 6)
    ref = np.empty((b, r, cfg.ref_points, REF_CHANNELS), dtype=np.float32)
    ref[..., 0], ref[..., 1] = ex, ey
    ref[..., 2:] = per_sample[:, None]

    # REF_MASK: the clearance on the line's side over the first REF_MASK_LOOKAHEAD m, the
    # minimum over the reference samples in the window and its two (interpolated) ends.
    w_end = s_ego + REF_MASK_LOOKAHEAD
    in_win = ref_valid & (ref_s >= s_ego[:, None]) & (ref_s <= w_end[:, None])
    ends = np.stack([s_ego, w_end], -1)
    lc_end, rc_end = route.sample_fields(ends, ("left_clearance", "right_clearance"))
    left_min = np.minimum(
        np.min(np.where(in_win, _finite(left_c), np.inf), 1, initial=np.inf), lc_end.min(1)
    )
    right_min = np.minimum(
        np.min(np.where(in_win, _finite(right_c), np.inf), 1, initial=np.inf), rc_end.min(1)
    )
    off = offsets[0, :, 0]  # (R,)
    need = np.abs(off) + 0.5 * inputs.vehicle.width
    room = np.where(off[None] > 0, left_min[:, None], right_min[:, None])  # (B, R)
    ref_mask = (off[None] == 0.0) | (room >= need[None])
    return {REF_POINTS: ref, REF_MASK: ref_mask}


_WINDOW_MARGIN = 10.0  # m of reference kept beyond what the features read, each side
_COARSE_SPACING = 2.0  # m between the reference samples searched for the nearest one


def _reference_window(
    inputs: PlannerInput, ego_pose: FloatArray, back: float, ahead: float
) -> tuple[np.ndarray, ...]:
    """The reference samples from ``back`` m behind to ``ahead`` m ahead of the bus.

    A scenario's reference spans its whole route stretch (~400 m); the features read 120 m
    of it, and projecting onto the window instead of the whole row is what keeps ``build``
    fast. The bus's place is the nearest sample on a coarse grid (samples pointing against
    its heading are avoided, as in ``RouteFrame.project_ego``); the window is as many
    columns as the densest spacing needs, so it covers at least the metres asked for.
    Returns ``xy, yaw, s, speed limit, left, right clearance, valid``, cropped.
    """
    ref_s = np.asarray(inputs.ref_s, dtype=np.float64)
    ref_xy = np.asarray(inputs.ref_xy, dtype=np.float64)
    ref_yaw = np.asarray(inputs.ref_yaw, dtype=np.float64)
    valid = np.asarray(inputs.ref_valid, dtype=bool)
    arrays = (
        ref_xy,
        ref_yaw,
        ref_s,
        np.asarray(inputs.ref_speed_limit, dtype=np.float64),
        np.asarray(inputs.ref_left_clearance, dtype=np.float64),
        np.asarray(inputs.ref_right_clearance, dtype=np.float64),
        valid,
    )
    b, n = ref_s.shape
    ds = np.diff(ref_s, axis=1)
    pair = valid[:, 1:] & valid[:, :-1] & (ds > 1e-6)
    if not pair.any():
        return arrays
    step = float(np.min(ds[pair]))
    back_cols = int(np.ceil(back / step)) + 1
    width = back_cols + int(np.ceil(ahead / step)) + 2
    if width >= n:
        return arrays
    stride = max(1, int(_COARSE_SPACING / step))
    gx, gy = ref_xy[:, ::stride, 0], ref_xy[:, ::stride, 1]
    cost = (gx - ego_pose[:, :1]) ** 2 + (gy - ego_pose[:, 1:2]) ** 2
    wrong_way = np.cos(ref_yaw[:, ::stride] - ego_pose[:, 2:3]) < 0.0
    cost = np.where(valid[:, ::stride] & np.isfinite(cost), cost, 1e18) + 1e12 * wrong_way
    near = np.argmin(cost, axis=1) * stride
    start = np.clip(near - back_cols, 0, n - width)
    cols = start[:, None] + np.arange(width)  # (B, W), inside [0, n)
    rows = np.arange(b)[:, None]
    return tuple(a[rows, cols] for a in arrays)


def _overlaps(lo: FloatArray, hi: FloatArray, spans: FloatArray) -> np.ndarray:
    """``(B, NR)`` True where ``[lo, hi)`` overlaps any ``[start, end]`` of ``spans (B, C, 2)``
    (NaN rows are padding)."""
    a = spans[:, None, :, 0]
    e = spans[:, None, :, 1]
    real = np.isfinite(a) & np.isfinite(e)
    start = np.where(real, np.minimum(a, e), np.inf)
    end = np.where(real, np.maximum(a, e), -np.inf)
    return np.any((start < hi[..., None]) & (end >= lo[..., None]), -1) & (hi > lo)


# ----------------------------------------------------------------------------------------
# Training augmentation and frame conversions
# ----------------------------------------------------------------------------------------


def apply_state_dropout(
    features: Mapping[str, np.ndarray], rng: np.random.Generator, p: float
) -> dict[str, np.ndarray]:
    """PLUTO's state dropout: zero ``EGO_STATE`` [a, steer] per sample with probability ``p``.

    Returns a new dict with a new ``EGO_STATE`` array; the other arrays are the same objects
    (not copied, not modified). The speed channel is kept: without it the bus could not
    know whether it stands or drives.
    """
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"state dropout probability must be in [0, 1], got {p}")
    ego = np.array(features[EGO_STATE], copy=True)
    drop = rng.random(ego.shape[0]) < p
    ego[drop, 1:EGO_STATE_CHANNELS] = 0.0
    out = dict(features)
    out[EGO_STATE] = ego
    return out


def transform_to_world(traj_ego: FloatArray, ego: FloatArray) -> FloatArray:
    """Ego-frame poses ``(B, T, 4)`` [x, y, cos, sin] -> world rear-axle poses ``(B, T, 3)``
    [x, y, yaw] for the ego states ``ego (B, >=3)``; cos / sin need not be normalised."""
    traj = np.asarray(traj_ego, dtype=np.float64)
    ego = np.asarray(ego, dtype=np.float64)
    yaw0 = ego[:, EGO_YAW, None]
    c, s = np.cos(yaw0), np.sin(yaw0)
    x, y = traj[..., 0], traj[..., 1]
    wx = ego[:, EGO_X, None] + c * x - s * y
    wy = ego[:, EGO_Y, None] + s * x + c * y
    yaw = wrap_angle(yaw0 + np.arctan2(traj[..., 3], traj[..., 2]))
    return np.stack([wx, wy, yaw], -1)


def world_to_ego(poses: FloatArray, ego: FloatArray) -> FloatArray:
    """World rear-axle poses ``(B, T, >=3)`` [x, y, yaw, ...] -> ego frame ``(B, T, 4)``
    [x, y, cos, sin]; the inverse of ``transform_to_world``."""
    poses = np.asarray(poses, dtype=np.float64)
    frame = EgoFrame.of(np.asarray(ego, dtype=np.float64))
    x, y = frame.points(poses[..., 0], poses[..., 1])
    rel = poses[..., 2] - frame.yaw[:, None]
    return np.stack([x, y, np.cos(rel), np.sin(rel)], -1)
