"""Bus routes and their arc-length reference (the ego's Frenet frame).

A ``BusRoute`` is a connected lane sequence (road lanes and the connectors between them)
through bus stops, with the fixed ``places`` where hotspot templates happen. A
``RouteReference`` samples the route every ``step`` metres with everything a planner or the
scenario generator needs along it, so that neither has to query the map in a hot loop.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from dtccl.geometry import FloatArray

# Scenario kinds. Hotspots are bound to fixed places on a route; nominal can happen anywhere.
NOMINAL = "nominal"
UNPROTECTED_LEFT = "unprotected_left"  # left turn across oncoming traffic without a green arrow
RED_LIGHT = "red_light"  # red light with no lead vehicle: the signal is the only cue
DENSE_CROSSING = "dense_crossing"  # many pedestrians on a crosswalk on the route
SLOW_LEAD_GUARDRAIL = "slow_lead_guardrail"  # slow lead, a guardrail limits lateral room
CUT_IN = "cut_in"  # a vehicle merges / cuts in from the adjacent lane
BUS_STOP_DEPARTURE = "bus_stop_departure"  # pulling out of a stop into traffic
HOTSPOT_KINDS = (
    UNPROTECTED_LEFT,
    RED_LIGHT,
    DENSE_CROSSING,
    SLOW_LEAD_GUARDRAIL,
    CUT_IN,
    BUS_STOP_DEPARTURE,
)
SCENARIO_KINDS = (NOMINAL, *HOTSPOT_KINDS)


@dataclass(frozen=True)
class RoutePlace:
    """A fixed place on a route where hotspot template ``kind`` happens.

    ``s`` is the route arc length (m) of the key point: the stop line of the left turn or the
    red light, the near edge of the crosswalk, the start of the guardrail stretch, the point
    where the cut-in lane meets the route, the bus stop. ``lane_ids`` names the other lanes the
    template uses (oncoming lanes, the adjacent lane, ...); may be empty.
    """

    kind: str
    name: str
    s: float
    lane_ids: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in HOTSPOT_KINDS:
            raise ValueError(f"RoutePlace {self.name!r}: unknown kind {self.kind!r}")


@dataclass(frozen=True)
class BusRoute:
    """A named bus route on network ``network``: ``lane_ids`` is connected end to end."""

    name: str
    network: str
    lane_ids: tuple[str, ...]
    stop_ids: tuple[str, ...] = ()
    places: tuple[RoutePlace, ...] = ()
    description: str = ""


@dataclass(frozen=True)
class RouteReference:
    """The route sampled every ``step`` m. All per-sample arrays are ``(N,)`` unless noted.

    - ``xy (N, 2)``, ``yaw``, ``s`` (arc length from the route start, m)
    - ``lane_index``: index into ``lane_ids`` of the lane each sample lies on
    - ``speed_limit`` (m/s)
    - ``left_clearance`` / ``right_clearance``: lateral distance (m) from the centerline to the
      nearest hard limit on that side (edge of the drivable area, or a guardrail, whichever is
      nearer), measured perpendicular to the centerline
    - ``guardrail_left`` / ``guardrail_right`` (bool): that limit is a guardrail
    - ``stop_s (K,)``: stop lines on the route; ``stop_light_lane (K,)``: the connector lane id
      whose signal governs it ("" for an unsignalled stop line)
    - ``crosswalk_s (C, 2)``: [enter, exit] arc lengths of crosswalks on the route
    - ``bus_stop_s (S, 2)``: [start, end] arc lengths of bus stops on the route
    """

    route: str
    lane_ids: tuple[str, ...]
    step: float
    xy: FloatArray
    yaw: FloatArray
    s: FloatArray
    lane_index: np.ndarray
    speed_limit: FloatArray
    left_clearance: FloatArray
    right_clearance: FloatArray
    guardrail_left: np.ndarray
    guardrail_right: np.ndarray
    stop_s: FloatArray
    stop_light_lane: tuple[str, ...]
    crosswalk_s: FloatArray
    bus_stop_s: FloatArray

    @property
    def length(self) -> float:
        return float(self.s[-1] - self.s[0])

    def validate(self) -> None:
        n = len(self.s)
        for name in ("yaw", "lane_index", "speed_limit", "left_clearance", "right_clearance"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"RouteReference.{name} has {len(getattr(self, name))} != {n}")
        if self.xy.shape != (n, 2):
            raise ValueError(f"RouteReference.xy has shape {self.xy.shape}, want ({n}, 2)")
        if n > 1 and np.any(np.diff(self.s) <= 0):
            raise ValueError("RouteReference.s must be strictly increasing")
        if len(self.stop_s) != len(self.stop_light_lane):
            raise ValueError("RouteReference.stop_s and stop_light_lane differ in length")

    def crop(self, s_start: float, s_end: float) -> RouteReference:
        """The samples with ``s_start <= s <= s_end``; arc lengths stay route-absolute."""
        keep = (self.s >= s_start) & (self.s <= s_end)
        if keep.sum() < 2:
            raise ValueError(
                f"route {self.route!r}: window [{s_start:.1f}, {s_end:.1f}] m holds < 2 samples "
                f"(route is {self.s[0]:.1f}..{self.s[-1]:.1f} m)"
            )
        stops = (self.stop_s >= s_start) & (self.stop_s <= s_end)
        cw = (self.crosswalk_s[:, 1] >= s_start) & (self.crosswalk_s[:, 0] <= s_end)
        bs = (self.bus_stop_s[:, 1] >= s_start) & (self.bus_stop_s[:, 0] <= s_end)
        return replace(
            self,
            xy=self.xy[keep],
            yaw=self.yaw[keep],
            s=self.s[keep],
            lane_index=self.lane_index[keep],
            speed_limit=self.speed_limit[keep],
            left_clearance=self.left_clearance[keep],
            right_clearance=self.right_clearance[keep],
            guardrail_left=self.guardrail_left[keep],
            guardrail_right=self.guardrail_right[keep],
            stop_s=self.stop_s[stops],
            stop_light_lane=tuple(x for x, k in zip(self.stop_light_lane, stops, strict=True) if k),
            crosswalk_s=self.crosswalk_s[cw].reshape(-1, 2),
            bus_stop_s=self.bus_stop_s[bs].reshape(-1, 2),
        )


def route_from_doc(doc: dict) -> BusRoute:
    """A route from its JSON form (an entry of ``data/routes.json`` or of a user world)."""
    places = tuple(
        RoutePlace(p["kind"], p["name"], float(p["s"]), tuple(p.get("lane_ids", ())))
        for p in doc.get("places", ())
    )
    return BusRoute(
        name=doc["name"],
        network=doc["network"],
        lane_ids=tuple(doc["lane_ids"]),
        stop_ids=tuple(doc.get("stop_ids", ())),
        places=places,
        description=doc.get("description", ""),
    )


def route_doc(route: BusRoute) -> dict[str, Any]:
    """The JSON form of a route (as ``data/routes.json`` writes one)."""
    return {
        "name": route.name,
        "network": route.network,
        "description": route.description,
        "lane_ids": list(route.lane_ids),
        "stop_ids": list(route.stop_ids),
        "places": [
            {"kind": p.kind, "name": p.name, "s": round(p.s, 2), "lane_ids": list(p.lane_ids)}
            for p in route.places
        ],
    }
