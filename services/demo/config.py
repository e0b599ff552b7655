"""The demo's sizes and seeds, in one frozen, self-checking config (``DemoConfig``).

Defaults are the full demo (``make demo``): 3 fake buses on hotspot-rich routes driving the
shipped base policy over their routes' hotspot places, a precomputed held-out set, the
pipeline's default fine-tuning budget (200 steps of 32, capped at 25 passes), one round.
``small()`` is the test's size: recorded logs instead of driving, tiny steps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

# Routes with several hotspot places a lap (``dtccl routes``); corridor-main and the
# Rudower Chaussee carry the slow-lead-at-a-guardrail place where the base policy fails most.
DEFAULT_ROUTES = ("corridor-main", "adlershof-rudower-chaussee", "corridor-main")


@dataclass(frozen=True)
class DemoConfig:
    out: Path = Path("out/demo")
    buses: int = 3
    routes: tuple[str, ...] = DEFAULT_ROUTES  # bus i drives routes[i % len(routes)]
    bus_source: Literal["sim", "log"] = "sim"  # log: replay recorded takeover clips (tests)
    bus_scenes: Literal["route", "hotspots"] = "hotspots"  # DTCCL_SCENES of the edge agent
    bus_km: float | None = None  # each bus parks after this many km (None: drives on)
    log_passes: int = 3  # bus_source=log: seeded passes recorded per bus
    log_kind: str = "slow_lead_guardrail"
    status_period_s: float = 2.0
    seed: int = 0
    # -- the pipeline (PipelineSettings) ---------------------------------------------------------
    train_min_clips: int = 8  # kept, augmented fleet clips before the round's training request
    replay_runs: int = 3
    finetune_steps: int = 200
    finetune_max_epochs: float | None = 25.0  # the pipeline's default cap (PipelineSettings)
    finetune_batch_size: int = 32
    finetune_min_triplets: int = 4
    replay_samples: int = 1024  # L_stab buffer (pipeline default 256, offline experiment 3000)
    nominal_count: int = 8
    gate_min_gain: float = 0.01  # the pipeline's default rule (docs/GATE.md)
    # -- the held-out disengagement set (precomputed, seeded) ------------------------------------
    heldout_passes: int = 48
    heldout_kind: str = "hotspot"
    heldout_routes: tuple[str, ...] = ()  # empty: every route
    heldout_seed: int = 2026
    heldout_replay_runs: int = 3
    # -- guards ----------------------------------------------------------------------------------
    # None: no limit. A slower machine makes the demo slower, never makes it fail; a user who
    # wants a stop sets one (``--max-minutes``): a stage still waiting then ends the demo.
    max_minutes: float | None = None
    settle_s: float = 60.0  # after the decision: how long to wait for every bus's report

    def __post_init__(self) -> None:
        checks = {
            "buses": self.buses >= 1,
            "routes": len(self.routes) >= 1,
            "bus_km": self.bus_km is None or self.bus_km > 0,
            "train_min_clips": self.train_min_clips >= 1,
            "replay_runs": self.replay_runs >= 1,
            "finetune_steps": self.finetune_steps >= 1,
            "heldout_passes": self.heldout_passes >= 1,
            "max_minutes": self.max_minutes is None or self.max_minutes > 0,
            "log_passes": self.log_passes >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"DemoConfig.{name} is invalid: {getattr(self, name)!r}")

    def bus_ids(self) -> list[str]:
        return [f"bus-{i + 1}" for i in range(self.buses)]

    def route_of(self, index: int) -> str:
        return self.routes[index % len(self.routes)]


def small(out: Path, **overrides: object) -> DemoConfig:
    """The test's size: every stage for real, in about two minutes on two busy cores."""
    base = DemoConfig(
        out=out,
        bus_source="log",
        bus_km=None,
        log_passes=3,
        routes=("corridor-main",),
        status_period_s=1.0,
        train_min_clips=2,
        replay_runs=1,
        finetune_steps=2,
        finetune_batch_size=8,
        finetune_min_triplets=1,
        replay_samples=16,
        nominal_count=1,
        # Two fine-tuning steps cannot earn a point: the test's gate asks for no gain (the
        # other checks stand), so that its round goes on to sign, announce and swap.
        gate_min_gain=0.0,
        heldout_passes=2,
        heldout_kind="slow_lead_guardrail",
        heldout_routes=("corridor-main",),
        heldout_replay_runs=1,
        # A guard against a hung test, not a pass mark: generous on a loaded machine.
        max_minutes=20.0,
        settle_s=45.0,
    )
    return replace(base, **overrides)  # type: ignore[arg-type]


__all__ = ["DEFAULT_ROUTES", "DemoConfig", "small"]
