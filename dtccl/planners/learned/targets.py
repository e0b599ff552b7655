"""The target builder: the expert's future -> ``TARGET_KEYS`` (training only).

Kept apart from ``features`` on purpose: this module reads ground truth, the feature builder
never does. The targets are aligned with the features of the same sample: the trajectory in
the same ego frame, the lateral mode an index into that sample's reference lines
(``REF_POINTS`` / ``REF_MASK``), the longitudinal mode a bin of ``ModelConfig.lon_bin_edges``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from dtccl import TRAJECTORY_STEPS
from dtccl.geometry import FloatArray
from dtccl.planners.learned.batch_keys import (
    REF_MASK,
    REF_POINTS,
    TARGET_LON,
    TARGET_REF,
    TARGET_TRAJECTORY,
)
from dtccl.planners.learned.features import world_to_ego


def build_targets(
    ego_future: FloatArray,
    ego_now: FloatArray,
    features: Mapping[str, np.ndarray],
    lon_bin_edges: Sequence[float],
) -> dict[str, np.ndarray]:
    """``TARGET_TRAJECTORY``, ``TARGET_REF``, ``TARGET_LON`` for ``B`` samples.

    - ``ego_future (B, 80, 3 or 6)``: the expert's rear-axle poses at ``t + 0.1 k``, k = 1..80,
      in the world frame (channels ``EGO_X, EGO_Y, EGO_YAW, ...``)
    - ``ego_now (B, 6)``: the ego state the features were built from (the frame's origin)
    - ``features``: that sample's features (``REF_POINTS``, ``REF_MASK`` are read)
    - ``lon_bin_edges``: increasing distances (m); bin ``i`` holds ``edges[i-1] <= d < edges[i]``

    The lateral mode is the valid reference line with the smallest distance from the target's
    end point to the line (as a polyline through its samples); the longitudinal mode bins
    the arc length travelled along the poses, starting at the rear axle now.
    """
    future = np.asarray(ego_future, dtype=np.float64)
    if future.ndim != 3 or future.shape[1] != TRAJECTORY_STEPS or future.shape[2] < 3:
        raise ValueError(
            f"ego_future has shape {future.shape}, want (B, {TRAJECTORY_STEPS}, 3 or 6)"
        )
    traj = world_to_ego(future, np.asarray(ego_now, dtype=np.float64))  # (B, T, 4)

    ref = np.asarray(features[REF_POINTS], dtype=np.float64)[..., :2]  # (B, R, NR, 2)
    valid = np.asarray(features[REF_MASK], dtype=bool).copy()
    valid[:, 0] = True  # the centre line is always a candidate (the contract makes it valid)
    dist = point_to_polylines(traj[:, -1, :2], ref)  # (B, R)
    target_ref = np.argmin(np.where(valid, dist, np.inf), axis=1)

    steps = np.diff(np.concatenate([np.zeros_like(traj[:, :1, :2]), traj[..., :2]], 1), axis=1)
    travelled = np.sum(np.hypot(steps[..., 0], steps[..., 1]), axis=1)  # (B,)
    edges = np.asarray(lon_bin_edges, dtype=np.float64)
    return {
        TARGET_TRAJECTORY: traj.astype(np.float32),
        TARGET_REF: target_ref.astype(np.int64),
        TARGET_LON: np.digitize(travelled, edges).astype(np.int64),
    }


def point_to_polylines(points: FloatArray, lines: FloatArray) -> FloatArray:
    """Distance ``(B, R)`` from each point ``(B, 2)`` to each polyline ``(B, R, N, 2)``.

    Repeated (padding) samples make zero-length segments, which count as their point.
    """
    if lines.shape[2] == 1:
        return np.linalg.norm(lines[:, :, 0] - points[:, None], axis=-1)
    a = lines[:, :, :-1]  # (B, R, N-1, 2)
    ab = lines[:, :, 1:] - a
    ap = points[:, None, None, :] - a
    len2 = np.sum(ab * ab, -1)
    t = np.clip(np.sum(ap * ab, -1) / np.maximum(len2, 1e-12), 0.0, 1.0)
    gap = ap - t[..., None] * ab
    return np.sqrt(np.min(np.sum(gap * gap, -1), axis=-1))
