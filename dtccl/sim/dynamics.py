"""Ego dynamics as a template method (waymax-style, see STYLE.md).

``DynamicsModel.forward`` checks shapes and finite values, clips the actions to the model's
limits and calls the model's ``compute_update``; ``DynamicsModel.inverse`` checks a log and
calls ``compute_inverse``, which infers the actions that reproduce it. ``rollout`` chains
``forward`` over an action sequence.

State ``(B, 6)``, channels ``EGO_*`` (``dtccl.world.scenes.types``), rear-axle reference point:

- ``x, y`` (m), ``yaw`` (rad, wrapped to (-pi, pi]), ``v`` (m/s, along ``yaw``),
  ``a`` (m/s², the acceleration achieved over the last step), ``steer`` (rad, road wheel)

Action ``(B, 2)``: ``[accel (m/s²), steer_rate (rad/s)]`` (``ACTION_ACCEL``, ``ACTION_STEER_RATE``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from dtccl.geometry import FloatArray, wrap_angle
from dtccl.sim.errors import SimulationError
from dtccl.vehicle import BUS, VehicleParams
from dtccl.world.scenes.types import EGO_A, EGO_STATE_DIM, EGO_STEER, EGO_V, EGO_X, EGO_Y, EGO_YAW

ACTION_ACCEL, ACTION_STEER_RATE = 0, 1
ACTION_DIM = 2


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise SimulationError(f"dt must be a finite positive number of seconds, got {dt}")
    return dt


def _check_finite(name: str, array: FloatArray) -> None:
    if not np.all(np.isfinite(array)):
        raise SimulationError(f"{name} holds non-finite values")


class DynamicsModel(ABC):
    """Base class: public ``forward`` / ``inverse`` validate around the model's equations.

    Subclasses implement:

    - ``action_bounds() -> (low (2,), high (2,))``: the actuator limits ``forward`` clips to;
    - ``compute_update(states (B, 6), actions (B, 2), dt) -> (B, 6)``: one step, actions
      already clipped;
    - ``compute_inverse(states (B, T, 6), dt) -> (B, T - 1, 2)``: the actions that take each
      logged frame to the next.
    """

    state_dim: ClassVar[int] = EGO_STATE_DIM
    action_dim: ClassVar[int] = ACTION_DIM

    @abstractmethod
    def action_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper action limits, each ``(2,)``."""

    @abstractmethod
    def compute_update(self, states: FloatArray, actions: FloatArray, dt: float) -> FloatArray:
        """Next states ``(B, 6)`` from states ``(B, 6)`` and clipped actions ``(B, 2)``."""

    @abstractmethod
    def compute_inverse(self, states: FloatArray, dt: float) -> FloatArray:
        """Actions ``(B, T - 1, 2)`` that reproduce the log ``states (B, T, 6)``."""

    def clip_actions(self, actions: FloatArray) -> FloatArray:
        """Clip actions ``(..., 2)`` to ``action_bounds()``."""
        low, high = self.action_bounds()
        return np.clip(actions, low, high)

    def forward(self, states: FloatArray, actions: FloatArray, dt: float) -> FloatArray:
        """One step of ``dt`` seconds: states ``(B, 6)``, actions ``(B, 2)`` -> ``(B, 6)``.

        Actions outside ``action_bounds()`` are clipped, never rejected; non-finite inputs and
        wrong shapes raise ``ValueError``.
        """
        dt = _check_dt(dt)
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != self.state_dim:
            raise SimulationError(f"states has shape {states.shape}, want (B, {self.state_dim})")
        if actions.shape != (states.shape[0], self.action_dim):
            raise SimulationError(
                f"actions has shape {actions.shape}, want ({states.shape[0]}, {self.action_dim})"
            )
        _check_finite("states", states)
        _check_finite("actions", actions)
        return self.compute_update(states, self.clip_actions(actions), dt)

    def inverse(self, states: FloatArray, dt: float) -> FloatArray:
        """Actions ``(B, T - 1, 2)`` inferred from a log ``(B, T, 6)`` sampled every ``dt`` s.

        ``rollout(states[:, 0], inverse(states, dt), dt)`` reproduces the log as closely as
        the model allows (exactly, up to rounding, for a log the model generated).
        """
        dt = _check_dt(dt)
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 3 or states.shape[2] != self.state_dim or states.shape[1] < 2:
            raise SimulationError(
                f"states has shape {states.shape}, want (B, T >= 2, {self.state_dim})"
            )
        _check_finite("states", states)
        return self.compute_inverse(states, dt)

    def rollout(self, initial: FloatArray, actions: FloatArray, dt: float) -> FloatArray:
        """Apply ``actions (B, T, 2)`` from ``initial (B, 6)`` -> states ``(B, T + 1, 6)``."""
        actions = np.asarray(actions, dtype=np.float64)
        initial = np.asarray(initial, dtype=np.float64)
        if actions.ndim != 3 or actions.shape[0] != initial.shape[0]:
            raise SimulationError(
                f"actions has shape {actions.shape}, want ({initial.shape[0]}, T, "
                f"{self.action_dim})"
            )
        out = np.empty((initial.shape[0], actions.shape[1] + 1, self.state_dim))
        out[:, 0] = initial
        for t in range(actions.shape[1]):
            out[:, t + 1] = self.forward(out[:, t], actions[:, t], dt)
        return out


class KinematicBicycle(DynamicsModel):
    """Rear-axle kinematic bicycle with accel and steer-rate inputs (semi-implicit Euler).

    With wheelbase ``L`` (m), step ``dt`` (s), clipped action ``[a, r]``:

    1. actuators first::

           v'     = clip(v + a dt, 0, v_max)            (m/s; the bus never reverses)
           steer' = clip(steer + r dt, -d_max, d_max)   (rad)
           a_ach  = (v' - v) / dt                       (m/s², stored in the ``a`` channel)

    2. then the pose moves along the arc of constant curvature ``k = tan(steer') / L``
       (1/m) over the distance ``ds = v' dt`` (m)::

           dyaw = ds k
           x'   = x + ds sinc(dyaw / 2) cos(yaw + dyaw / 2)
           y'   = y + ds sinc(dyaw / 2) sin(yaw + dyaw / 2)
           yaw' = wrap(yaw + dyaw)

       with ``sinc(u) = sin(u) / u``: the exact chord of the arc, so a constant-curvature
       log is reproduced without integration error.

    Limits (from ``VehicleParams``): ``a`` in ``[-max_decel, max_accel]``, ``|r| <=
    max_steer_rate``, ``|steer| <= max_steer``, ``0 <= v <= max_speed``. Because ``v`` is
    clipped at 0, braking at standstill holds the bus instead of reversing it; ``a_ach`` then
    reports the acceleration that actually happened (e.g. 0 while held).

    Inverse (pose-based, like waymax): for frames ``k -> k + 1`` of a log, the signed arc length
    is ``ds = (dp . u(yaw + dyaw / 2)) / sinc(dyaw / 2)`` with ``dyaw = wrap(yaw' - yaw)``,
    so ``v' = ds / dt`` and ``steer' = atan(L dyaw / ds)``. Below ``min_inverse_speed`` (m/s) the
    curvature is ill-conditioned and the log's own ``steer`` channel is used. Starting from the
    first frame's ``v`` and ``steer`` channels, ``a = (v' - v) / dt`` and
    ``r = (steer' - steer) / dt`` are clipped to the limits step by step, ``v`` and ``steer``
    following the clipped actions, so a transition the limits forbid is caught up on at the
    next steps instead of leaving a permanent offset.
    """

    def __init__(self, params: VehicleParams = BUS, min_inverse_speed: float = 0.2) -> None:
        if min_inverse_speed < 0:
            raise SimulationError(f"min_inverse_speed must be >= 0, got {min_inverse_speed}")
        self.params = params
        self.min_inverse_speed = float(min_inverse_speed)
        self._low = np.array([-params.max_decel, -params.max_steer_rate])
        self._high = np.array([params.max_accel, params.max_steer_rate])

    def action_bounds(self) -> tuple[FloatArray, FloatArray]:
        return self._low.copy(), self._high.copy()

    def compute_update(self, states: FloatArray, actions: FloatArray, dt: float) -> FloatArray:
        p = self.params
        v = states[:, EGO_V]
        v_new = np.clip(v + actions[:, ACTION_ACCEL] * dt, 0.0, p.max_speed)
        steer_new = np.clip(
            states[:, EGO_STEER] + actions[:, ACTION_STEER_RATE] * dt, -p.max_steer, p.max_steer
        )
        ds = v_new * dt
        dyaw = ds * np.tan(steer_new) / p.wheelbase
        chord = ds * np.sinc(dyaw / (2.0 * np.pi))  # np.sinc(u) = sin(pi u) / (pi u)
        heading = states[:, EGO_YAW] + 0.5 * dyaw
        out = np.empty_like(states)
        out[:, EGO_X] = states[:, EGO_X] + chord * np.cos(heading)
        out[:, EGO_Y] = states[:, EGO_Y] + chord * np.sin(heading)
        out[:, EGO_YAW] = wrap_angle(states[:, EGO_YAW] + dyaw)
        out[:, EGO_V] = v_new
        out[:, EGO_A] = (v_new - v) / dt
        out[:, EGO_STEER] = steer_new
        return out

    def compute_inverse(self, states: FloatArray, dt: float) -> FloatArray:
        p = self.params
        dyaw = wrap_angle(np.diff(states[:, :, EGO_YAW], axis=1))  # (B, T-1)
        dx = np.diff(states[:, :, EGO_X], axis=1)
        dy = np.diff(states[:, :, EGO_Y], axis=1)
        heading = states[:, :-1, EGO_YAW] + 0.5 * dyaw
        along = dx * np.cos(heading) + dy * np.sin(heading)
        ds = along / np.sinc(dyaw / (2.0 * np.pi))  # (B, T-1) signed arc length, m
        v_next = ds / dt
        moving = np.abs(ds) > self.min_inverse_speed * dt
        curvature = dyaw / np.where(moving, ds, 1.0)
        steer_next = np.where(
            moving, np.arctan(p.wheelbase * curvature), states[:, 1:, EGO_STEER]
        )  # (B, T-1)
        # Scan in time so that a step the limits cut short is made up by the next ones
        # (the replay follows the log's v and steer, not its own clipped copy of them).
        low, high = self.action_bounds()
        actions = np.empty(v_next.shape + (ACTION_DIM,))
        v, steer = states[:, 0, EGO_V], states[:, 0, EGO_STEER]
        for t in range(v_next.shape[1]):
            accel = np.clip((v_next[:, t] - v) / dt, low[ACTION_ACCEL], high[ACTION_ACCEL])
            rate = (steer_next[:, t] - steer) / dt
            rate = np.clip(rate, low[ACTION_STEER_RATE], high[ACTION_STEER_RATE])
            actions[:, t, ACTION_ACCEL], actions[:, t, ACTION_STEER_RATE] = accel, rate
            v = np.clip(v + accel * dt, 0.0, p.max_speed)
            steer = np.clip(steer + rate * dt, -p.max_steer, p.max_steer)
        return actions
