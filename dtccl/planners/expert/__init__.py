"""The expert planner: a PDM-Closed style "human driver" for a 12 m bus.

Everything is batched over ``B`` scenarios with numpy; the only Python loops run over the
IDM simulation steps, the agents' prediction bins and a handful of proposal paths. Agents
enter the (scenario x path x time) tensors only as flat lists of the (scenario, agent)
pairs that can matter (near a corridor, a collision candidate); every such prefilter is a
conservative bound, so the result is the same as checking every pair.

Per call (stateless: nothing carries over between calls but the ego state itself), one
module per stage:

1. Route frame (``frame``): the ego's rear axle is projected onto the route reference ->
   ``s0``, ``d0``.
2. Paths (``paths``): for each lateral offset ``o`` (default -1, 0, +1 m) a path in the
   route's Frenet frame blends from the current ``(d0, heading error)`` to ``d = o`` (cubic
   Hermite) over ``clip(3 s * v * sqrt(|shift|), 12, 40)`` m: ~0.7 m/s^2 peak lateral
   acceleration for any shift, 30-40 m for a 1 m shift at cruise speed. Each path carries
   its curvature, a speed-limit profile capped so that ``v^2 kappa <= lat_accel_max`` and a
   look-ahead envelope (slows before lower limits and curves). Where the footprint corners
   would leave the route clearances (``drivable``), or an offset path comes within
   ``clearance_margin`` of them (more than the centre path does), the proposal is out.
3. Obstacles per path (``agents``: the agents in the route frame and their prediction;
   ``obstacles``; ``stops``), as IDM leaders (time-dependent, 0.5 s bins over 10 s):
   a) agents that move along the route (heading within 45 deg of it, either way, or
      standing) in the bus corridor (path +- half width + margin), predicted at constant
      velocity (or their current braking) in the Frenet frame, seen up to ``anticipation``
      s before they enter it;
   b) red lights, and yellow lights with room to stop at <= 3 m/s^2: a stop at the line;
   c) crosswalks with a pedestrian (or cyclist) on them near the bus corridor, or walking
      toward it: a stop before the crosswalk;
   d) agents crossing the route (heading more than 45 deg off it, or away from it: the
      oncoming traffic of an unprotected left, cross traffic, jaywalkers), predicted at
      constant velocity along their heading: where their swept box enters a corridor ahead
      of the bus within 8 s, a stop before the conflict zone unless the bus clears it with a
      safe gap first, or arrives after they left; released once they are through. With a
      green (or a passed stop line) vehicles from the sides count only when about to enter.
4. Proposals (``proposals``): IDM profiles at ``speed_fractions`` x the envelope, for every
   path (15 by default), simulated at 0.1 s, jerk-limited from the ego's current
   acceleration; plus a straight emergency stop per path (the last resort). All are
   simulated over the scoring horizon; only the chosen one goes on to 8 s (IDM is causal,
   so this is the same as simulating every proposal for 8 s).
5. Scoring (``score``, ``collisions``) over the first 4 s, nuPlan style: multipliers
   (at-fault collision with oriented boxes, drivable area from the route clearances, offset
   feasibility) x weighted average (progress, TTC, speed limit, comfort, clearance margin).
   The centre path wins unless an offset path scores ``offset_hysteresis`` better; when
   every proposal scores 0, the drivable one that collides latest is taken (usually the
   emergency stop).
6. Output (``planner``): the chosen proposal's rear-axle poses ``(B, 80, 3)``.

Units: m, s, rad, m/s; arc lengths ``s`` are route-absolute, ``sigma = s - s0``. The
tunables are ``config.ExpertConfig``; ``helpers`` holds the pure helpers (reusable by the
safety driver).
"""

from __future__ import annotations

from dtccl.planners.expert.config import ComfortLimits, ExpertConfig, ScoreWeights
from dtccl.planners.expert.frame import clear_frame_cache
from dtccl.planners.expert.helpers import (
    box_extents_frenet,
    forward_min,
    lateral_blend,
    obb_overlap,
    stop_decision,
    travel,
)
from dtccl.planners.expert.planner import ExpertPlan, ExpertPlanner, plan_expert

__all__ = [
    "ComfortLimits",
    "ExpertConfig",
    "ExpertPlan",
    "ExpertPlanner",
    "ScoreWeights",
    "box_extents_frenet",
    "clear_frame_cache",
    "forward_min",
    "lateral_blend",
    "obb_overlap",
    "plan_expert",
    "stop_decision",
    "travel",
]
