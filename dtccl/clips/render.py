"""A picture of a clip: the scene at the takeover with the driven path and both plans.

Built on ``dtccl.render.render_scenario``: the bus's drive from the replay start is the
"driven" path (solid), the learned planner's plan at the frame is the dotted "plan", and the
human's plan is drawn on top through the map-layer hook (dash-dot orange, listed in the box of
values with the frame, status and trigger).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from dtccl.clips.record import STATUS_NAMES, ClipRecord, trigger_names
from dtccl.world.map.types import RoadMap

HUMAN_PLAN_COLOR = "#f76707"


def _title(record: ClipRecord) -> str:
    m = record.metadata
    where = m.place or record.scenario.kind
    reason = m.trigger_reason or "no trigger"
    return f"bus {m.bus_id or '?'} · {m.route} · {where} · {reason}"


def render_clip(
    record: ClipRecord,
    out_png: str | os.PathLike[str],
    *,
    frame: int | None = None,
    road_map: RoadMap | None = None,
    size_px: int = 800,
) -> Path:
    """Write a PNG of ``record`` at clip frame ``frame`` (default: the takeover frame).

    ``road_map``: the map underneath (default: the record's network, loaded by name).
    Returns the path."""
    from dtccl.render import render_scenario

    sc = record.scenario
    f = record.metadata.takeover_frame if frame is None else int(frame)
    if not 0 <= f < record.num_frames:
        raise ValueError(f"frame {f} outside the clip's frames [0, {record.num_frames})")
    if road_map is None:
        from dtccl.world.catalogue.networks import load_network

        road_map = load_network(sc.network)  # UnknownNetworkError names the network
    planner = record.planner_plans[f]
    human = record.human_plans[f]
    ego_now = sc.ego_log[f]

    try:
        from dtccl.world.render import draw_map as base_layer
    except ImportError:  # the same fallback render_scenario uses
        from dtccl.render import draw_map_simple as base_layer

    def draw_map(ax, road_map, bounds=None):
        base_layer(ax, road_map, bounds=bounds)
        if np.all(np.isfinite(human)):
            line = np.concatenate([ego_now[None, :2], human[:, :2]])
            ax.plot(line[:, 0], line[:, 1], color=HUMAN_PLAN_COLOR, lw=2.0, ls="-.", zorder=5.9)
            ax.plot(human[9::10, 0], human[9::10, 1], "s", color=HUMAN_PLAN_COLOR, ms=3, zorder=5.9)
        return ax

    info = {
        "frame": f"{f} / {record.num_frames - 1}",
        "status": STATUS_NAMES[int(record.status[f])],
        "trigger": "+".join(trigger_names(int(record.trigger[f]))) or "-",
        "plan (dotted)": "planner" if np.all(np.isfinite(planner)) else "none",
        "human plan": "orange -." if np.all(np.isfinite(human)) else "none",
        "policy": record.metadata.policy_version or "-",
    }
    return render_scenario(
        road_map,
        sc,
        out_png,
        ego_states=sc.ego_log[sc.history_steps :],
        planned=planner if np.all(np.isfinite(planner)) else None,
        frame=f,
        title=_title(record),
        draw_map_fn=draw_map,
        metrics=info,
        size_px=size_px,
    )
