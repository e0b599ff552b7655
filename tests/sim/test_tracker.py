"""LQRTracker on the kinematic bus: straight, arc, lane change, stop, offsets, batching."""

from __future__ import annotations

import numpy as np
import pytest

from dtccl.geometry import project_to_polyline
from dtccl.sim.dynamics import KinematicBicycle
from dtccl.sim.tracker import (
    LQRTracker,
    LQRTrackerConfig,
    poses_to_states,
    simulate_tracking,
    trajectory_reference,
)
from dtccl.vehicle import BUS
from dtccl.world.scenes.types import EGO_A, EGO_STEER, EGO_V, EGO_X, EGO_Y, EGO_YAW

DT = 0.1
MODEL = KinematicBicycle(BUS)
TRACKER = LQRTracker(BUS)


class Path:
    """A smooth reference path from a curvature profile ``kappa(s)`` (1/m), densely sampled."""

    def __init__(self, kappa, length: float = 300.0, step: float = 0.01) -> None:
        s = np.arange(0.0, length + step, step)
        k = kappa(s)
        yaw = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * step)])
        x = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(yaw[1:]) + np.cos(yaw[:-1])) * step)])
        y = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(yaw[1:]) + np.sin(yaw[:-1])) * step)])
        self.s, self.x, self.y, self.yaw = s, x, y, yaw
        self.polyline = np.stack([x, y], axis=1)[:: round(0.2 / step)]  # every 0.2 m

    def poses(self, stations: np.ndarray) -> np.ndarray:
        """Poses ``(1, T, 3)`` at arc lengths ``stations (T,)``."""
        interp = [np.interp(stations, self.s, c) for c in (self.x, self.y, self.yaw)]
        return np.stack(interp, axis=1)[None]

    def cross_track(self, states: np.ndarray) -> np.ndarray:
        """Unsigned distance (m) from rear-axle positions ``(T, >= 2)`` to the path."""
        return np.abs(project_to_polyline(states[:, :2], self.polyline)[1])


def _state(x=0.0, y=0.0, yaw=0.0, v=0.0, a=0.0, steer=0.0) -> np.ndarray:
    return np.array([[x, y, yaw, v, a, steer]], dtype=np.float64)


def _times(steps: int) -> np.ndarray:
    return DT * np.arange(1, steps + 1)


STRAIGHT = Path(lambda s: np.zeros_like(s))


def test_straight_line_at_10_mps() -> None:
    traj = STRAIGHT.poses(10.0 * _times(300))
    states, _ = simulate_tracking(_state(yaw=0.02, v=10.0), traj, 100, MODEL, TRACKER, DT)
    lateral = STRAIGHT.cross_track(states[0])
    assert lateral[20:].max() < 0.1  # settled after 2 s
    assert lateral[50:].max() < 0.01
    assert np.abs(states[0, 20:, EGO_V] - 10.0).max() < 0.05
    # On the line from the start there is nothing to correct.
    exact, _ = simulate_tracking(_state(v=10.0), traj, 50, MODEL, TRACKER, DT)
    assert np.abs(exact[0, :, EGO_Y]).max() < 1e-9
    assert np.abs(exact[0, :, EGO_X] - 10.0 * DT * np.arange(51)).max() < 1e-6


def test_arc_of_30_m_radius_at_6_mps() -> None:
    # 20 m straight, a 90 degree left turn of R = 30 m (47 m), then straight again.
    turn_end = 20.0 + 30.0 * np.pi / 2
    path = Path(lambda s: np.where((s > 20.0) & (s < turn_end), 1.0 / 30.0, 0.0))
    traj = path.poses(6.0 * _times(300))
    states, actions = simulate_tracking(_state(v=6.0), traj, 180, MODEL, TRACKER, DT)
    assert path.cross_track(states[0]).max() < 0.3
    in_turn = (states[0, :, EGO_X] > 25.0) & (states[0, :, EGO_Y] < 20.0)
    steady = np.arctan(BUS.wheelbase / 30.0)
    assert np.abs(states[0, in_turn, EGO_STEER] - steady).min() < 0.01
    assert states[0, -1, EGO_YAW] == pytest.approx(np.pi / 2, abs=0.02)
    assert np.abs(actions[0, :, 1]).max() <= BUS.max_steer_rate


def test_lane_change_of_3_5_m_over_40_m() -> None:
    # Continuous-curvature lane change y(u) = A (u - sin(2 pi u) / (2 pi)), u = (s - 20) / 40.
    def kappa(s: np.ndarray) -> np.ndarray:
        u = np.clip((s - 20.0) / 40.0, 0.0, 1.0)
        return np.where((s > 20) & (s < 60), 3.5 * 2 * np.pi / 40.0**2 * np.sin(2 * np.pi * u), 0)

    path = Path(kappa, length=150.0)
    traj = path.poses(10.0 * _times(150))
    states, _ = simulate_tracking(_state(v=10.0), traj, 110, MODEL, TRACKER, DT)
    assert path.cross_track(states[0]).max() < 0.4
    assert states[0, -1, EGO_Y] == pytest.approx(path.y[-1], abs=0.05)


def test_stop_from_10_mps() -> None:
    # Brake at 2 m/s² to a stop 25 m ahead, then stand still; the bus starts cruising (a = 0).
    t = _times(300)
    stations = np.where(t < 5.0, 10.0 * t - t**2, 25.0)
    traj = STRAIGHT.poses(stations)
    states, actions = simulate_tracking(_state(v=10.0), traj, 150, MODEL, TRACKER, DT)
    x, v = states[0, :, EGO_X], states[0, :, EGO_V]
    assert abs(x[-1] - 25.0) < 1.0
    assert np.all(v >= 0.0) and np.all(np.diff(x) >= 0.0)  # never reverses
    # Stopped well before the end, then no creep at all: frozen state, zero commands.
    assert np.all(v[-30:] == 0.0)
    assert np.ptp(x[-30:]) == 0.0 and np.ptp(states[0, -30:, EGO_Y]) == 0.0
    assert np.all(actions[0, -30:] == 0.0)
    assert states[0, 1:, EGO_A].min() > -3.0  # no emergency braking for a planned stop


def test_standstill_on_a_jittery_stationary_trajectory_does_not_move() -> None:
    rng = np.random.default_rng(0)
    traj = np.zeros((1, 120, 3))
    traj[..., :2] += rng.normal(0.0, 0.02, (1, 120, 2))  # 2 cm position noise
    traj[..., 2] += rng.normal(0.0, 0.01, (1, 120))
    states, _ = simulate_tracking(_state(), traj, 40, MODEL, TRACKER, DT)
    assert np.all(states[0, :, :3] == 0.0)


def test_initial_lateral_offset_of_half_a_metre_converges() -> None:
    traj = STRAIGHT.poses(10.0 * _times(300))
    states, _ = simulate_tracking(_state(y=0.5, v=10.0), traj, 100, MODEL, TRACKER, DT)
    y = states[0, :, EGO_Y]
    assert np.abs(y[50:]).max() < 0.05  # within 5 cm after 5 s
    assert y.min() > -0.1  # overshoot under 10 cm
    yaw_rate = np.diff(states[0, :, EGO_YAW]) / DT
    assert np.abs(yaw_rate * states[0, 1:, EGO_V]).max() < 2.0  # lateral accel (m/s²)


def test_trajectory_starting_away_from_the_current_pose() -> None:
    # The ego is 0.5 m behind, 0.3 m right of and 0.03 rad off the trajectory's timing.
    traj = STRAIGHT.poses(8.0 * _times(300))
    states, _ = simulate_tracking(_state(-0.5, -0.3, 0.03, 8.0), traj, 80, MODEL, TRACKER, DT)
    t = DT * np.arange(81)
    assert np.abs(states[0, 60:, EGO_Y]).max() < 0.05
    assert np.abs(states[0, 60:, EGO_X] - 8.0 * t[60:]).max() < 0.2


def test_departure_from_standstill() -> None:
    t = _times(300)
    stations = np.where(t < 8.0, 0.5 * t**2, 32.0 + 8.0 * (t - 8.0))  # 1 m/s² to 8 m/s
    states, _ = simulate_tracking(_state(), STRAIGHT.poses(stations), 120, MODEL, TRACKER, DT)
    t0 = DT * np.arange(121)
    ref = np.where(t0 < 8.0, 0.5 * t0**2, 32.0 + 8.0 * (t0 - 8.0))
    assert np.abs(states[0, :, EGO_X] - ref).max() < 0.5
    assert states[0, -1, EGO_V] == pytest.approx(8.0, abs=0.2)


def _mixed_batch() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    b = 6
    v = rng.uniform(0.0, 14.0, b)
    radius = rng.uniform(20.0, 200.0, b) * rng.choice([-1.0, 1.0], b)
    th = v[:, None] * _times(80)[None] / radius[:, None]
    traj = np.stack([radius[:, None] * np.sin(th), radius[:, None] * (1 - np.cos(th)), th], -1)
    traj[0] = 0.0  # one stationary trajectory
    states = np.zeros((b, 6))
    states[:, EGO_Y] = rng.normal(0.0, 0.3, b)
    states[:, EGO_YAW] = rng.normal(0.0, 0.03, b)
    states[:, EGO_V] = np.clip(v + rng.normal(0.0, 0.5, b), 0.0, None)
    states[:, EGO_A] = rng.normal(0.0, 0.3, b)
    states[:, EGO_STEER] = rng.normal(0.0, 0.05, b)
    return states, traj


def test_batched_equals_one_at_a_time() -> None:
    states, traj = _mixed_batch()
    batched = TRACKER.track(states, traj, DT)
    assert batched.shape == (6, 2)
    for i in range(6):
        single = TRACKER.track(states[i : i + 1], traj[i : i + 1], DT)
        np.testing.assert_allclose(batched[i], single[0], rtol=0, atol=1e-12)


def test_deterministic() -> None:
    states, traj = _mixed_batch()
    first = simulate_tracking(states, traj, 30, MODEL, TRACKER, DT)
    second = simulate_tracking(states, traj, 30, MODEL, LQRTracker(BUS), DT)
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])


def test_poses_to_states_estimates() -> None:
    radius, speed = 30.0, 6.0
    th = speed * _times(80) / radius
    traj = np.stack([radius * np.sin(th), radius * (1 - np.cos(th)), th], -1)[None]
    est = poses_to_states(traj, DT)
    assert est.shape == (1, 80, 6)
    np.testing.assert_allclose(est[..., :3], traj)
    np.testing.assert_allclose(est[..., EGO_V], speed, atol=1e-9)
    np.testing.assert_allclose(est[..., EGO_A], 0.0, atol=1e-6)
    np.testing.assert_allclose(est[..., EGO_STEER], np.arctan(BUS.wheelbase / radius), atol=1e-6)
    # On a log the bicycle generated, speed and steer come back (interior poses).
    acts = np.tile([[0.8, 0.1]], (1, 80, 1))
    log = MODEL.rollout(_state(v=3.0), acts, DT)[:, 1:]
    est = poses_to_states(log[..., :3], DT)
    np.testing.assert_allclose(est[0, 1:-1, EGO_V], log[0, 1:-1, EGO_V], atol=0.05)
    np.testing.assert_allclose(est[0, 1:-1, EGO_STEER], log[0, 1:-1, EGO_STEER], atol=0.02)
    ref = trajectory_reference(log[..., :3], DT)
    assert ref.speed[0] == pytest.approx(3.0, abs=0.05)
    assert ref.accel[0] == pytest.approx(0.8, abs=0.05)


def test_validation_errors() -> None:
    with pytest.raises(ValueError, match="trajectories has shape"):
        TRACKER.track(np.zeros((2, 6)), np.zeros((1, 80, 3)), DT)
    with pytest.raises(ValueError, match="states has shape"):
        TRACKER.track(np.zeros((2, 5)), np.zeros((2, 80, 3)), DT)
    with pytest.raises(ValueError, match="non-finite"):
        TRACKER.track(np.zeros((1, 6)), np.full((1, 80, 3), np.nan), DT)
    with pytest.raises(ValueError, match="r_steer_rate"):
        LQRTrackerConfig(r_steer_rate=0.0)
    with pytest.raises(ValueError, match="fit_steps"):
        LQRTrackerConfig(fit_steps=2)
