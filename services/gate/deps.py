"""The gate web app's dependencies: its state, set by ``create_app`` on ``app.state.gate``."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from services.fleet.monitor import FleetMonitor
from services.gate.config import GateAppSettings
from services.registry.repository import Registry


class GateState:
    """What every route reads: the settings, the registry and the fleet monitor (or none)."""

    def __init__(self, settings: GateAppSettings, registry: Registry, monitor: FleetMonitor | None):
        self.settings, self.registry, self.monitor = settings, registry, monitor


def gate_state(request: Request) -> GateState:
    state: GateState = request.app.state.gate
    return state


StateDep = Annotated[GateState, Depends(gate_state)]
