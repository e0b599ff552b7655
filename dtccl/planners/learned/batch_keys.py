"""The feature / target tensor contract (keys as constants, shapes documented).

Everything is expressed in the **ego frame at "now"**: origin at the bus's rear axle, x
forward along its heading, y to the left, angles relative to its heading. Shapes use
``B`` batch, ``NA`` = ``FeatureConfig.max_agents``, ``H1`` = history frames + 1 (last = now),
``NM`` = ``max_polylines``, ``P`` = ``polyline_points``, ``R`` = ``len(ref_offsets)``,
``NR`` = ``ref_points``, ``T`` = 80 trajectory steps.

Features (what the planner may see; no ground truth):

- ``EGO_STATE (B, 3) float32``: [v (m/s), a (m/s²), steer (rad)]; position and heading are
  zero by construction. Training applies PLUTO-style state dropout to the last channels.
- ``AGENT_FEATURES (B, NA, H1, 9) float32``: per history frame [x, y, cos ψ, sin ψ, vx, vy,
  length, width, valid]; velocities by finite difference of the history (ego frame), zero
  where a neighbour frame is invalid. The nearest agents valid now within ``radius``,
  nearest first; static objects (parked cars, cones) are agents of kind ``AGENT_STATIC``.
- ``AGENT_KIND (B, NA) int64``: ``AGENT_*``; ``AGENT_MASK (B, NA) bool``: a real agent.
- ``MAP_POINTS (B, NM, P, 8) float32``: [x, y, cos, sin, left x, left y, right x, right y]
  of each polyline point: centre, its direction, and the two side boundaries (for road
  edges and guardrails both sides equal the centre). Polylines are map elements cut into
  pieces of at most ``polyline_length`` m, the nearest ``NM`` within ``radius``.
- ``MAP_TYPE (B, NM) int64``: ``POLYLINE_*``; ``MAP_ON_ROUTE (B, NM) int64`` 0/1 (the piece
  lies on the bus's route); ``MAP_LIGHT (B, NM) int64``: ``LIGHT_*`` state now of the signal
  governing a connector (``LIGHT_UNKNOWN`` otherwise); ``MAP_SPEED_LIMIT (B, NM) float32``
  (m/s, 0 where none); ``MAP_MASK (B, NM) bool``.
- ``REF_POINTS (B, R, NR, 8) float32``: reference lines along the route ahead, the route
  centreline shifted laterally by ``ref_offsets`` (m, + = left), sampled every
  ``ref_spacing`` m from ``ref_back`` m behind the bus: [x, y, cos, sin, speed limit (m/s),
  red-or-yellow stop line in this sample's interval (0/1), crosswalk (0/1), bus stop (0/1)].
- ``REF_MASK (B, R) bool``: the shifted line leaves the bus inside the drivable area
  (clearance on that side ≥ |offset| + half the bus width over the first 40 m); the centre
  line (offset 0) is always valid.

Targets (ground truth, training only):

- ``TARGET_TRAJECTORY (B, T, 4) float32``: the expert's next 80 × 0.1 s rear-axle poses as
  [x, y, cos ψ, sin ψ] in the ego frame.
- ``TARGET_REF (B,) int64``: index of the valid reference line nearest the target's end
  point; ``TARGET_LON (B,) int64``: longitudinal mode, the bin of the target's travelled
  distance in ``ModelConfig.lon_bin_edges``.
"""

from __future__ import annotations

EGO_STATE = "ego_state"
AGENT_FEATURES = "agent_features"
AGENT_KIND = "agent_kind"
AGENT_MASK = "agent_mask"
MAP_POINTS = "map_points"
MAP_TYPE = "map_type"
MAP_ON_ROUTE = "map_on_route"
MAP_LIGHT = "map_light"
MAP_SPEED_LIMIT = "map_speed_limit"
MAP_MASK = "map_mask"
REF_POINTS = "ref_points"
REF_MASK = "ref_mask"

TARGET_TRAJECTORY = "target_trajectory"
TARGET_REF = "target_ref"
TARGET_LON = "target_lon"

FEATURE_KEYS = (
    EGO_STATE,
    AGENT_FEATURES,
    AGENT_KIND,
    AGENT_MASK,
    MAP_POINTS,
    MAP_TYPE,
    MAP_ON_ROUTE,
    MAP_LIGHT,
    MAP_SPEED_LIMIT,
    MAP_MASK,
    REF_POINTS,
    REF_MASK,
)
TARGET_KEYS = (TARGET_TRAJECTORY, TARGET_REF, TARGET_LON)

EGO_STATE_CHANNELS = 3
AGENT_CHANNELS = 9
MAP_CHANNELS = 8
REF_CHANNELS = 8
TRAJECTORY_CHANNELS = 4

# Polyline types (MAP_TYPE).
POLYLINE_LANE, POLYLINE_CONNECTOR, POLYLINE_CROSSWALK, POLYLINE_ROAD_EDGE, POLYLINE_GUARDRAIL = (
    range(5)
)
NUM_POLYLINE_TYPES = 5
NUM_AGENT_KINDS = 4  # AGENT_VEHICLE, AGENT_PEDESTRIAN, AGENT_BICYCLE, AGENT_STATIC
NUM_LIGHT_STATES = 4  # LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED, LIGHT_UNKNOWN
