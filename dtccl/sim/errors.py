"""The simulator's one error: a batch, a state or a frame it cannot run (a ``ValueError``, so
callers that caught the built-in still do)."""

from __future__ import annotations

from dtccl.errors import DtcclError


class SimulationError(DtcclError, ValueError):
    """Inputs the closed loop cannot run: an empty or mixed batch, a start frame outside the
    scenarios, a step past their last frame, a state of the wrong shape, a bad time step."""
