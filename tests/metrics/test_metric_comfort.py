"""ego_is_comfortable: each bound just inside and just outside.

The signals are built so that the filtered values are exact: constant or linear accelerations
(Savitzky-Golay fits of degree >= 1 reproduce them exactly, even windows included), constant
yaw rates, quadratic yaw. With the bus, the centre is d = 2.6 m ahead of the rear axle:
a_lon = dv/dt - omega^2 d, a_lat = v omega + alpha d.
"""

from __future__ import annotations

import numpy as np
import pytest
from metric_scenes import DT, ego_states, make_input, two_lane_road

from dtccl.metrics import build_context
from dtccl.metrics.common import savgol
from dtccl.metrics.ego_is_comfortable import comfort_signals, ego_is_comfortable


@pytest.fixture(scope="module")
def road():
    return two_lane_road()


def _run(road, v, yaw):
    """Ego states from per-frame speed and yaw, positions integrated at the rear axle."""
    v, yaw = np.asarray(v, dtype=np.float64), np.asarray(yaw, dtype=np.float64)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(yaw[:-1]) * DT)])
    y = np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(yaw[:-1]) * DT)])
    inp = make_input(ego_states(x, y, yaw, v), road)
    return ego_is_comfortable(inp, build_context(inp))


def _t(n):
    return np.arange(n) * DT


# Each case: (check name, value just inside, value just outside, builder(value) -> (v, yaw),
# whether the inside case is comfortable overall).
def _lon_accel(a):
    # 3 s at constant acceleration a from 5 m/s (or from 15 m/s when braking): a_lon = a.
    t = _t(31)
    return (5.0 if a > 0 else 15.0) + a * t, np.zeros_like(t)


def _lat_accel(omega):
    # 10 m/s at constant yaw rate omega: a_lat = 10 omega (alpha = 0); a_lon = -2.6 omega^2.
    t = _t(31)
    return np.full_like(t, 10.0), omega * t


def _yaw_rate(omega):
    # 1 m/s at constant yaw rate: a_lat = omega, a_lon = -2.6 omega^2 (-2.3 at 0.94).
    t = _t(31)
    return np.full_like(t, 1.0), omega * t


def _yaw_accel(alpha):
    # Standing, yaw = -0.85 t + alpha t^2 / 2 over 10 frames (0.9 s): omega from -0.85 to
    # -0.85 + 0.9 alpha (~0.88), within 0.95. (The centre then sees alpha d = 5 m/s^2 sideways:
    # for a bus the lateral bound binds first, so only the yaw_accel check is compared.)
    t = _t(10)
    return np.zeros_like(t), -0.85 * t + 0.5 * alpha * t**2


def _lon_jerk(j):
    # 12 frames (1.1 s, jerk window 15 -> 12), a = -2.2 + j t: v = 5 - 2.2 t + j t^2 / 2.
    # a stays in [-2.2, 2.35] (inside the accel bounds); |jerk| = j (|a| kinks at a = 0).
    t = _t(12)
    return 5.0 - 2.2 * t + 0.5 * j * t**2, np.zeros_like(t)


def _jerk(j):
    # 12 frames, a = 0.1 + j t > 0, so |a| = a and d|a|/dt = j exactly. (a reaches 9.3 m/s^2
    # and lon jerk = j > 4.13: only the jerk check is compared.)
    t = _t(12)
    return 5.0 + 0.1 * t + 0.5 * j * t**2, np.zeros_like(t)


CASES = [
    ("max_lon_accel", 2.39, 2.41, _lon_accel, True),
    ("min_lon_accel", -4.04, -4.06, _lon_accel, True),
    ("lat_accel", 0.488, 0.490, _lat_accel, True),  # a_lat = 4.88 / 4.90 vs 4.89
    ("yaw_rate", 0.94, 0.96, _yaw_rate, True),
    ("yaw_accel", 1.92, 1.94, _yaw_accel, False),
    ("lon_jerk", 4.12, 4.14, _lon_jerk, True),
    ("jerk", 8.36, 8.38, _jerk, False),
]


@pytest.mark.parametrize(("check", "inside", "outside", "build", "all_ok"), CASES)
def test_comfort_bound_inside_and_outside(road, check, inside, outside, build, all_ok):
    res_in = _run(road, *build(inside))
    res_out = _run(road, *build(outside))
    assert res_in.details["checks"][check] is True
    assert res_out.details["checks"][check] is False
    assert res_out.value == 0.0
    if all_ok:
        assert res_in.value == 1.0, res_in.details
        # and the outside case fails only this check
        failed = [k for k, ok in res_out.details["checks"].items() if not ok]
        assert failed == [check]


def test_comfort_signals_are_exact_on_polynomials(road):
    # lon_jerk case with j = 4.12: the filtered a_lon is -2.2 + 4.12 t and the jerk 4.12.
    v, yaw = _lon_jerk(4.12)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    s = comfort_signals(make_input(ego_states(x, 0.0, yaw, v), road))
    np.testing.assert_allclose(s["lon_accel"], -2.2 + 4.12 * _t(12), atol=1e-9)
    np.testing.assert_allclose(s["lon_jerk"], 4.12, atol=1e-9)


def test_savgol_even_window_is_centred_and_exact():
    # y = 0.3 t^2 + t on 30 samples: the even window (8) reproduces it and its derivatives.
    t = _t(30)
    y = 0.3 * t**2 + t
    np.testing.assert_allclose(savgol(y, 8, 2), y, atol=1e-12)
    np.testing.assert_allclose(savgol(y, 8, 2, deriv=1, delta=DT), 0.6 * t + 1.0, atol=1e-9)
    # A window longer than the run shrinks to the run (largest valid window).
    np.testing.assert_allclose(savgol(y[:6], 15, 2, deriv=1, delta=DT), 0.6 * t[:6] + 1, atol=1e-9)
    with pytest.raises(ValueError, match="cannot fit"):
        savgol(y[:2], 8, 2)


def test_comfort_too_short_is_invalid(road):
    res = _run(road, [5.0, 5.0, 5.0], [0.0, 0.0, 0.0])
    assert not res.valid


def test_straight_constant_speed_is_comfortable(road):
    res = _run(road, np.full(151, 8.0), np.zeros(151))
    assert res.value == 1.0 and all(res.details["checks"].values())


# --- what the result says, and the footprint centre's accelerations ------------------------


def test_comfort_result_names_itself_and_reports_checks_and_extremes(road):
    t = np.arange(41) * DT
    inp = make_input(ego_states(5.0 * t, 0.0, 0.0, 5.0), road)
    res = ego_is_comfortable(inp, build_context(inp))
    assert (res.name, res.value, res.valid) == ("ego_is_comfortable", 1.0, True)
    names = {
        "min_lon_accel",
        "max_lon_accel",
        "lat_accel",
        "jerk",
        "lon_jerk",
        "yaw_rate",
        "yaw_accel",
    }
    assert set(res.details) == {"checks", "extremes"}
    assert set(res.details["checks"]) == names and all(res.details["checks"].values())
    assert set(res.details["extremes"]) == names
    assert res.details["extremes"]["max_lon_accel"] == pytest.approx(0.0, abs=1e-9)


def test_comfort_needs_four_frames(road):
    three = make_input(ego_states(np.arange(3) * 0.5, 0.0, 0.0, 5.0), road)
    res = ego_is_comfortable(three, build_context(three))
    assert (res.name, res.value, res.valid) == ("ego_is_comfortable", 0.0, False)
    assert res.details == {"reason": "fewer than 4 frames"}
    four = make_input(ego_states(np.arange(4) * 0.5, 0.0, 0.0, 5.0), road)
    assert ego_is_comfortable(four, build_context(four)).valid


def test_the_accelerations_are_the_footprint_centres(road):
    # Turning at a constant 0.3 rad/s at 5 m/s: at the centre, d = center_offset ahead of the
    # rear axle, the longitudinal acceleration is -omega^2 d; yaw growing as 0.5 alpha t^2
    # (alpha = 0.1 rad/s^2) adds alpha d sideways: lat = v alpha t + alpha d, 2.26 m/s^2 at
    # t = 4 s (d = 2.6 m).
    from dtccl.vehicle import BUS

    d = BUS.center_offset
    t = np.arange(41) * DT
    steady = make_input(ego_states(5.0 * t, 0.0, 0.3 * t, 5.0), road)
    lon = comfort_signals(steady)["lon_accel"]
    np.testing.assert_allclose(lon, -(0.3**2) * d, atol=1e-9)
    ramp = make_input(ego_states(5.0 * t, 0.0, 0.05 * t**2, 5.0), road)
    lat = comfort_signals(ramp)["lat_accel"]
    np.testing.assert_allclose(lat, 5.0 * 0.1 * t + 0.1 * d, atol=1e-9)
    assert lat[-1] == pytest.approx(2.26, abs=1e-9)


def test_comfort_filters_with_the_thresholds_it_is_given(road):
    from dataclasses import replace

    from dtccl.metrics.config import DEFAULT_THRESHOLDS

    # A speed step: the filter window decides how sharp the acceleration peak is.
    v = np.where(np.arange(41) < 20, 5.0, 6.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    inp = make_input(ego_states(x, 0.0, 0.0, v), road)
    wide = replace(DEFAULT_THRESHOLDS, accel_window=16)
    got = ego_is_comfortable(inp, build_context(inp), wide).details["extremes"]["max_lon_accel"]
    assert got == pytest.approx(float(comfort_signals(inp, wide)["lon_accel"].max()))
    assert got != pytest.approx(float(comfort_signals(inp)["lon_accel"].max()))
