"""Stage 1, the route frame: the batch's cleaned route reference (``RouteFrame``), kept
between calls while the reference does not change."""

from __future__ import annotations

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.planners.route_frame import RouteFrame
from dtccl.sim.planner_interface import PlannerInput

_ROUTE_FIELDS = (
    "ref_xy",
    "ref_yaw",
    "ref_s",
    "ref_speed_limit",
    "ref_left_clearance",
    "ref_right_clearance",
    "ref_valid",
    "ref_guardrail_left",
    "ref_guardrail_right",
)
# The route reference of a batch does not change during a rollout: its cleaned frame (and
# the frame's lookup tables, built on first use) is kept for the next call. An entry is
# used only when every route array equals the one it was built from (a copy is kept, so
# arrays changed in place are noticed); a few entries, most recent last.
_FRAME_CACHE: list[tuple[tuple[np.ndarray, ...], RouteFrame]] = []
_FRAME_CACHE_SIZE = 2


def route_frame(inputs: PlannerInput, ego: FloatArray) -> RouteFrame:
    """``RouteFrame`` of ``inputs``' route reference, from the cache when it is the same."""
    arrays = tuple(np.asarray(getattr(inputs, name)) for name in _ROUTE_FIELDS)
    for i, (key, frame) in enumerate(_FRAME_CACHE):
        if all(
            a.shape == k.shape and a.dtype == k.dtype and np.array_equal(a, k)
            for a, k in zip(arrays, key, strict=True)
        ):
            if i != len(_FRAME_CACHE) - 1:
                _FRAME_CACHE.append(_FRAME_CACHE.pop(i))
            return frame
    frame = RouteFrame.from_input(inputs, ego)
    if not frame.fallback.any():  # fallback rows depend on the ego's pose: not kept
        _FRAME_CACHE.append((tuple(np.array(a, copy=True) for a in arrays), frame))
        del _FRAME_CACHE[:-_FRAME_CACHE_SIZE]
    return frame


def clear_frame_cache() -> None:
    """Forget every kept route frame (the next call builds its frame afresh)."""
    _FRAME_CACHE.clear()
