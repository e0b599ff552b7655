"""What every bus rule reads (``dtccl.metrics.bus_rules``): the rule names, their thresholds, the
``RuleInput`` of a scenario (signals, crosswalks and stops along the route) and the bus's
position and speed along it. Its own module, so that the rules import it and ``bus_rules``
imports the rules, with no circle."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtccl.geometry import FloatArray
from dtccl.metrics.inputs import MetricInput
from dtccl.world.scenes.types import EGO_V, Scenario

RED_LIGHT_COMPLIANCE = "red_light_compliance"
CROSSWALK_YIELDING = "crosswalk_yielding"
BUS_STOP_SERVICE = "bus_stop_service"
PASSENGER_COMFORT = "passenger_comfort"
BUS_RULE_NAMES = (RED_LIGHT_COMPLIANCE, CROSSWALK_YIELDING, BUS_STOP_SERVICE, PASSENGER_COMFORT)


@dataclass(frozen=True)
class BusRuleThresholds:
    """Every bound of the bus rules, with where it comes from."""

    # Red light: crossing on yellow is allowed when, at the yellow's onset, stopping before the
    # line took more than this (m/s^2): the dilemma zone. 3.0 is the expert's own limit for
    # stopping on yellow (ExpertConfig) and the red_light template's upper stopping decel.
    dilemma_decel: float = 3.0
    approach_margin: float = 30.0  # m: a signal counts if the bus's front gets this close
    line_tolerance: float = 1.5  # m past the line the front may stand without having crossed
    # Crosswalk: a pedestrian within this lateral distance (m) of the route's centre line is
    # in the bus's way (half the bus, 1.275 m, plus a lane's margin and a step).
    crosswalk_lateral: float = 3.0
    crosswalk_margin: float = 1.0  # m added to the crosswalk's extent along the route
    # Bus stop: "stands" below this speed (m/s), its front within this distance (m) of the
    # platform's extent along the route.
    stop_speed: float = 0.2
    platform_distance: float = 3.0
    # Standing passengers, longitudinal only (the two bounds with a cited source):
    # 0.15 g = 1.47 m/s^2, the upper end of the 0.11-0.15 g normal acceleration / braking
    # range in Hoberock (1977), "A survey of longitudinal acceleration comfort studies in
    # ground transportation vehicles", J. Dyn. Sys. Meas. Control 99(2):76-84, also the
    # order Powell & Palacin (2015), Urban Rail Transit 1(2):95-103, review for standing
    # passengers; jerk 0.30 g/s = 2.94 m/s^3, Hoberock (1977)'s normal jerk bound.
    # (nuPlan's car bounds: -4.05 / +2.40 m/s^2 and 4.13 m/s^3 longitudinal jerk.)
    max_abs_lon_accel: float = 1.47
    max_abs_lon_jerk: float = 2.94


DEFAULT_RULES = BusRuleThresholds()


@dataclass(frozen=True)
class RuleInput:
    """What a scenario says of the route around one run, frames from "now" (like
    ``MetricInput``): arc lengths are the route's (``route_s``).

    - ``route_xy (N, 2)``, ``route_s (N,)``: the route's reference line
    - ``stop_s (K,)``: stop lines; ``stop_light_row (K,)``: row of ``light_states`` that
      governs each (-1: unsignalled); ``light_states (L, T)``: ``LIGHT_*`` per frame
    - ``crosswalk_s (C, 2)``, ``bus_stop_s (S, 2)``: extents along the route
    """

    route_xy: FloatArray
    route_s: FloatArray
    stop_s: FloatArray
    stop_light_row: np.ndarray
    light_states: np.ndarray
    crosswalk_s: FloatArray
    bus_stop_s: FloatArray

    @classmethod
    def from_scenario(cls, scenario: Scenario, num_frames: int) -> RuleInput:
        """The rules' view of ``scenario`` over the ``num_frames`` frames from "now"."""
        ref = scenario.reference
        t0 = scenario.history_steps
        rows = [
            scenario.light_lane_ids.index(lane) if lane in scenario.light_lane_ids else -1
            for lane in ref.stop_light_lane
        ]
        return cls(
            route_xy=ref.xy,
            route_s=ref.s,
            stop_s=np.asarray(ref.stop_s, dtype=np.float64),
            stop_light_row=np.asarray(rows, dtype=np.int64).reshape(-1),
            light_states=scenario.light_states[:, t0 : t0 + num_frames],
            crosswalk_s=np.asarray(ref.crosswalk_s, dtype=np.float64).reshape(-1, 2),
            bus_stop_s=np.asarray(ref.bus_stop_s, dtype=np.float64).reshape(-1, 2),
        )

    def along(self, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Route arc length and signed lateral offset of points ``(M, 2)``: from the nearest
        reference sample along its tangent: on a route sampled every 0.5 m the exact projection's
        arc length to within |d| x step / (2 R) (~3 cm for a point 5 m off a 40 m bend; on
        the route itself exact) and its offset to within 1 cm (tested), at a fraction of its
        cost (~1 ms for a run instead of 50-90 ms)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ref = self.route_xy  # (N >= 2, 2), RouteReference.validate checks it
        d2 = (xy[:, 0, None] - ref[None, :, 0]) ** 2 + (xy[:, 1, None] - ref[None, :, 1]) ** 2
        i = np.argmin(d2, axis=1)  # (M,)
        # The tangent at the sample (central difference; one-sided at the ends).
        tangent = ref[np.minimum(i + 1, len(ref) - 1)] - ref[np.maximum(i - 1, 0)]
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
        rel = xy - ref[i]
        s = self.route_s[i] + np.sum(rel * tangent, axis=1)
        d = tangent[:, 0] * rel[:, 1] - tangent[:, 1] * rel[:, 0]
        return s, d


def front_s(inp: MetricInput, rules: RuleInput, states: FloatArray | None = None) -> FloatArray:
    """Route arc length of the bus's front bumper per frame ``(T,)``."""
    states = inp.ego_states if states is None else states
    s, _ = rules.along(states[:, :2])
    return s + inp.vehicle.front_offset


def speed(inp: MetricInput) -> FloatArray:
    """The bus's speed per frame ``(T,)``, m/s."""
    return inp.ego_states[:, EGO_V]
