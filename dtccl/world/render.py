"""Draw a ``RoadMap`` (and a bus route on it) with matplotlib.

``draw_map`` is the base layer of every picture (the scenario renderer calls it too): it
draws with a handful of collections (``PolyCollection`` / ``LineCollection``), clipped to
``bounds`` with per-element bounding boxes computed once per map, so a view of a few hundred
metres on the 5,000-lane Berlin map costs milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.world.map.build import map_memo
from dtccl.world.map.types import RoadMap
from dtccl.world.routes.types import HOTSPOT_KINDS, BusRoute

# Colours and z-orders of the layers.
DRIVABLE_COLOR = "#d4d4d4"
JUNCTION_COLOR = "#dcdcdc"
LANE_LINE_COLOR = "#ffffff"
CONNECTOR_LINE_COLOR = "#ececec"
ROAD_EDGE_COLOR = "#555555"
GUARDRAIL_COLOR = "#e8590c"
CROSSWALK_COLOR = "#fafafa"
STOP_LINE_COLOR = "#222222"
SIGNAL_STOP_LINE_COLOR = "#c92a2a"
BUS_STOP_COLOR = "#1971c2"
ROUTE_COLOR = "#2f9e44"
PLACE_COLORS = dict(
    zip(
        HOTSPOT_KINDS,
        ("#862e9c", "#c92a2a", "#e67700", "#e8590c", "#1098ad", "#1971c2"),
        strict=True,
    )
)


@dataclass(frozen=True)
class _Layer:
    """Pieces of one kind: ``items`` (list of ``(K, 2)`` arrays) and their ``bbox (M, 4)``."""

    items: list[FloatArray]
    bbox: FloatArray

    @classmethod
    def of(cls, items: list[FloatArray]) -> _Layer:
        if not items:
            return cls([], np.zeros((0, 4)))
        bbox = np.array([[*it.min(0), *it.max(0)] for it in items])
        return cls(items, bbox)

    def within(self, bounds: tuple[float, float, float, float] | None) -> list[FloatArray]:
        if bounds is None or not self.items:
            return self.items
        x0, y0, x1, y1 = bounds
        b = self.bbox
        keep = (b[:, 2] >= x0) & (b[:, 0] <= x1) & (b[:, 3] >= y0) & (b[:, 1] <= y1)
        return [self.items[i] for i in np.flatnonzero(keep)]


@dataclass(frozen=True)
class _MapLayers:
    lanes: _Layer
    junctions: _Layer
    lane_lines: _Layer
    connector_lines: _Layer
    road_edges: _Layer
    guardrails: _Layer
    crosswalks: _Layer
    stop_lines: _Layer
    signal_stop_lines: _Layer
    bus_stops: _Layer


def _stop_polygon(road_map: RoadMap, stop) -> FloatArray:
    from dtccl.geometry import polyline_lengths

    lane = road_map.lanes[stop.lane_id]
    cum = polyline_lengths(lane.centerline)
    s = np.linspace(stop.start_s, stop.end_s, 6)
    left = np.stack([np.interp(s, cum, lane.left_boundary[:, k]) for k in (0, 1)], 1)
    right = np.stack([np.interp(s, cum, lane.right_boundary[:, k]) for k in (0, 1)], 1)
    return np.concatenate([left, right[::-1]])


def _layers(road_map: RoadMap) -> _MapLayers:
    return map_memo(road_map, "render_map.layers", lambda: _build_layers(road_map))


def _build_layers(road_map: RoadMap) -> _MapLayers:
    lanes = list(road_map.lanes.values())
    road = [ln for ln in lanes if not ln.is_connector]
    conn = [ln for ln in lanes if ln.is_connector]
    return _MapLayers(
        lanes=_Layer.of([ln.polygon for ln in lanes]),
        junctions=_Layer.of([j.polygon for j in road_map.junctions]),
        lane_lines=_Layer.of([b for ln in road for b in (ln.left_boundary, ln.right_boundary)]),
        connector_lines=_Layer.of(
            [b for ln in conn for b in (ln.left_boundary, ln.right_boundary)]
        ),
        road_edges=_Layer.of([e.points for e in road_map.road_edges if e.kind != "guardrail"]),
        guardrails=_Layer.of([e.points for e in road_map.road_edges if e.kind == "guardrail"]),
        crosswalks=_Layer.of([c.polygon for c in road_map.crosswalks]),
        stop_lines=_Layer.of([s.points for s in road_map.stop_lines if s.light is None]),
        signal_stop_lines=_Layer.of([s.points for s in road_map.stop_lines if s.light]),
        bus_stops=_Layer.of([_stop_polygon(road_map, s) for s in road_map.bus_stops]),
    )


def draw_map(ax, road_map: RoadMap, bounds: tuple[float, float, float, float] | None = None):
    """Draw ``road_map`` on the matplotlib axes ``ax``; ``bounds`` = (xmin, ymin, xmax, ymax).

    Layers: drivable area (lanes, connectors and junctions filled), lane boundaries (road
    lanes white, connectors lighter and thinner), road edges (dark), guardrails (orange,
    thick), crosswalks (hatched), stop lines (red where signalled), bus stops (blue). Sets the
    view to ``bounds`` (default: the whole map) with equal aspect and returns ``ax``.
    """
    from matplotlib.collections import LineCollection, PolyCollection

    layers = _layers(road_map)
    view = bounds if bounds is not None else road_map.bounds
    lw = _line_scale(ax, view)
    ax.add_collection(
        PolyCollection(
            layers.junctions.within(view), facecolors=JUNCTION_COLOR, edgecolors="none", zorder=0.5
        )
    )
    ax.add_collection(
        PolyCollection(
            layers.lanes.within(view),
            facecolors=DRIVABLE_COLOR,
            edgecolors=DRIVABLE_COLOR,
            linewidths=0.3 * lw,
            zorder=0.6,
        )
    )
    ax.add_collection(
        LineCollection(
            layers.connector_lines.within(view),
            colors=CONNECTOR_LINE_COLOR,
            linewidths=0.4 * lw,
            zorder=0.8,
        )
    )
    ax.add_collection(
        LineCollection(
            layers.lane_lines.within(view),
            colors=LANE_LINE_COLOR,
            linewidths=0.8 * lw,
            linestyles=(0, (4, 3)),
            zorder=0.9,
        )
    )
    ax.add_collection(
        PolyCollection(
            layers.crosswalks.within(view),
            facecolors=CROSSWALK_COLOR,
            edgecolors="#9e9e9e",
            linewidths=0.4 * lw,
            hatch="////",
            zorder=1.0,
        )
    )
    ax.add_collection(
        LineCollection(
            layers.road_edges.within(view), colors=ROAD_EDGE_COLOR, linewidths=0.9 * lw, zorder=1.1
        )
    )
    ax.add_collection(
        LineCollection(
            layers.stop_lines.within(view), colors=STOP_LINE_COLOR, linewidths=1.2 * lw, zorder=1.2
        )
    )
    ax.add_collection(
        LineCollection(
            layers.signal_stop_lines.within(view),
            colors=SIGNAL_STOP_LINE_COLOR,
            linewidths=1.6 * lw,
            zorder=1.2,
        )
    )
    ax.add_collection(
        LineCollection(
            layers.guardrails.within(view),
            colors=GUARDRAIL_COLOR,
            linewidths=max(2.4 * lw, 1.6),
            zorder=1.3,
        )
    )
    ax.add_collection(
        PolyCollection(
            layers.bus_stops.within(view),
            facecolors=BUS_STOP_COLOR,
            edgecolors=BUS_STOP_COLOR,
            alpha=0.8,
            zorder=1.4,
        )
    )
    ax.set_xlim(view[0], view[2])
    ax.set_ylim(view[1], view[3])
    ax.set_aspect("equal", adjustable="box")
    return ax


def _line_scale(ax, view) -> float:
    """Line-width factor: 1 at ~300 m across a 10-inch axes, thinner for wider views."""
    span = max(view[2] - view[0], view[3] - view[1], 1.0)
    width_in = ax.figure.get_size_inches()[0] * ax.get_position().width
    return float(np.clip(300.0 / span * width_in / 10.0, 0.15, 2.0))


def add_attribution(ax, road_map: RoadMap) -> None:
    """Write the map's data attribution (if any) in the lower right corner of ``ax``."""
    if road_map.attribution:
        ax.text(
            0.995,
            0.005,
            road_map.attribution,
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=7,
            color="#333333",
            zorder=10,
            bbox=dict(facecolor="white", alpha=0.7, edgecolor="none", pad=1.5),
        )


def render_route(
    road_map: RoadMap, route: BusRoute, out_png: str | Path, title: str | None = None
) -> Path:
    """Draw ``route`` on ``road_map`` to ``out_png``: highlighted path, stops and places named.

    Returns the written path. Draws on a bare ``Figure`` (no pyplot), so it works headless.
    """
    from matplotlib.figure import Figure

    from dtccl.world.routes.reference import build_route_reference

    ref = build_route_reference(road_map, route, step=1.0)
    xy = ref.xy
    margin = 40.0
    x0, y0 = xy.min(0) - margin
    x1, y1 = xy.max(0) + margin
    span_x, span_y = x1 - x0, y1 - y0
    fig_w = 11.0
    fig_h = float(np.clip(fig_w * span_y / max(span_x, 1.0), 4.0, 14.0))
    fig = Figure(figsize=(fig_w, fig_h), dpi=110)  # no pyplot: no global state, any backend
    ax = fig.add_subplot()
    draw_map(ax, road_map, (x0, y0, x1, y1))
    lw = _line_scale(ax, (x0, y0, x1, y1))
    ax.plot(
        xy[:, 0],
        xy[:, 1],
        color=ROUTE_COLOR,
        lw=max(3.0 * lw, 1.5),
        alpha=0.75,
        zorder=2,
        solid_capstyle="round",
    )
    step = max(1, len(xy) // 12)
    for i in range(step, len(xy) - 1, step):  # direction arrows
        ax.annotate(
            "",
            xy=xy[i + 1],
            xytext=xy[i],
            zorder=2.1,
            arrowprops=dict(arrowstyle="-|>", color=ROUTE_COLOR, lw=0),
        )
    ax.plot(*xy[0], "o", color=ROUTE_COLOR, ms=8, zorder=3)
    ax.plot(*xy[-1], "s", color=ROUTE_COLOR, ms=8, zorder=3)
    ax.annotate("start", xy[0], xytext=(6, 6), textcoords="offset points", fontsize=8)
    ax.annotate("end", xy[-1], xytext=(6, 6), textcoords="offset points", fontsize=8)
    stops = {s.id: s for s in road_map.bus_stops}
    for sid, (s0, _) in zip(_route_stop_ids(road_map, route), ref.bus_stop_s, strict=False):
        p = _xy_at(ref, s0)
        ax.plot(*p, "D", color=BUS_STOP_COLOR, ms=7, zorder=3)
        name = stops[sid].name if sid in stops else sid
        ax.annotate(
            f"stop {name}",
            p,
            xytext=(8, -12),
            textcoords="offset points",
            fontsize=8,
            color=BUS_STOP_COLOR,
            zorder=4,
        )
    for k, place in enumerate(route.places):
        p = _xy_at(ref, place.s)
        color = PLACE_COLORS.get(place.kind, "black")
        ax.plot(*p, "o", mfc="none", mec=color, mew=2.0, ms=12, zorder=3)
        ax.annotate(
            f"{place.kind} ({place.s:.0f} m)",
            p,
            xytext=(10, 10 + 9 * (k % 3)),
            textcoords="offset points",
            fontsize=8,
            color=color,
            zorder=4,
            bbox=dict(facecolor="white", alpha=0.75, edgecolor="none", pad=1),
        )
    add_attribution(ax, road_map)
    ax.set_title(title or f"{route.name} on {route.network} ({ref.length:.0f} m)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    return out


def _route_stop_ids(road_map: RoadMap, route: BusRoute) -> list[str]:
    """Ids of the map's bus stops on ``route``, in the order of ``RouteReference.bus_stop_s``."""
    from dtccl.world.routes.geometry import route_bus_stops

    return [stop.id for stop, _, _ in route_bus_stops(road_map, route.lane_ids)]


def _xy_at(ref, s: float) -> tuple[float, float]:
    return float(np.interp(s, ref.s, ref.xy[:, 0])), float(np.interp(s, ref.s, ref.xy[:, 1]))
