"""DTCCL: Disengagement-Triggered Contrastive Continual Learning for autonomous bus planners.

The core library: no daemons, no network. See ``README.md`` for the map of the package.
"""

__version__ = "0.1.0"

# Time base shared by every room: 10 Hz frames, 80 x 0.1 s trajectories.
DT = 0.1
TRAJECTORY_STEPS = 80
