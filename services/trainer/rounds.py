"""The continual loop offline, round after round: t = 0..R-1 of drive → clips → filter → augment →
update → gate, keeping π_{t+1} or retaining π_t.

Each round the simulated fleet drives with the deployed π_t: ``buses`` buses × ``km`` of
their routes (``drive_fleet``: km per disengagement is measured here, on whole routes) plus
``passes`` hotspot passes (more clips per CPU second). ``run_update`` turns the round's clips
into a candidate and the gate judges it on fixed held-out sets (π_0's disengagements on
other passes, and nominal scenes), so rounds are comparable. After the last round the
deployed policy drives once more, so the last update's effect on km per disengagement shows.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dtccl.clips.record import ClipRecord
from services.gate.harness import DISENGAGEMENT, NOMINAL, EvalSets, evaluate_policy
from services.gate.rules import GateConfig
from services.trainer.data import (
    DataConfig,
    build_replay_data,
    collect_clips,
    nominal_set,
    policy_passes,
)
from services.trainer.finetune import FinetuneConfig
from services.trainer.naming import Log, quiet
from services.trainer.round import RoundConfig, run_update


@dataclass(frozen=True)
class ContinualConfig:
    rounds: int = 2
    seed: int = 0
    buses: int = 8
    km: float = 0.75  # per bus and round
    passes: int = 192  # hotspot passes per round
    test_passes: int = 256
    nominal_scenarios: int = 48
    replay_samples: int = 3000
    finetune: FinetuneConfig = field(default_factory=lambda: FinetuneConfig(steps=200))
    gate: GateConfig = field(default_factory=GateConfig)
    measure_final: bool = True

    def __post_init__(self) -> None:
        if self.rounds < 1:
            raise ValueError(f"ContinualConfig.rounds must be >= 1, got {self.rounds}")
        if self.buses < 1 or not self.km > 0 or self.passes < 0:
            raise ValueError("ContinualConfig: buses >= 1, km > 0 and passes >= 0 are required")


def quick_continual(seed: int = 0) -> ContinualConfig:
    from services.trainer.experiment import quick_finetune

    return ContinualConfig(
        rounds=1, seed=seed, buses=2, km=0.15, passes=8, test_passes=24, nominal_scenarios=6,
        replay_samples=120, finetune=quick_finetune(), measure_final=False,
    )  # fmt: skip


def drive_round(policy_dir: str | Path, buses: int, km: float, seed: int, progress: bool):
    """The fleet's km with ``policy_dir``: its clips and per-bus counters."""
    from dtccl.fleet.fleet import FleetConfig, drive_fleet, policy_version
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner

    clips: list[ClipRecord] = []

    def keep(record: ClipRecord) -> str:
        clips.append(record)
        return record.metadata.clip_id

    report = drive_fleet(
        LearnedPlanner.from_checkpoint(policy_dir), ExpertPlanner(), policy_version(policy_dir),
        FleetConfig(buses=buses, km=km, seed=seed), keep, progress=progress,
    )  # fmt: skip
    return clips, report.totals()


def continual(
    policy_dir: str | Path,
    config: ContinualConfig,
    out_dir: str | Path,
    *,
    progress: bool = False,
    log: Log = quiet,
    command: str = "",
) -> dict[str, Any]:
    """Run the rounds; writes ``OUT/continual.json`` and ``OUT/continual.png``."""
    from dtccl.fleet.fleet import policy_version
    from dtccl.planners.learned.planner import LearnedPlanner
    from services.gate.harness import disengagement_scenarios

    out = Path(out_dir)
    work = out / "work"
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    seeds = DataConfig(seed=config.seed).seeds()
    replay_dir = build_replay_data(
        policy_dir, work / "replay-data", config.replay_samples, seeds["replay"], ()
    )
    _, test = collect_clips(policy_dir, "test", config.test_passes, seeds["test"],
                            progress=progress)  # fmt: skip
    if not test.kept:
        raise ValueError("continual: the test passes produced no kept clip (more test passes?)")
    sets = EvalSets(
        tuple(disengagement_scenarios(test.kept)),
        nominal_set(config.nominal_scenarios, seeds["nominal"]),
        tuple(r.metadata.clip_id for r in test.kept),
    )
    log(f"held-out sets: {sets.summary()} ({time.perf_counter() - t0:.0f} s)")
    policy = str(policy_dir)
    evaluations = {policy: evaluate_policy(LearnedPlanner.from_checkpoint(policy), sets)}
    rows: list[dict[str, Any]] = []
    for t in range(config.rounds + (1 if config.measure_final else 0)):
        last = t == config.rounds
        ts = time.perf_counter()
        clips, totals = drive_round(policy, config.buses, config.km, config.seed * 1000 + t,
                                    progress)  # fmt: skip
        means = evaluations[policy].means()
        row: dict[str, Any] = {
            "round": t,
            "policy": policy,
            "policy_version": policy_version(policy),
            "fleet": totals,
            "km_per_disengagement": totals["km_per_disengagement"],
            "disengagement_score": means[DISENGAGEMENT]["score"],
            "nominal_score": means[NOMINAL]["score"],
        }
        if last:
            row["update"] = None
            rows.append(row)
            log(f"final drive: {totals['km']:.2f} km, {totals['events']} events")
            break
        extra = _pass_clips(policy, config, seeds["train"] + t, t, progress)
        round_config = RoundConfig(
            finetune=dataclasses.replace(config.finetune, seed=t), gate=config.gate
        )
        result = run_update(
            clips + extra, policy, evaluations[policy], sets, [replay_dir],
            work / f"round-{t}", round_config, seed=t,
        )  # fmt: skip
        if result.promoted and result.gate is not None and result.gate.candidate is not None:
            evaluations[result.deployed] = result.gate.candidate
        row["update"] = result.as_dict()
        row["seconds"] = round(time.perf_counter() - ts, 1)
        rows.append(row)
        log(f"round {t}: {len(clips)} fleet + {len(extra)} pass clips -> {result.reason}")
        policy = result.deployed
    doc = {
        "experiment": "continual",
        "command": command,
        "config": dataclasses.asdict(config),
        "sets": sets.summary(),
        "rounds": rows,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    doc["figure"] = str(plot_rounds(rows, out / "continual.png"))
    (out / "continual.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")
    return doc


def _pass_clips(policy: str, config: ContinualConfig, seed: int, t: int, progress: bool):
    if not config.passes:
        return []
    report = policy_passes(policy, f"r{t}", config.passes, seed, progress=progress)
    return list(report.clips)


def plot_rounds(rows: list[dict[str, Any]], out_png: Path) -> Path:
    """Scores of the deployed policy and km per disengagement, per round."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["round"] for r in rows]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.4), dpi=110)
    for key, label in (("disengagement_score", "disengagement set"), ("nominal_score", "nominal")):
        a1.plot(x, [100 * r[key] for r in rows], marker="o", label=label)
    a1.set_xlabel("round (deployed policy)")
    a1.set_ylabel("score (×100)")
    a1.set_ylim(0, 100)
    a1.legend(fontsize=8)
    kpd = [r["km_per_disengagement"] for r in rows]
    a2.bar(x, [k if k is not None else 0 for k in kpd], color="#2f9e44")
    for xi, k in zip(x, kpd, strict=True):
        a2.text(xi, (k or 0), "no event" if k is None else f"{k:.2f}", ha="center", fontsize=8)
    a2.set_xlabel("round")
    a2.set_ylabel("km per disengagement")
    for r in rows:
        upd = r.get("update")
        if upd is not None:
            a1.annotate("promoted" if upd["promoted"] else "retained", (r["round"], 5),
                        ha="center", fontsize=7)  # fmt: skip
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def continual_text(doc: dict[str, Any]) -> str:
    lines = ["round  policy                      km/event  dis score  nom score  decision"]
    for r in doc["rounds"]:
        kpd = r["km_per_disengagement"]
        upd = r.get("update")
        lines.append(
            f"{r['round']:>5}  {r['policy_version']:<26}  "
            f"{'-' if kpd is None else f'{kpd:.2f}':>8}  {100 * r['disengagement_score']:>9.1f}  "
            f"{100 * r['nominal_score']:>9.1f}  {upd['reason'] if upd else '(final drive)'}"
        )
    return "\n".join(lines)


__all__ = ["ContinualConfig", "continual", "continual_text", "drive_round", "quick_continual"]
