"""The experiment's report: the markdown table, the score plot, loss curves, case studies."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from services.gate.harness import DISENGAGEMENT, NOMINAL
from services.trainer.stats import COLUMNS, fmt_x100

CASE_KINDS = ("red_light", "slow_lead_guardrail")


def markdown(doc: Mapping[str, Any]) -> str:
    """The paper's table on the disengagement set, plus the nominal score (forgetting)."""
    head = ["Method", *(c for c, _ in COLUMNS), "Nominal score"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    in_ablations = False
    for name, row in doc["table"].items():
        if row["ablation"] and not in_ablations:
            lines.append("| *ablations* |" + " |" * (len(head) - 1))
            in_ablations = True
        cells = [fmt_x100(row[DISENGAGEMENT][m]) for _, m in COLUMNS]
        nominal = fmt_x100(row[NOMINAL]["score"])
        failed = f" ({len(row['failed'])} failed)" if row["failed"] else ""
        lines.append("| " + " | ".join([name + failed, *cells, nominal]) + " |")
    h = doc["headline"]

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{v:+.1f} %"

    drop = h["dtccl_nominal_drop_points"]
    lines += [
        "",
        f"DTCCL vs pre-trained: {pct(h['dtccl_vs_pretrained_pct'])} disengagement score "
        f"(paper: +56 %); vs Direct IL: {pct(h['dtccl_vs_direct_il_pct'])} (paper: +35 %); "
        f"nominal score drop: {'-' if drop is None else f'{drop:.2f}'} points (goal <= 1).",
    ]
    return "\n".join(lines)


def write_all(doc, runs, loss_curves, data, out: Path, config, policy_dir) -> dict[str, Any]:
    figures: dict[str, Any] = {"scores": str(plot_scores(doc, out / "paper-table.png"))}
    if loss_curves:
        figures["losses"] = str(plot_losses(loss_curves, out / "paper-table-losses.png"))
    if config.case_studies:
        figures["case_studies"] = case_studies(runs, data, out, policy_dir, config.reactive)
    return figures


def plot_scores(doc: Mapping[str, Any], out_png: Path) -> Path:
    """Disengagement and nominal score per variant, with the 95 % interval over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(doc["table"])
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(names) + 2), 4.2), dpi=110)
    x = np.arange(len(names))
    for off, split, color in ((-0.2, DISENGAGEMENT, "#d9480f"), (0.2, NOMINAL, "#1c7ed6")):
        means, errs = [], []
        for n in names:
            cell = doc["table"][n][split]["score"]
            m = cell["mean"]
            means.append(np.nan if m is None else 100 * m)
            ci = cell["ci95"]
            errs.append(0.0 if not ci else 100 * (ci[1] - ci[0]) / 2)
        ax.bar(x + off, means, 0.4, yerr=errs, capsize=3, color=color, label=f"{split} set")
    for xi, n in zip(x, names, strict=True):
        if doc["table"][n][DISENGAGEMENT]["score"]["mean"] is None:
            ax.text(xi, 2, "no candidate", rotation=90, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("score (×100)")
    ax.set_ylim(0, 100)
    ax.legend(loc="lower right", fontsize=8)
    seeds = doc["config"]["seeds"]
    ax.set_title(f"closed-loop score, mean and 95 % interval over {seeds} seed(s)", fontsize=10)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def plot_losses(curves: Mapping[str, Sequence[Mapping[str, Any]]], out_png: Path) -> Path:
    """Total loss and its terms per step for each variant (seed 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    present = {k for c in curves.values() for row in c for k in row}
    panels = [k for k in ("loss", "imitation", "cl", "stab", "distill_traj") if k in present]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.0), dpi=100)
    for ax, key in zip(np.atleast_1d(axes), panels, strict=True):
        for name, rows in curves.items():
            ys = [row[key] for row in rows if key in row]
            if ys:
                ax.plot(range(1, len(ys) + 1), ys, label=name, lw=1)
        ax.set_title(key, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
    np.atleast_1d(axes)[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def case_studies(runs, data, out: Path, policy_dir, reactive: bool) -> dict[str, Any]:
    """Before (pre-trained) and after (DTCCL, seed 0) on a red-light and a guardrail scene.

    The nuPlan metrics have no red-light rule, so a scene is judged as the fleet would: each
    policy drives it closed loop with the safety driver watching (``SafetyDriven`` with
    ``take_over=False``, as the replay filter does) and its triggers are recorded. The case is
    the held-out disengagement scene of that kind where "before" drew a trigger and "after"
    none (then by score gain); a generated hotspot scene when the test set has none."""
    dtccl = next((r for r in runs if r.variant == "dtccl" and r.seed == 0 and r.candidate), None)
    if dtccl is None:
        return {"skipped": "no DTCCL candidate"}
    out_doc: dict[str, Any] = {}
    for kind in CASE_KINDS:
        scenes = [(sc, cid) for sc, cid in _with_ids(data.sets) if sc.kind == kind]
        if not scenes:
            from dtccl.world.generator import generate_scenarios, split_specs

            sc = generate_scenarios(split_specs(kind, 1, 0))[0]
            scenes = [(sc, f"generated {kind} scene (the test set has none)")]
        before = [watch(policy_dir, sc, reactive) for sc, _ in scenes]
        after = [watch(dtccl.candidate, sc, reactive) for sc, _ in scenes]

        pairs = list(zip(before, after, strict=True))
        best = max(range(len(scenes)), key=lambda j: _rank(pairs[j], j))
        scene, source = scenes[best]
        png = out / f"case-{kind}.png"
        draw_before_after(scene, (before[best], after[best]), png)
        out_doc[kind] = {
            "png": str(png),
            "scene": source,
            "before": {"score": before[best].score, "safety_driver": before[best].triggers},
            "after": {"score": after[best].score, "safety_driver": after[best].triggers},
            "scenes_of_kind": len(scenes),
            "fixed": sum(bool(b.triggers) and not a.triggers for b, a in pairs),
            "broken": sum(not b.triggers and bool(a.triggers) for b, a in pairs),
        }
    return out_doc


def _rank(pair: tuple[Watched, Watched], j: int) -> tuple[int, float, int]:
    """Prefer a scene the update fixed (a trigger before, none after), then the score gain."""
    before, after = pair
    fixed = bool(before.triggers) and not after.triggers
    return (int(fixed), float(np.nan_to_num(after.score - before.score)), -j)


def _with_ids(sets):
    ids = sets.disengagement_ids or tuple(f"scene {i}" for i in range(len(sets.disengagement)))
    return list(zip(sets.disengagement, ids, strict=True))


class Watched:
    """A closed-loop run with the safety driver watching: what it would have done."""

    def __init__(self, result, score, triggers: dict[str, float]) -> None:
        self.result, self.score_obj, self.triggers = result, score, triggers

    @property
    def score(self) -> float:
        return float(self.score_obj.score)


def watch(policy_dir, scene, reactive: bool = True) -> Watched:
    """``policy_dir`` drives ``scene``; ``triggers``: safety-driver trigger -> first time (s
    after "now") it fired (empty: the human would not have taken over)."""
    from dtccl.clips.record import TRIGGER_NAMES
    from dtccl.evaluation import metric_inputs
    from dtccl.fleet.safety_driver import SafetyDriverConfig
    from dtccl.fleet.supervised import SafetyDriven
    from dtccl.metrics import evaluate_run
    from dtccl.planners.expert import ExpertPlanner
    from dtccl.planners.learned.planner import LearnedPlanner
    from dtccl.sim.simulator import Simulator
    from dtccl.world.networks import load_network

    config = SafetyDriverConfig(discretionary_per_km=0.0)
    watcher = SafetyDriven(
        LearnedPlanner.from_checkpoint(policy_dir), ExpertPlanner(), config, 1,
        scene.num_frames, scene.dt, 0, take_over=False,
    )  # fmt: skip
    result = Simulator().rollout(watcher, [scene], reactive=reactive)
    score = evaluate_run(metric_inputs(result, {scene.network: load_network(scene.network)})[0])
    h = result.start_frame
    triggers = {}
    for bit, name in TRIGGER_NAMES.items():
        fired = np.flatnonzero((watcher.trigger[0] & bit) != 0)
        if fired.size:
            triggers[name] = round(float((fired[0] - h) * scene.dt), 1)
    return Watched(result, score, triggers)


def draw_before_after(scene, runs: tuple[Watched, Watched], out_png: Path) -> Path:
    """The two runs side by side at the last frame, titled with score and safety driver."""
    from PIL import Image

    from dtccl.render import render_scenario
    from dtccl.world.networks import load_network

    road_map = load_network(scene.network)
    # Both at the moment the safety driver first reacted to "before" (where the two runs
    # differ), else at the end of the run.
    first = min(runs[0].triggers.values(), default=None)
    frame = scene.num_frames - 1
    if first is not None:
        frame = min(scene.history_steps + round(first / scene.dt) + 5, frame)
    tiles = []
    for label, run in zip(("before: pre-trained", "after: DTCCL"), runs, strict=True):
        r, a = run.result, scene.agents.num_agents
        driver = (
            "takeover: " + ", ".join(f"{k} {v} s" for k, v in run.triggers.items())
            if run.triggers
            else "no takeover"
        )
        tile = out_png.with_name(f".{out_png.stem}-{len(tiles)}.png")
        render_scenario(
            road_map, scene, tile, ego_states=r.ego[0],
            agent_states=(r.agent_xy[0, :a], r.agent_yaw[0, :a], r.agent_valid[0, :a]),
            frame=frame,
            title=f"{label} · {100 * run.score:.1f} · {driver}",
            metrics={n: m.value for n, m in run.score_obj.results.items()},
        )  # fmt: skip
        tiles.append(tile)
    images = [Image.open(t).convert("RGB") for t in tiles]
    size = (sum(i.width for i in images), max(i.height for i in images))
    canvas = Image.new("RGB", size, "white")
    x = 0
    for im in images:
        canvas.paste(im, (x, 0))
        x += im.width
    canvas.save(out_png)
    for t in tiles:
        t.unlink(missing_ok=True)
    return out_png


__all__ = ["case_studies", "draw_before_after", "markdown", "plot_losses", "plot_scores", "watch"]
