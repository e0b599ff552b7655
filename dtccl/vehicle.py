"""Vehicle geometry. The ego is a 12 m city bus; nothing car-sized is hard-coded elsewhere.

The ego state's reference point is the rear axle centre (as in nuPlan); the footprint box
centre lies ``length / 2 - rear_overhang`` ahead of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray, box_corners


@dataclass(frozen=True)
class VehicleParams:
    """Geometry and actuator limits of a vehicle driven by the kinematic bicycle model."""

    length: float = 12.0  # m, bumper to bumper
    width: float = 2.55  # m, body without mirrors
    wheelbase: float = 5.9  # m, front axle to rear axle
    front_overhang: float = 2.7  # m, front bumper ahead of the front axle
    rear_overhang: float = 3.4  # m, rear bumper behind the rear axle
    max_accel: float = 1.6  # m/s^2, a loaded city bus accelerates gently
    max_decel: float = 6.0  # m/s^2, emergency braking (magnitude)
    max_steer: float = 0.61  # rad, road-wheel angle (~35 deg)
    max_steer_rate: float = 0.5  # rad/s
    max_speed: float = 22.0  # m/s

    def __post_init__(self) -> None:
        total = self.front_overhang + self.wheelbase + self.rear_overhang
        if abs(total - self.length) > 1e-6:
            raise ValueError(
                f"VehicleParams: front_overhang + wheelbase + rear_overhang = {total:.3f} m "
                f"must equal length = {self.length:.3f} m"
            )
        for name in ("length", "width", "wheelbase", "max_accel", "max_decel", "max_steer"):
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)}")

    @property
    def center_offset(self) -> float:
        """Distance (m) from the rear axle to the footprint centre, along the heading."""
        return self.length / 2.0 - self.rear_overhang

    @property
    def front_offset(self) -> float:
        """Distance (m) from the rear axle to the front bumper."""
        return self.wheelbase + self.front_overhang


BUS = VehicleParams()


def footprint_center(states: FloatArray, params: VehicleParams) -> tuple[FloatArray, FloatArray]:
    """Footprint centre ``(..., 2)`` and yaw ``(...)`` of rear-axle states ``(..., >=3)``."""
    x, y, yaw = states[..., 0], states[..., 1], states[..., 2]
    off = params.center_offset
    return np.stack([x + off * np.cos(yaw), y + off * np.sin(yaw)], axis=-1), yaw


def footprint_corners(states: FloatArray, params: VehicleParams) -> FloatArray:
    """Oriented footprint ``(..., 4, 2)`` of rear-axle states ``(..., >=3)``.

    Corner order (see ``dtccl.geometry.box_corners``): front-left, rear-left, rear-right,
    front-right; so ``corners[..., [0, 3], :]`` is the front bumper segment.
    """
    center, yaw = footprint_center(states, params)
    return box_corners(center[..., 0], center[..., 1], yaw, params.length, params.width)
