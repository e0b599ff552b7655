"""A picture of a triplet: anchor | positive | negative, side by side, at the clip frame.

Each panel is ``dtccl.render.render_scenario`` of the variant's scene at "now": the bus, the
agents with their 2 s trails, the lights, and the variant's plan (dashed: the human's plan
for the anchor, the expert's recovery for the positive, the anchor's plan carried into the
negative). On top, through the map-layer hook: agents the operator removed (grey dashed
outlines where they were), an inserted agent (red ring), the anchor's bus where an
operator moved it (dashed outline). A box lists the operator, its parameters and the safety
checker's verdict. The three panels are joined into one PNG, written atomically.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.geometry import box_corners
from dtccl.vehicle import BUS, footprint_corners
from dtccl.world.map.types import RoadMap
from services.augment.negatives import INSERTED_ID
from services.augment.triplets import Triplet, Variant

REMOVED_COLOR = "#868e96"
INSERTED_COLOR = "#e03131"
GHOST_COLOR = "#7048e8"


def _short(value: Any) -> str:
    if isinstance(value, list | tuple):
        if len(value) > 4 and all(isinstance(v, str) for v in value):
            return f"{len(value)} agents"
        return "[" + ", ".join(_short(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def _info(v: Variant) -> dict[str, str]:
    failed = list(v.check.get("failed", []))
    info = {
        "operator": v.operator,
        "checker": "pass" if not failed else "fails " + "+".join(failed),
    }
    for key, value in v.params.items():
        info[key] = _short(value)
    if v.tries > 1:
        info["tries"] = str(v.tries)
    return info


def _overlay(anchor: Variant, v: Variant, base_layer):
    """A map layer that also draws what the operator changed relative to the anchor."""
    h = anchor.scenario.history_steps
    a_ag, v_ag = anchor.scenario.agents, v.scenario.agents
    gone = [i for i, a in enumerate(a_ag.ids) if a not in set(v_ag.ids) and a_ag.valid[i, h]]
    added = [i for i, a in enumerate(v_ag.ids) if a == INSERTED_ID]
    moved = np.hypot(*(anchor.scenario.ego_log[h, :2] - v.scenario.ego_log[h, :2])) > 1e-6
    moved |= abs(anchor.scenario.ego_log[h, 2] - v.scenario.ego_log[h, 2]) > 1e-6

    def draw_map(ax, road_map, bounds=None):
        base_layer(ax, road_map, bounds=bounds)
        for i in gone:
            c = box_corners(
                a_ag.xy[i, h, 0], a_ag.xy[i, h, 1], a_ag.yaw[i, h], a_ag.size[i, 0], a_ag.size[i, 1]
            )
            ring = np.concatenate([c, c[:1]])
            ax.plot(ring[:, 0], ring[:, 1], color=REMOVED_COLOR, lw=1.2, ls="--", zorder=4.9)
        for i in added:
            ax.scatter(
                [v_ag.xy[i, h, 0]],
                [v_ag.xy[i, h, 1]],
                s=420,
                facecolors="none",
                edgecolors=INSERTED_COLOR,
                linewidths=2.0,
                zorder=4.9,
            )
        if moved:
            c = footprint_corners(anchor.scenario.ego_log[h, :3][None], BUS)[0]
            ring = np.concatenate([c, c[:1]])
            ax.plot(ring[:, 0], ring[:, 1], color=GHOST_COLOR, lw=1.2, ls="--", zorder=5.2)
        return ax

    return draw_map


def render_triplet(
    triplet: Triplet,
    out_png: str | os.PathLike[str],
    *,
    road_map: RoadMap | None = None,
    panel_px: int = 560,
    window: float = 90.0,
) -> Path:
    """Write ``anchor | positive | negative`` of ``triplet`` as one PNG; returns its path."""
    from PIL import Image

    from dtccl.render import render_scenario

    anchor = triplet.anchor
    if road_map is None:
        from dtccl.world.catalogue.networks import load_network

        road_map = load_network(anchor.scenario.network)
    try:
        from dtccl.world.render import draw_map as base_layer
    except ImportError:  # the fallback render_scenario uses
        from dtccl.render import draw_map_simple as base_layer
    titles = {
        "anchor": f"anchor · {triplet.clip_id} · frame {triplet.frame}",
        "positive": f"positive · {triplet.positive.operator}",
        "negative": f"negative · {triplet.negative.operator}",
    }
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".augment-render-", dir=out.parent) as tmp:
        panels = []
        for v in triplet.variants():
            path = Path(tmp) / f"{v.role}.png"
            render_scenario(
                road_map,
                v.scenario,
                path,
                title=titles[v.role],
                draw_map_fn=_overlay(anchor, v, base_layer),
                planned=v.plan,
                metrics=_info(v),
                size_px=panel_px,
                window=window,
            )
            with Image.open(path) as img:
                panels.append(img.convert("RGB"))
        sheet = Image.new(
            "RGB", (sum(p.width for p in panels), max(p.height for p in panels)), "white"
        )
        x = 0
        for p in panels:
            sheet.paste(p, (x, 0))
            x += p.width
        part = Path(tmp) / "sheet.png"
        sheet.save(part, format="PNG", optimize=True)
        os.replace(part, out)
    return out


__all__ = ["render_triplet"]
