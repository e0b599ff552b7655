"""IDM traffic on hand-built straight paths: following, stopping, lights, yielding."""

from __future__ import annotations

import numpy as np

from dtccl.sim.agents import IDMParams, Obstacles, idm_accel, idm_step, path_pose
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED
from dtccl.world.scenes.types import PATH_STEP

P = IDMParams()
LENGTH, WIDTH = 4.6, 1.9


def straight_path(length: float = 300.0, y: float = 0.0) -> np.ndarray:
    x = np.arange(0.0, length + PATH_STEP / 2, PATH_STEP)
    return np.stack([x, np.full_like(x, y)], -1)


def run(
    steps: int,
    *,
    v0: float = 10.0,
    desired: float = 12.0,
    obstacle_x: float | None = None,
    obstacle_y: float = 0.0,
    obstacle_speed: float = 0.0,
    stop_x: float = np.nan,
    light=LIGHT_RED,
    yield_x: float = np.nan,
):
    """One agent from x = 0 along +x; returns (s, v) per step ``(steps + 1,)``."""
    path = straight_path()[None, None]  # (1, 1, P, 2)
    plen = np.array([[path.shape[2]]])
    s, v = np.array([[0.0]]), np.array([[v0]])
    ss, vs = [s[0, 0]], [v[0, 0]]
    ox = obstacle_x
    for _ in range(steps):
        xy, yaw = path_pose(path[0], plen[0], s[0])
        own = (xy[0], yaw[0])
        obs_xy = [own[0]]
        obs_yaw = [own[1]]
        valid = [True]
        speed = [v[0, 0]]
        if ox is not None:
            obs_xy.append(np.array([ox, obstacle_y]))
            obs_yaw.append(0.0)
            valid.append(True)
            speed.append(obstacle_speed)
        n = len(obs_xy)
        obstacles = Obstacles(
            xy=np.array(obs_xy)[None],
            yaw=np.array(obs_yaw)[None],
            speed=np.array(speed)[None],
            length=np.full((1, n), LENGTH),
            width=np.full((1, n), WIDTH),
            valid=np.array(valid)[None],
            is_vehicle=np.ones((1, n), bool),
        )
        s, v, _ = idm_step(
            s=s,
            v=v,
            active=np.array([[True]]),
            path_xy=path,
            path_len=plen,
            desired_speed=np.array([[desired]]),
            length=np.array([[LENGTH]]),
            width=np.array([[WIDTH]]),
            stop_s=np.array([[[stop_x - LENGTH / 2 if np.isfinite(stop_x) else np.nan]]]),
            stop_state=np.array([[[light]]]),
            yield_s=np.array([[yield_x]]),
            obstacles=obstacles,
            self_index=np.array([[0]]),
            dt=0.1,
            params=P,
        )
        if ox is not None:
            ox += obstacle_speed * 0.1
        ss.append(s[0, 0])
        vs.append(v[0, 0])
    return np.array(ss), np.array(vs)


def test_idm_free_road_approaches_desired_speed_and_never_exceeds_it():
    _, v = run(400, v0=2.0, desired=12.0)
    assert v.max() <= 12.0 + 1e-9
    assert v[-1] > 11.5


def test_idm_accel_formula():
    # Free road at half the desired speed: a = a_max (1 - 0.5^4).
    assert np.isclose(idm_accel(np.array(5.0), np.array(10.0), np.array(np.inf), 0.0, P), 0.9375)
    # At standstill with a gap exactly s0: interaction term 1 -> a = 0... minus (0/v0)^4 = 0.
    assert np.isclose(idm_accel(np.array(0.0), np.array(10.0), np.array(P.min_gap), 0.0, P), 0.0)


def test_idm_stops_behind_a_stopped_obstacle_without_touching_it():
    s, v = run(300, v0=10.0, obstacle_x=60.0)
    gap = 60.0 - LENGTH / 2 - (s + LENGTH / 2)  # bumper to bumper
    assert v[-1] < 0.05
    assert gap.min() > 0.5
    assert gap[-1] < 5.0  # it closes up rather than stopping far away


def test_idm_ignores_a_car_in_the_next_lane():
    _, v = run(100, v0=10.0, obstacle_x=30.0, obstacle_y=3.5)
    assert v.min() > 9.5


def test_idm_follows_a_slower_leader_at_its_speed():
    _, v = run(600, v0=10.0, obstacle_x=40.0, obstacle_speed=5.0)
    assert abs(v[-1] - 5.0) < 0.2


def test_idm_stops_at_a_red_light_and_drives_on_green():
    s, v = run(300, v0=10.0, stop_x=50.0, light=LIGHT_RED)
    front = s + LENGTH / 2
    assert v[-1] < 0.05
    assert front.max() <= 50.0 + 1e-6
    s, v = run(80, v0=10.0, stop_x=50.0, light=LIGHT_GREEN)
    assert (s + LENGTH / 2).max() > 50.0


def test_idm_waits_at_a_yield_point_while_a_vehicle_approaches():
    # A vehicle 20 m from the yield point (x = 40, y = 0), coming closer at 10 m/s from +y.
    path = straight_path()[None, None]
    plen = np.array([[path.shape[2]]])
    obstacles = Obstacles(
        xy=np.array([[[0.0, 0.0], [40.0, 20.0]]]),
        yaw=np.array([[0.0, -np.pi / 2]]),
        speed=np.array([[8.0, 10.0]]),
        length=np.full((1, 2), LENGTH),
        width=np.full((1, 2), WIDTH),
        valid=np.ones((1, 2), bool),
        is_vehicle=np.ones((1, 2), bool),
    )
    common = dict(
        v=np.array([[8.0]]),
        active=np.array([[True]]),
        path_xy=path,
        path_len=plen,
        desired_speed=np.array([[10.0]]),
        length=np.array([[LENGTH]]),
        width=np.array([[WIDTH]]),
        stop_s=np.full((1, 1, 1), np.nan),
        stop_state=np.zeros((1, 1, 1), int),
        self_index=np.array([[0]]),
        dt=0.1,
        params=P,
    )
    # 25 m before the yield point (front at 17.3 m) at 8 m/s: brakes for it.
    _, _, acc = idm_step(
        s=np.array([[15.0]]), yield_s=np.array([[40.0]]), obstacles=obstacles, **common
    )
    assert acc[0, 0] < -1.0
    # Without a yield point: free road, accelerates.
    _, _, acc = idm_step(
        s=np.array([[15.0]]), yield_s=np.array([[np.nan]]), obstacles=obstacles, **common
    )
    assert acc[0, 0] > 0.0


def test_path_pose_interpolates_and_extrapolates():
    path = straight_path(10.0)
    xy, yaw = path_pose(path[None], np.array([len(path)]), np.array([3.25]))
    np.testing.assert_allclose(xy[0], [3.25, 0.0])
    assert yaw[0] == 0.0
    xy, _ = path_pose(path[None], np.array([len(path)]), np.array([12.0]))
    np.testing.assert_allclose(xy[0], [12.0, 0.0])
