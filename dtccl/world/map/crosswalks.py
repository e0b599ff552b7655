"""The crosswalks of a map as rectangles: their centroids, long axes and half-widths, computed
once per map (the scenario templates place walkers along them; the learned planner's map
polylines read them)."""

from __future__ import annotations

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.world.map.build import map_memo
from dtccl.world.map.types import RoadMap


def crosswalk_axes(road_map: RoadMap) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per crosswalk: centroid ``(C, 2)``, the two ends of its long axis ``(C, 2, 2)`` and its
    short half-width ``(C,)``; computed once per map."""
    return map_memo(road_map, "crosswalk_axes", lambda: _compute_crosswalk_axes(road_map))


def _compute_crosswalk_axes(road_map: RoadMap) -> tuple[FloatArray, FloatArray, FloatArray]:
    import shapely

    cents, ends, halfw = [], [], []
    for cw in road_map.crosswalks:
        poly = shapely.polygons(cw.polygon)
        rect = np.asarray(shapely.minimum_rotated_rectangle(poly).exterior.coords)[:4]
        e = rect[1:] - rect[:-1]  # edges r0->r1, r1->r2, r2->r3
        lens = np.linalg.norm(e, axis=1)
        if lens[0] >= lens[1]:  # long side r0->r1: the axis runs between the short sides
            a, b, short = (rect[0] + rect[3]) / 2, (rect[0] + rect[3]) / 2 + e[0], lens[1]
        else:
            a, b, short = (rect[0] + rect[1]) / 2, (rect[0] + rect[1]) / 2 + e[1], lens[0]
        cents.append(np.asarray(poly.centroid.coords[0]))
        ends.append(np.stack([a, b]))
        halfw.append(short / 2)
    if not cents:
        return np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0)
    return np.array(cents), np.array(ends), np.array(halfw)
