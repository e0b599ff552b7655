"""The nominal template: the bus at 45-85 % of the limit somewhere on its route, in
background traffic."""

from __future__ import annotations

import numpy as np

from dtccl.generation.templates.background import background_traffic
from dtccl.generation.templates.context import SceneContext
from dtccl.generation.templates.route import speed_limit_at
from dtccl.generation.templates.scene import Scene


def nominal(ctx: SceneContext, rng: np.random.Generator) -> Scene:
    """Nominal driving from route arc length ``ctx.start_s``."""
    assert ctx.start_s is not None
    v = speed_limit_at(ctx, ctx.start_s) * float(rng.uniform(0.45, 0.85))
    return background_traffic(ctx, Scene(ego_s=ctx.start_s, ego_speed=v, agents=()), rng)
