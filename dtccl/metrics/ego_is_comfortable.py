"""``ego_is_comfortable``: weight 2.

Signals, from the ego states by finite differences (``numpy.gradient``: central inside,
second-order one-sided at the ends) and Savitzky-Golay filters (``common.savgol``; a window
longer than the run shrinks to the run):

- ``omega = d(unwrap(yaw))/dt``, ``alpha = d(omega)/dt``, ``vdot = dv/dt`` (raw differences);
- acceleration at the footprint centre (nuPlan's ``center_acceleration_2d``), a distance
  ``d = vehicle.center_offset`` ahead of the rear axle, in the body frame (rigid body, no
  slip at the rear axle):  ``a_lon = vdot - omega^2 d``,  ``a_lat = v omega + alpha d``;
  each filtered with poly 2, window 8; ``|a| = hypot(a_lon, a_lat)`` (raw) filtered likewise;
- ``lon_jerk`` / ``jerk``: derivative (poly 2, window 15) of the filtered ``a_lon`` / ``|a|``;
- ``yaw_rate``: derivative (poly 2, window 5) of ``unwrap(yaw)``;
- ``yaw_accel``: second derivative (poly 3, window 5) of ``unwrap(yaw)``.

Value 1 only if every frame satisfies all of
``min_lon_accel < a_lon < max_lon_accel``, ``|a_lat| < max_abs_lat_accel``,
``|jerk| < max_abs_jerk``, ``|lon_jerk| < max_abs_lon_jerk``, ``|yaw_rate| < max_abs_yaw_rate``,
``|yaw_accel| < max_abs_yaw_accel`` (``MetricThresholds``: nuPlan's bounds); else 0.
``details["checks"]`` holds each sub-check.
Invalid for runs of fewer than 4 frames (the yaw-acceleration cubic needs 4 samples).

For a 12 m bus the centre sits 2.6 m ahead of the rear axle, so a yaw acceleration at
nuPlan's bound (1.93 rad/s^2) alone already means ``alpha d = 5.0 m/s^2`` lateral at the
centre: the lateral bound binds before the yaw-acceleration bound does.
"""

from __future__ import annotations

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.metrics.common import savgol
from dtccl.metrics.config import DEFAULT_THRESHOLDS, EGO_IS_COMFORTABLE, MetricThresholds
from dtccl.metrics.inputs import MetricInput, MetricResult
from dtccl.metrics.map_context import EgoMapContext
from dtccl.world.scenes.types import EGO_V, EGO_YAW

MIN_FRAMES = 4


def _diff(x: FloatArray, dt: float) -> FloatArray:
    return np.gradient(x, dt, edge_order=2 if len(x) >= 3 else 1)


def comfort_signals(inp: MetricInput, th: MetricThresholds = DEFAULT_THRESHOLDS) -> dict:
    """Filtered comfort signals ``(T,)`` by name (see the module docstring)."""
    dt = inp.dt
    yaw = np.unwrap(inp.ego_states[:, EGO_YAW])
    v = inp.ego_states[:, EGO_V]
    omega = _diff(yaw, dt)
    alpha = _diff(omega, dt)
    d = inp.vehicle.center_offset
    a_lon_raw = _diff(v, dt) - omega**2 * d
    a_lat_raw = v * omega + alpha * d
    a_lon = savgol(a_lon_raw, th.accel_window, th.accel_poly)
    a_lat = savgol(a_lat_raw, th.accel_window, th.accel_poly)
    a_mag = savgol(np.hypot(a_lon_raw, a_lat_raw), th.accel_window, th.accel_poly)
    return {
        "lon_accel": a_lon,
        "lat_accel": a_lat,
        "jerk": savgol(a_mag, th.jerk_window, th.jerk_poly, deriv=1, delta=dt),
        "lon_jerk": savgol(a_lon, th.jerk_window, th.jerk_poly, deriv=1, delta=dt),
        "yaw_rate": savgol(yaw, th.yaw_rate_window, th.yaw_rate_poly, deriv=1, delta=dt),
        "yaw_accel": savgol(yaw, th.yaw_accel_window, th.yaw_accel_poly, deriv=2, delta=dt),
    }


def ego_is_comfortable(
    inp: MetricInput, ctx: EgoMapContext, th: MetricThresholds = DEFAULT_THRESHOLDS
) -> MetricResult:
    """1 if all six comfort bounds hold at every frame (see the module docstring)."""
    if inp.num_frames < MIN_FRAMES:
        return MetricResult(
            EGO_IS_COMFORTABLE, 0.0, False, {"reason": f"fewer than {MIN_FRAMES} frames"}
        )
    s = comfort_signals(inp, th)
    lon = s["lon_accel"]
    checks = {
        "min_lon_accel": bool(np.all(lon > th.min_lon_accel)),
        "max_lon_accel": bool(np.all(lon < th.max_lon_accel)),
        "lat_accel": bool(np.all(np.abs(s["lat_accel"]) < th.max_abs_lat_accel)),
        "jerk": bool(np.all(np.abs(s["jerk"]) < th.max_abs_jerk)),
        "lon_jerk": bool(np.all(np.abs(s["lon_jerk"]) < th.max_abs_lon_jerk)),
        "yaw_rate": bool(np.all(np.abs(s["yaw_rate"]) < th.max_abs_yaw_rate)),
        "yaw_accel": bool(np.all(np.abs(s["yaw_accel"]) < th.max_abs_yaw_accel)),
    }
    extremes = {
        "min_lon_accel": float(lon.min()),
        "max_lon_accel": float(lon.max()),
        **{k: float(np.abs(s[k]).max()) for k in ("lat_accel", "jerk", "lon_jerk")},
        **{k: float(np.abs(s[k]).max()) for k in ("yaw_rate", "yaw_accel")},
    }
    return MetricResult(
        EGO_IS_COMFORTABLE,
        1.0 if all(checks.values()) else 0.0,
        True,
        {"checks": checks, "extremes": extremes},
    )
