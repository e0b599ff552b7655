"""Top-down pictures of scenarios and closed-loop runs: PNG, animated GIF, grids.

A picture is a window (``window`` m wide, 120 by default) around the bus, centred a little
ahead of it: the map (``dtccl.world.render.draw_map``, or a plain fallback), the route,
the tracked traffic lights in their colour at the frame (the first metres of each connector,
a dot at its start), the agents as oriented boxes coloured by kind with fading 2 s trails,
the 12 m bus footprint, the path it drove (solid), the expert's logged path (dashed), the
planner's 8 s plan (dotted), a legend, a scale bar, the title (kind, place, scenario id) and,
if given, a box of metric values.

Time conventions follow the trajectory format (``docs/FORMATS.md``): ``ego_states (F, 6)``
is a run from the scenario's "now", row ``k`` at frame ``history_steps + k`` (what
``Simulator.rollout`` returns as ``ego[b]``); ``frame`` is an absolute scenario frame.

Rendering uses matplotlib's Agg canvas on a ``Figure`` made here: no pyplot, so no global
figure registry to leak into or close; each call is independent. Files are written atomically.
A GIF draws its map once over the whole run, so its map lines are a little thinner.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.atomic import atomic_file
from dtccl.geometry import FloatArray, box_corners, polyline_lengths
from dtccl.vehicle import BUS, VehicleParams, footprint_corners
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_UNKNOWN, LIGHT_YELLOW, RoadMap
from dtccl.world.scenes.types import (
    AGENT_BICYCLE,
    AGENT_KIND_NAMES,
    AGENT_PEDESTRIAN,
    AGENT_STATIC,
    AGENT_VEHICLE,
    Scenario,
)

DrawMapFn = Callable[..., Any]  # draw_map(ax, road_map, bounds=(xmin, ymin, xmax, ymax))

WINDOW = 120.0  # m, width of the view
LOOK_AHEAD = 0.15  # fraction of the window the view centre lies ahead of the bus
TRAIL_FRAMES = 20  # 2 s of agent history behind each box
SCALE_BAR = 20.0  # m
SMALL_AGENT = 1.5  # m: agents shorter than this also get a dot

AGENT_COLORS = {
    AGENT_VEHICLE: "#4c6ef5",
    AGENT_PEDESTRIAN: "#e64980",
    AGENT_BICYCLE: "#12b886",
    AGENT_STATIC: "#495057",
}
BUS_COLOR = "#ae3ec9"
EXPERT_COLOR = "#212529"
PLAN_COLOR = "#0b7285"
ROUTE_COLOR = "#2f9e44"
LIGHT_COLORS = {
    LIGHT_GREEN: "#2f9e44",
    LIGHT_YELLOW: "#fcc419",
    LIGHT_RED: "#e03131",
    LIGHT_UNKNOWN: "#adb5bd",
}
LIGHT_STUB = 6.0  # m of each connector coloured by its light
MAIN_AXES = (0.0, 0.025, 1.0, 0.905)  # figure fraction: titles above, attribution below


# ---- public API ----------------------------------------------------------------------------


def render_scenario(
    road_map: RoadMap,
    scenario: Scenario,
    out_png: str | os.PathLike[str],
    *,
    ego_states: FloatArray | None = None,
    planned: FloatArray | None = None,
    frame: int | None = None,
    title: str | None = None,
    draw_map_fn: DrawMapFn | None = None,
    metrics: Mapping[str, Any] | None = None,
    agent_states: tuple[FloatArray, FloatArray, np.ndarray] | None = None,
    window: float = WINDOW,
    size_px: int = 800,
    vehicle: VehicleParams = BUS,
) -> Path:
    """Write a top-down PNG (``size_px`` square) of ``scenario`` at ``frame``; returns its path.

    - ``ego_states (F, 6)``: the driven run from "now" (default: the expert's log is shown as
      the bus); ``planned (80, 3)``: rear-axle poses [x, y, yaw] planned at ``frame``
    - ``frame``: absolute scenario frame (default ``history_steps``, "now")
    - ``agent_states``: ``(xy (A, F, 2), yaw (A, F), valid (A, F))`` of a reactive run, aligned
      with ``ego_states``; the log is used before "now" and when not given
    - ``metrics``: name -> value, shown in a box (floats with 3 decimals)
    - ``draw_map_fn``: the map layer (default ``dtccl.world.render.draw_map``, or a plain
      built-in drawing if that cannot be imported)
    """
    fig, canvas = _figure(size_px, size_px)
    ax = fig.add_axes(MAIN_AXES)
    scene = _Scene(
        ax,
        road_map,
        scenario,
        ego_states=ego_states,
        agent_states=agent_states,
        draw_map_fn=draw_map_fn,
        window=window,
        vehicle=vehicle,
    )
    f = scene.start if frame is None else int(frame)
    scene.draw_static(scene.view_at(f), legend=True, plans=planned is not None)
    scene.show(f, planned)
    _titles(fig, scenario, title, size_px, road_map.attribution)
    if metrics:
        _metrics_box(ax, metrics)
    return _save_png(fig, canvas, out_png)


def render_gif(
    road_map: RoadMap,
    scenario: Scenario,
    ego_states: FloatArray,
    out_gif: str | os.PathLike[str],
    *,
    every: int = 5,
    planned_seq: FloatArray | Sequence[FloatArray] | None = None,
    agent_states: tuple[FloatArray, FloatArray, np.ndarray] | None = None,
    title: str | None = None,
    draw_map_fn: DrawMapFn | None = None,
    window: float = WINDOW,
    size_px: int = 560,
    vehicle: VehicleParams = BUS,
) -> Path:
    """Write an animated GIF of the run ``ego_states (F, 6)`` (from "now"), a frame every
    ``every`` steps, playing in real time; returns its path.

    ``planned_seq (F - 1, 80, 3)``: the plan made at each step (row ``k`` at frame
    ``history_steps + k``, as ``RolloutResult.plans[b]``); ``agent_states`` as in
    ``render_scenario``. The map is drawn once for the whole run; each frame moves the view.
    """
    from PIL import Image

    if every < 1:
        raise ValueError(f"render_gif: every must be >= 1, got {every}")
    ego_states = np.asarray(ego_states, dtype=np.float64)
    fig, canvas = _figure(size_px, size_px)
    ax = fig.add_axes(MAIN_AXES)
    scene = _Scene(
        ax,
        road_map,
        scenario,
        ego_states=ego_states,
        agent_states=agent_states,
        draw_map_fn=draw_map_fn,
        window=window,
        vehicle=vehicle,
    )
    frames = list(range(scene.start, scene.start + len(ego_states), every))
    if frames[-1] != scene.start + len(ego_states) - 1:
        frames.append(scene.start + len(ego_states) - 1)  # always end on the last state
    views = np.array([scene.view_at(f) for f in frames])
    union = (*views[:, :2].min(0), *views[:, 2:].max(0))
    scene.draw_static(union, legend=True, plans=planned_seq is not None)
    _titles(fig, scenario, title, size_px, road_map.attribution)
    images = []
    for f in frames:
        k = f - scene.start
        plan = None
        if planned_seq is not None and k < len(planned_seq):
            plan = planned_seq[k]
        scene.show(f, plan, view=scene.view_at(f))
        canvas.draw()
        rgb = np.asarray(canvas.buffer_rgba())[..., :3]
        images.append(Image.fromarray(rgb).quantize(colors=256, method=Image.Quantize.FASTOCTREE))
    out = Path(out_gif)
    out.parent.mkdir(parents=True, exist_ok=True)
    duration = max(round(1000 * every * scenario.dt), 20)  # ms per frame: real time
    with atomic_file(out) as fh:
        images[0].save(
            fh, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0
        )
    return out


def render_grid(
    road_maps: RoadMap | Sequence[RoadMap],
    scenarios: Sequence[Scenario],
    out_png: str | os.PathLike[str],
    *,
    ego_states: Sequence[FloatArray | None] | None = None,
    titles: Sequence[str] | None = None,
    frame: int | None = None,
    ncols: int = 3,
    tile_px: int = 420,
    window: float = WINDOW,
    draw_map_fn: DrawMapFn | None = None,
) -> Path:
    """Several scenarios side by side, one tile each (``ncols`` per row); returns the path.

    ``road_maps``: one map for all, or one per scenario; ``ego_states``: a run (from "now")
    or ``None`` per scenario; ``frame``: absolute frame (default each scenario's "now").
    """
    n = len(scenarios)
    if n == 0:
        raise ValueError("render_grid: no scenarios")
    maps = [road_maps] * n if isinstance(road_maps, RoadMap) else list(road_maps)
    runs = list(ego_states) if ego_states is not None else [None] * n
    if len(maps) != n or len(runs) != n or (titles is not None and len(titles) != n):
        raise ValueError("render_grid: road_maps, ego_states and titles need one per scenario")
    ncols = max(1, min(ncols, n))
    nrows = -(-n // ncols)
    has_run = any(run is not None for run in runs)
    fig, canvas = _figure(ncols * tile_px, nrows * tile_px)
    for i, sc in enumerate(scenarios):
        r, c = divmod(i, ncols)
        pad = 0.004
        box = (c / ncols + pad, 1 - (r + 1) / nrows + pad, 1 / ncols - 2 * pad, 0.9 / nrows)
        ax = fig.add_axes(box)
        scene = _Scene(
            ax,
            maps[i],
            sc,
            ego_states=runs[i],
            agent_states=None,
            draw_map_fn=draw_map_fn,
            window=window,
            vehicle=BUS,
        )
        f = scene.start if frame is None else frame
        scene.draw_static(scene.view_at(f), legend=i == 0, driven=has_run, small=True)
        scene.show(f, None)
        label = titles[i] if titles is not None else f"{sc.kind} @ {sc.place or '-'}"
        fig.text(
            c / ncols + 0.5 / ncols,
            1 - r / nrows - 0.004,
            f"{label}\n{sc.id}",
            ha="center",
            va="top",
            fontsize=8,
        )
    return _save_png(fig, canvas, out_png)


# ---- the scene -----------------------------------------------------------------------------


class _Scene:
    """One scenario on one axes: the static layers once, then ``show(frame)`` as often as
    needed (moves the boxes, trails, lights, plan and view; nothing else is redrawn)."""

    def __init__(
        self,
        ax,
        road_map: RoadMap,
        scenario: Scenario,
        *,
        ego_states: FloatArray | None,
        agent_states: tuple[FloatArray, FloatArray, np.ndarray] | None,
        draw_map_fn: DrawMapFn | None,
        window: float,
        vehicle: VehicleParams,
    ) -> None:
        self.ax, self.map, self.sc, self.vehicle = ax, road_map, scenario, vehicle
        self.window, self.draw_map_fn = float(window), draw_map_fn
        self.start = scenario.history_steps
        pos, (w_in, h_in) = ax.get_position(), ax.figure.get_size_inches()
        self.aspect = (pos.height * h_in) / (pos.width * w_in)  # view height / width
        self.last = scenario.num_frames - 1
        self.ego = self._bus_track(ego_states)  # (T', 6) absolute frames 0..start+F-1
        self.driven = None if ego_states is None else np.asarray(ego_states, dtype=np.float64)
        self.a_xy, self.a_yaw, self.a_valid = self._agent_tracks(agent_states)
        self.light_stubs, self.light_rows = self._light_geometry()

    # -- data

    def _bus_track(self, ego_states: FloatArray | None) -> FloatArray:
        log = self.sc.ego_log
        if ego_states is None:
            return log
        run = np.asarray(ego_states, dtype=np.float64)
        if run.ndim != 2 or run.shape[1] < 3 or len(run) == 0:
            raise ValueError(f"ego_states has shape {run.shape}, want (F, 6) from 'now'")
        return np.concatenate([log[: self.start, : run.shape[1]], run])

    def _agent_tracks(self, agent_states):
        ag = self.sc.agents
        if agent_states is None:
            return ag.xy, ag.yaw, ag.valid
        xy, yaw, valid = (np.asarray(v) for v in agent_states)
        f = min(xy.shape[1], self.sc.num_frames - self.start)
        out_xy, out_yaw, out_valid = ag.xy.copy(), ag.yaw.copy(), ag.valid.copy()
        out_xy[:, self.start : self.start + f] = xy[:, :f]
        out_yaw[:, self.start : self.start + f] = yaw[:, :f]
        out_valid[:, self.start : self.start + f] = valid[:, :f]
        return out_xy, out_yaw, out_valid

    def _light_geometry(self) -> tuple[list[FloatArray], list[int]]:
        """The first ``LIGHT_STUB`` m of each tracked connector found on the map."""
        stubs, rows = [], []
        for row, lane_id in enumerate(self.sc.light_lane_ids):
            lane = self.map.lanes.get(lane_id)
            if lane is None:
                continue
            c = lane.centerline
            cum = polyline_lengths(c)
            s = np.linspace(0.0, min(LIGHT_STUB, float(cum[-1])), 8)
            stubs.append(np.stack([np.interp(s, cum, c[:, 0]), np.interp(s, cum, c[:, 1])], 1))
            rows.append(row)
        return stubs, rows

    def bus_state(self, frame: int) -> FloatArray:
        return self.ego[int(np.clip(frame, 0, len(self.ego) - 1))]

    def view_at(self, frame: int) -> tuple[float, float, float, float]:
        """The view (``window`` m wide, the axes' shape) around the bus at ``frame``, centred a
        little ahead of it."""
        st = self.bus_state(frame)
        ahead = self.vehicle.center_offset + LOOK_AHEAD * self.window
        cx, cy = st[0] + ahead * np.cos(st[2]), st[1] + ahead * np.sin(st[2])
        hw = self.window / 2
        hh = hw * self.aspect
        return (cx - hw, cy - hh, cx + hw, cy + hh)

    # -- drawing

    def draw_static(
        self,
        bounds,
        *,
        legend: bool,
        plans: bool = False,
        driven: bool | None = None,
        small: bool = False,
    ) -> None:
        from matplotlib.collections import LineCollection, PolyCollection

        ax = self.ax
        ax.set_facecolor("#f1f3f5")
        pad = 10.0
        padded = (bounds[0] - pad, bounds[1] - pad, bounds[2] + pad, bounds[3] + pad)
        map_drawer(self.draw_map_fn)(ax, self.map, bounds=padded)
        lw = 0.6 if small else 1.0
        ref = self.sc.reference.xy
        ax.plot(
            ref[:, 0],
            ref[:, 1],
            color=ROUTE_COLOR,
            lw=7 * lw,
            alpha=0.18,
            solid_capstyle="round",
            zorder=1.5,
        )
        log = self.sc.ego_log[self.start :]
        ax.plot(log[:, 0], log[:, 1], color=EXPERT_COLOR, lw=1.3 * lw, ls=(0, (5, 3)), zorder=2.0)
        if self.driven is not None:
            ax.plot(
                self.driven[:, 0],
                self.driven[:, 1],
                color=BUS_COLOR,
                lw=2.2 * lw,
                alpha=0.9,
                zorder=2.5,
                solid_capstyle="round",
            )
        self.trails = LineCollection([], linewidths=1.6 * lw, zorder=3.0, capstyle="round")
        self.boxes = PolyCollection([], linewidths=0.8 * lw, zorder=4.0)
        self.fronts = LineCollection([], colors="#212529", linewidths=1.4 * lw, zorder=4.1)
        self.dots = ax.scatter(np.zeros(0), np.zeros(0), s=22 * lw, linewidths=0.8, zorder=4.2)
        self.lights = LineCollection([], linewidths=4.5 * lw, zorder=4.5, capstyle="round")
        self.light_marks = ax.scatter(
            np.zeros(0), np.zeros(0), s=36 * lw, edgecolors="#212529", linewidths=0.8, zorder=4.7
        )
        self.ghost = PolyCollection(
            [],
            facecolors="none",
            edgecolors=EXPERT_COLOR,
            linewidths=1.0 * lw,
            linestyles="--",
            zorder=4.8,
        )
        self.bus = PolyCollection(
            [],
            facecolors=BUS_COLOR,
            edgecolors="#3c096c",
            linewidths=1.4 * lw,
            alpha=0.95,
            zorder=5.0,
        )
        (self.windscreen,) = ax.plot(
            [], [], color="white", lw=2.0 * lw, zorder=5.1, solid_capstyle="butt"
        )
        (self.plan,) = ax.plot([], [], color=PLAN_COLOR, lw=2.0 * lw, ls=(0, (1, 1.2)), zorder=6.0)
        (self.plan_ticks,) = ax.plot([], [], "o", color=PLAN_COLOR, ms=3.5 * lw, zorder=6.1)
        for art in (self.trails, self.boxes, self.fronts, self.lights, self.ghost, self.bus):
            ax.add_collection(art)
        self.clock = ax.text(
            0.99,
            0.01,
            "",
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=7 if small else 9,
            zorder=10,
            family="monospace",
            bbox=dict(facecolor="white", alpha=0.8, edgecolor="none", pad=2),
        )
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():
            spine.set_color("#adb5bd")
        _scale_bar(ax, small)
        if legend:
            self._legend(small, plans, self.driven is not None if driven is None else driven)

    def show(self, frame: int, planned: FloatArray | None, view=None) -> None:
        f = int(np.clip(frame, 0, self.last))
        view = self.view_at(f) if view is None else view
        margin = 15.0
        x0, y0, x1, y1 = view[0] - margin, view[1] - margin, view[2] + margin, view[3] + margin

        # Agents at f, only those near the view.
        xy, yaw, valid = self.a_xy[:, f], self.a_yaw[:, f], self.a_valid[:, f]
        with np.errstate(invalid="ignore"):
            near = valid & (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
        idx = np.flatnonzero(near)
        size = self.sc.agents.size[idx]
        corners = box_corners(xy[idx, 0], xy[idx, 1], yaw[idx], size[:, 0], size[:, 1])
        kinds = self.sc.agents.kind[idx]
        base = np.array([_rgba(AGENT_COLORS[int(k)]) for k in kinds]).reshape(-1, 4)
        face = base.copy()
        face[:, 3] = 0.85
        edge = base * [0.55, 0.55, 0.55, 1.0]
        self.boxes.set_verts(list(corners))
        # matplotlib's ColorType stub omits the (N, 4) RGBA array that the method accepts.
        self.boxes.set_facecolor(face)  # type: ignore[arg-type]
        self.boxes.set_edgecolor(edge)
        small = size.max(1) < SMALL_AGENT  # pedestrians, cones: a dot marks them at any zoom
        self.dots.set_offsets(xy[idx[small]].reshape(-1, 2))
        self.dots.set_facecolor(face[small])
        self.dots.set_edgecolor(edge[small])
        moving = idx[(kinds == AGENT_VEHICLE) | (kinds == AGENT_BICYCLE)]  # front edge drawn
        mc = box_corners(
            xy[moving, 0],
            xy[moving, 1],
            yaw[moving],
            self.sc.agents.size[moving, 0],
            self.sc.agents.size[moving, 1],
        )
        self.fronts.set_segments(list(mc[:, [0, 3]]))

        # Trails: the last TRAIL_FRAMES frames, fading out into the past.
        f0 = max(0, f - TRAIL_FRAMES)
        if f > f0 and len(idx):
            txy = self.a_xy[idx, f0 : f + 1]  # (n, W, 2)
            tv = self.a_valid[idx, f0 : f + 1]
            seg = np.stack([txy[:, :-1], txy[:, 1:]], 2)  # (n, W-1, 2, 2)
            ok = tv[:, :-1] & tv[:, 1:]
            w = seg.shape[1]
            alpha = np.linspace(0.05, 0.7, w)[None].repeat(len(idx), 0)
            colors = np.repeat(base[:, None], w, 1).copy()
            colors[..., 3] = alpha
            self.trails.set_segments(list(seg[ok]))
            self.trails.set_color(colors[ok])
        else:
            self.trails.set_segments([])

        # Lights at f.
        if self.light_stubs:
            states = self.sc.light_states[self.light_rows, f]
            cols = [LIGHT_COLORS.get(int(s), LIGHT_COLORS[LIGHT_UNKNOWN]) for s in states]
            self.lights.set_segments(self.light_stubs)
            self.lights.set_color(cols)
            self.light_marks.set_offsets(np.array([stub[0] for stub in self.light_stubs]))
            self.light_marks.set_facecolor(cols)

        # The bus, and the expert's bus as a dashed ghost when they differ.
        st = self.bus_state(f)
        c = footprint_corners(st[None, :3], self.vehicle)[0]  # FL, RL, RR, FR
        self.bus.set_verts([c])
        back = (c[1] - c[0]) / self.vehicle.length  # unit vector towards the rear
        side = (c[3] - c[0]) / self.vehicle.width  # unit vector left -> right
        screen = c[[0, 3]] + 0.7 * back + np.array([[0.3], [-0.3]]) * side
        self.windscreen.set_data(screen[:, 0], screen[:, 1])
        expert = self.sc.ego_log[f]
        show_ghost = self.driven is not None and np.hypot(*(expert[:2] - st[:2])) > 0.5
        self.ghost.set_verts(
            [footprint_corners(expert[None, :3], self.vehicle)[0]] if show_ghost else []
        )

        # The plan.
        if planned is not None:
            p = np.asarray(planned, dtype=np.float64)
            line = np.concatenate([st[None, :2], p[:, :2]])
            self.plan.set_data(line[:, 0], line[:, 1])
            ticks = p[9::10, :2]  # one dot per second
            self.plan_ticks.set_data(ticks[:, 0], ticks[:, 1])
        else:
            self.plan.set_data([], [])
            self.plan_ticks.set_data([], [])

        t = (f - self.start) * self.sc.dt
        v = st[3] if len(st) > 3 else float("nan")
        self.clock.set_text(f"t={t:+5.1f} s  frame {f}/{self.last}  v={v:4.1f} m/s")
        self.ax.set_xlim(view[0], view[2])
        self.ax.set_ylim(view[1], view[3])
        self.ax.set_aspect("equal", adjustable="box")  # the view already has the axes' shape

    def _legend(self, small: bool, plans: bool, driven: bool) -> None:
        from matplotlib.artist import Artist
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        present = set(np.unique(self.sc.agents.kind).tolist())
        handles: list[Artist] = [
            Patch(facecolor=BUS_COLOR, edgecolor="#3c096c", label="bus (12 m)")
        ]
        handles += [
            Patch(facecolor=AGENT_COLORS[k], edgecolor="#212529", label=AGENT_KIND_NAMES[k])
            for k in sorted(AGENT_COLORS)
            if k in present
        ]
        if driven:
            handles.append(Line2D([], [], color=BUS_COLOR, lw=2.2, label="driven"))
        handles.append(Line2D([], [], color=EXPERT_COLOR, lw=1.3, ls=(0, (5, 3)), label="expert"))
        if plans:
            handles.append(Line2D([], [], color=PLAN_COLOR, lw=2.0, ls=(0, (1, 1.2)), label="plan"))
        if self.light_stubs:  # neutral: the colour on the map is the light's state
            handles.append(
                Line2D(
                    [],
                    [],
                    color="#ced4da",
                    lw=4,
                    marker="o",
                    mfc="white",
                    mec="#212529",
                    label="signal: green / yellow / red",
                )
            )
        self.ax.legend(
            handles=handles,
            loc="upper left",
            fontsize=6 if small else 8,
            framealpha=0.88,
            borderpad=0.5,
            handlelength=1.8,
        )


# ---- helpers -------------------------------------------------------------------------------


def _figure(width_px: int, height_px: int, dpi: int = 100):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi, facecolor="white")
    return fig, FigureCanvasAgg(fig)


def _save_png(fig, canvas, out_png: str | os.PathLike[str]) -> Path:
    """Write the figure atomically (``dtccl.atomic``)."""
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out) as f:
        canvas.print_png(f)
    return out


def _titles(fig, sc: Scenario, title: str | None, width_px: int, attribution: str) -> None:
    """Title (``title`` or kind @ place), a subtitle with the scenario id, the map credit."""
    where = f"{sc.kind} @ {sc.place or '-'}"
    fs = 12 if width_px >= 700 else 10
    fig.text(
        0.5,
        0.988,
        _fit(title or where, width_px, fs),
        ha="center",
        va="top",
        fontsize=fs,
        weight="bold",
    )
    sub = f"{where}  ·  {sc.id}" if title else f"{sc.id}  ·  {sc.network}"
    fig.text(
        0.5,
        0.952,
        _fit(sub, width_px, fs - 3),
        ha="center",
        va="top",
        fontsize=fs - 3,
        color="#495057",
    )
    if attribution:
        fig.text(
            0.5,
            0.004,
            _fit(attribution, width_px, 6),
            ha="center",
            va="bottom",
            fontsize=6,
            color="#495057",
        )


def _fit(text: str, width_px: int, fontsize: float) -> str:
    """``text`` shortened in the middle to fit ``width_px`` (~0.6 em per character)."""
    room = int(width_px / (0.62 * fontsize * 100 / 72))
    if len(text) <= room:
        return text
    keep = max(room - 1, 2)
    return text[: keep - keep // 2] + "…" + text[len(text) - keep // 2 :]


def _metrics_box(ax, metrics: Mapping[str, Any]) -> None:
    rows = []
    for k, v in metrics.items():
        if isinstance(v, bool | np.bool_):
            text = "yes" if v else "no"
        elif isinstance(v, float | np.floating):
            text = f"{v:.3f}"
        else:
            text = str(v)
        rows.append((str(k), text))
    kw = max(len(k) for k, _ in rows)
    vw = max(len(v) for _, v in rows)
    ax.text(
        0.99,
        0.99,
        "\n".join(f"{k:<{kw}}  {v:>{vw}}" for k, v in rows),
        transform=ax.transAxes,
        ha="right",
        va="top",
        multialignment="left",
        fontsize=7,
        family="monospace",
        zorder=10,
        bbox=dict(facecolor="white", alpha=0.88, edgecolor="#adb5bd", pad=4),
    )


def _scale_bar(ax, small: bool) -> None:
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    bar = AnchoredSizeBar(
        ax.transData,
        SCALE_BAR,
        f"{SCALE_BAR:.0f} m",
        "lower left",
        pad=0.5,
        sep=3,
        frameon=True,
        size_vertical=0.8,
        fontproperties={"size": 7 if small else 8},
    )
    bar.patch.set_alpha(0.8)
    bar.patch.set_edgecolor("none")
    ax.add_artist(bar)


def _rgba(color: str) -> tuple[float, float, float, float]:
    from matplotlib.colors import to_rgba

    return to_rgba(color)


def map_drawer(draw_map_fn: DrawMapFn | None) -> DrawMapFn:
    """``draw_map_fn`` if given, else the world's ``draw_map``, else ``draw_map_simple``
    where the world's renderer cannot be imported."""
    if draw_map_fn is not None:
        return draw_map_fn
    try:
        from dtccl.world.render import draw_map
    except ImportError:
        return draw_map_simple
    return draw_map


def draw_map_simple(ax, road_map: RoadMap, bounds=None):
    """A plain map layer (the fallback for ``draw_map``): drivable area, lane lines,
    junctions, crosswalks, stop lines, road edges and guardrails, clipped to ``bounds``."""
    from matplotlib.collections import LineCollection, PolyCollection

    def within(items: list[FloatArray]) -> list[FloatArray]:
        if bounds is None:
            return items
        x0, y0, x1, y1 = bounds
        return [
            p
            for p in items
            if len(p)
            and p[:, 0].max() >= x0
            and p[:, 0].min() <= x1
            and p[:, 1].max() >= y0
            and p[:, 1].min() <= y1
        ]

    lanes = list(road_map.lanes.values())
    ax.add_collection(
        PolyCollection(
            within([j.polygon for j in road_map.junctions]),
            facecolors="#dcdcdc",
            edgecolors="none",
            zorder=0.5,
        )
    )
    ax.add_collection(
        PolyCollection(
            within([ln.polygon for ln in lanes]),
            facecolors="#d4d4d4",
            edgecolors="#d4d4d4",
            linewidths=0.5,
            zorder=0.6,
        )
    )
    lines = [
        b for ln in lanes if not ln.is_connector for b in (ln.left_boundary, ln.right_boundary)
    ]
    ax.add_collection(
        LineCollection(
            within(lines), colors="white", linewidths=1.0, linestyles=(0, (4, 3)), zorder=0.9
        )
    )
    ax.add_collection(
        PolyCollection(
            within([c.polygon for c in road_map.crosswalks]),
            facecolors="#fafafa",
            edgecolors="#9e9e9e",
            hatch="////",
            linewidths=0.5,
            zorder=1.0,
        )
    )
    ax.add_collection(
        LineCollection(
            within([s.points for s in road_map.stop_lines]),
            colors="#222222",
            linewidths=2.0,
            zorder=1.2,
        )
    )
    edges = [e.points for e in road_map.road_edges if e.kind != "guardrail"]
    rails = [e.points for e in road_map.road_edges if e.kind == "guardrail"]
    ax.add_collection(LineCollection(within(edges), colors="#555555", linewidths=1.2, zorder=1.1))
    ax.add_collection(LineCollection(within(rails), colors="#e8590c", linewidths=3.0, zorder=1.3))
    view = bounds if bounds is not None else road_map.bounds
    ax.set_xlim(view[0], view[2])
    ax.set_ylim(view[1], view[3])
    ax.set_aspect("equal", adjustable="datalim")
    return ax
