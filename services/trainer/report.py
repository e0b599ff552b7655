"""The experiment's report: the markdown table, the score plot, loss curves, case studies, and
the paired comparisons (``doc["paired"]``, from ``stats.paired_comparisons``) with their
forest plot."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dtccl.atomic import atomic_file
from services.gate.harness import DISENGAGEMENT, NOMINAL
from services.trainer.stats import COLUMNS, fmt_x100

CASE_KINDS = ("red_light", "slow_lead_guardrail")


def markdown(doc: Mapping[str, Any]) -> str:
    """The paper's table on the disengagement set, plus the nominal score (forgetting)."""
    takeovers = (doc.get("paired") or {}).get("takeovers") or {}
    head = ["Method", *(c for c, _ in COLUMNS), "Nominal score", "Seeds", "Anchors"]
    if takeovers:  # the safety driver's view beside the nuPlan metrics
        head += [f"Takeovers/scene ({s})" for s in (DISENGAGEMENT, NOMINAL)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    in_ablations = False
    for name, row in doc["table"].items():
        if row["ablation"] and not in_ablations:
            lines.append("| *ablations* |" + " |" * (len(head) - 1))
            in_ablations = True
        cells = [fmt_x100(row[DISENGAGEMENT][m]) for _, m in COLUMNS]
        nominal = fmt_x100(row[NOMINAL]["score"])
        failed = f" ({len(row['failed'])} failed)" if row["failed"] else ""
        extra = [_fmt_rate(takeovers.get(name, {}).get(s)) for s in (DISENGAGEMENT, NOMINAL)]
        anchors = [n for n in row.get("triplets", []) if n]
        count = f"{round(sum(anchors) / len(anchors))}" if anchors else "-"
        seeds = str(row["seeds"]) if "seeds" in row and name != "pretrained-il" else "-"
        row_cells = [name + failed, *cells, nominal, seeds, count, *(extra if takeovers else [])]
        lines.append("| " + " | ".join(row_cells) + " |")
    h = doc["headline"]

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{v:+.1f} %"

    def pts(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    drop = h["dtccl_nominal_drop_points"]
    lines += [
        "",
        "Anchors: triplets per augmentation draw (mean over seeds). "
        f"DTCCL vs pre-trained: {pct(h['dtccl_vs_pretrained_pct'])} disengagement score "
        f"(paper: +56 %); vs Direct IL: {pct(h['dtccl_vs_direct_il_pct'])} (paper: +35 %); "
        f"nominal score drop: {pts(drop)} points (goal <= 1).",
    ]
    if h.get("plus_vs_direct_il_pct") is not None or h.get("plus_nominal_drop_points") is not None:
        lines.append(
            f"DTCCL-plus vs Direct IL: {pct(h.get('plus_vs_direct_il_pct'))} (goal >= +35 %); "
            f"nominal score drop: {pts(h.get('plus_nominal_drop_points'))} points (goal <= 1)."
        )
    if doc.get("paired"):
        lines += ["", paired_markdown(doc["paired"])]
    return "\n".join(lines)


def write_all(doc, runs, loss_curves, data, out: Path, config, policy_dir) -> dict[str, Any]:
    figures: dict[str, Any] = {"scores": str(plot_scores(doc, out / "paper-table.png"))}
    if doc.get("paired"):
        figures["paired"] = [str(p) for p in write_paired(doc, out)]
    if loss_curves:
        figures["losses"] = str(plot_losses(loss_curves, out / "paper-table-losses.png"))
    if config.case_studies:
        figures["case_studies"] = case_studies(runs, data, out, policy_dir, config.reactive)
    return figures


def _fmt_rate(cell: Mapping[str, Any] | None) -> str:
    """A per-scene rate (not ×100): ``"0.42 ± 0.05"`` or ``"0.42"`` or ``"-"``."""
    if not cell or cell.get("mean") is None:
        return "-"
    ci = cell.get("ci95")
    if not ci:
        return f"{float(cell['mean']):.2f}"
    return f"{float(cell['mean']):.2f} ± {(ci[1] - ci[0]) / 2:.2f}"


def _fmt_ci(res: Mapping[str, Any], scale: float, unit: str = "") -> str:
    """``"+6.3 [+1.2, +11.4]"``: a bootstrap estimate and its interval, times ``scale``."""
    if res.get("estimate") is None or not res.get("ci"):
        return "-"
    lo, hi = res["ci"]
    return f"{scale * res['estimate']:+.1f}{unit} [{scale * lo:+.1f}, {scale * hi:+.1f}]"


def _fmt_p(p: float | None, resamples: int) -> str:
    if p is None:
        return "-"
    if p <= 1.0 / resamples:  # the bootstrap p-value's floor: no resample crossed 0
        return f"≤ {1.0 / resamples:.2g}"
    return f"{p:.3g}"


def _reading(e: Mapping[str, Any], pct: str, power: float, resamples: int) -> str:
    """One primary endpoint in words: a difference shown, or what the design rules out."""
    d = e["difference"]
    lo, hi = (100 * v for v in d["ci"])
    head = (
        f"- **{e['name']}**: {100 * d['estimate']:+.1f} points [{lo:+.1f}, {hi:+.1f}], "
        f"Holm p {_fmt_p(e['p_holm'], resamples)}"
    )
    if e["significant"]:
        return f"{head}: a difference (the {pct} interval excludes 0 after Holm)."
    return (
        f"{head}: no difference shown; the {pct} interval rules out effects outside "
        f"[{lo:+.1f}, {hi:+.1f}] points, and this design detects "
        f"{100 * e['detectable_difference']:.1f} points with {100 * power:g} % power."
    )


def paired_markdown(paired: Mapping[str, Any]) -> str:
    """The paired-comparison sections (docs/STATISTICS.md) of ``stats.paired_comparisons``'s
    result: endpoints with Holm, per-kind and per-source rows, forgetting counts per seed and
    would-be takeovers per scene."""
    r, level = int(paired["resamples"]), float(paired["level"])
    pct = f"{100 * level:g} %"
    lines = [
        f"### Paired comparisons ({paired['split_set']} sets; two-level bootstrap over scenes "
        f"then seeds, {r} resamples, seed {paired['seed']})",
        "",
        f"Difference of mean score ×100 (candidate − baseline) with its {pct} interval; Holm "
        f"across the primary endpoints at α = {paired['alpha']}; other rows unadjusted "
        f"(significant: the interval excludes 0). Detectable: the difference this design "
        f"finds with {100 * paired['power']:g} % power.",
        "",
        f"| Endpoint | Split | Difference ×100 ({pct} CI) | Relative ({pct} CI) | p | "
        "Holm p | Significant | Detectable ×100 | Scenes (skipped) | Seeds |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in paired["endpoints"]:
        d = e["difference"]
        name = f"**{e['name']}** (primary)" if e["primary"] else e["name"]
        cells = [
            name,
            e["split"],
            _fmt_ci(d, 100.0),
            _fmt_ci(e["relative"], 1.0, " %"),
            _fmt_p(d["p_value"], r),
            _fmt_p(e["p_holm"], r),
            "yes" if e["significant"] else "no",
            f"{100 * e['detectable_difference']:.1f}",
            f"{d['n_scenes']} ({d['n_skipped']})",
            f"{d['seeds_a']} vs {d['seeds_b']}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    reading = [_reading(e, pct, paired["power"], r) for e in paired["endpoints"] if e["primary"]]
    if reading:
        lines += ["", *reading]
    lines += [
        "",
        "#### Per kind and per source (same bootstrap on the subset; no correction)",
        "",
        f"| Endpoint | Subset | Difference ×100 ({pct} CI) | Relative ({pct} CI) | p | Scenes |",
        "|---|---|---|---|---|---|",
    ]
    for e in paired["endpoints"]:
        for field in ("per_kind", "per_source"):
            for label, sub in e[field].items():
                what = f"{field[4:]} {label}"
                if "skipped" in sub:
                    lines.append(f"| {e['name']} | {what} | {sub['skipped']} | | | |")
                    continue
                d = sub["difference"]
                cells = [
                    e["name"],
                    what,
                    _fmt_ci(d, 100.0),
                    _fmt_ci(sub["relative"], 1.0, " %"),
                    _fmt_p(d["p_value"], r),
                    f"{d['n_scenes']} ({d['n_skipped']} skipped)",
                ]
                lines.append("| " + " | ".join(cells) + " |")
    if paired.get("forgetting"):
        lines += [
            "",
            f"#### Forgetting as counts (nominal set; a pass: no at-fault collision and score "
            f"≥ {paired['pass_score']}; McNemar against the pre-trained policy)",
            "",
            "| Method | Seed | π_0 pass → fail | fail → pass | McNemar p | "
            "New at-fault collisions | Skipped |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, f in paired["forgetting"].items():
            for seed, row in f["seeds"].items():
                m = row["mcnemar"]
                faults = len(row["new_at_fault"])
                listed = f" ({', '.join(row['new_at_fault'])})" if faults else ""
                cells = [
                    name,
                    seed,
                    str(m["pass_to_fail"]),
                    str(m["fail_to_pass"]),
                    f"{m['p_value']:.3g}",
                    f"{faults}{listed}",
                    str(row["n_skipped"]),
                ]
                lines.append("| " + " | ".join(cells) + " |")
            lines.append(
                f"| {name} | all | {f['pass_to_fail']} | {f['fail_to_pass']} | "
                f"{f['seeds_mcnemar_significant']} seed(s) p ≤ {paired['alpha']} | "
                f"{f['new_at_fault']} in {f['seeds_with_new_at_fault']} seed(s) | |"
            )
    if paired.get("takeovers"):
        splits = sorted({s for t in paired["takeovers"].values() for s in t})
        lines += [
            "",
            f"#### Would-be takeovers per scene (mean over seeds ± {pct} half-width)",
            "",
            "| Method | " + " | ".join(splits) + " |",
            "|---|" + "---|" * len(splits),
        ]
        for name, t in paired["takeovers"].items():
            lines.append(f"| {name} | " + " | ".join(_fmt_rate(t.get(s)) for s in splits) + " |")
    return "\n".join(lines)


def write_paired(doc: Mapping[str, Any], out: Path) -> list[Path]:
    """The paired comparisons' figures for ``doc["paired"]`` under ``out`` (none without)."""
    if not doc.get("paired"):
        return []
    return [plot_paired(doc["paired"], Path(out) / "paper-table-paired.png")]


def plot_paired(paired: Mapping[str, Any], out_png: Path) -> Path:
    """Forest plot: each endpoint's paired difference ×100 with its interval (primary ones in
    colour, their per-kind rows below them in light colour), a line at 0; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows: list[tuple[str, Mapping[str, Any], str]] = []
    for e in paired["endpoints"]:
        color = "#c92a2a" if e["primary"] else "#495057"
        rows.append((f"{e['name']} ({e['split']})", e["difference"], color))
        if e["primary"]:
            for kind, sub in e["per_kind"].items():
                if "difference" in sub:
                    rows.append((f"kind: {kind}", sub["difference"], "#ffa8a8"))
    fig, ax = plt.subplots(figsize=(7.5, 0.32 * len(rows) + 1.4), dpi=110)
    y = np.arange(len(rows))[::-1]
    for yi, (_, res, color) in zip(y, rows, strict=True):
        if res.get("ci"):
            lo, hi = (100 * v for v in res["ci"])
            ax.plot([lo, hi], [yi, yi], color=color, lw=2)
            ax.plot(100 * res["estimate"], yi, "o", color=color, ms=4)
    ax.axvline(0.0, color="black", lw=0.8, ls="--")
    ax.set_yticks(y, [label for label, _, _ in rows], fontsize=7)
    ax.set_xlabel(f"score difference ×100, candidate − baseline ({100 * paired['level']:g} % CI)")
    ax.set_title(
        f"paired comparisons on the {paired['split_set']} sets (two-level bootstrap, "
        f"{paired['resamples']} resamples)",
        fontsize=9,
    )
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out_png) as f:
        fig.savefig(f, format="png")
    plt.close(fig)
    return out_png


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
            ax.text(float(xi), 2, "no candidate", rotation=90, ha="center", va="bottom", fontsize=7)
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
    """Before (pre-trained) and after (DTCCL-plus, else DTCCL; seed 0) on a red-light and a
    guardrail scene of the test split.

    The nuPlan metrics have no red-light rule, so a scene is judged as the fleet would: each
    policy drives it closed loop with the safety driver watching (``SafetyDriven`` with
    ``take_over=False``, as the replay filter does) and its triggers are recorded. The case is
    the held-out disengagement scene of that kind where "before" drew a trigger and "after"
    none (then by score gain); a generated hotspot scene when the test set has none."""
    dtccl = next(
        (
            r
            for name in ("dtccl-plus", "dtccl")
            for r in runs
            if r.variant == name and r.seed == 0 and r.candidate
        ),
        None,
    )
    if dtccl is None:
        return {"skipped": "no DTCCL candidate"}
    out_doc: dict[str, Any] = {}
    for kind in CASE_KINDS:
        scenes = [(sc, cid) for sc, cid in _with_ids(data.test) if sc.kind == kind]
        if not scenes:
            from dtccl.generation.generator import generate_scenarios, split_specs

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
            "policy": dtccl.variant,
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
    ids = (
        getattr(sets, "ids", {}).get("disengagement")
        or sets.disengagement_ids
        or tuple(f"scene {i}" for i in range(len(sets.disengagement)))
    )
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
    from dtccl.world.catalogue.networks import load_network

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
    from dtccl.world.catalogue.networks import load_network

    road_map = load_network(scene.network)
    # Both at the moment the safety driver first reacted to "before" (where the two runs
    # differ), else at the end of the run.
    first = min(runs[0].triggers.values(), default=None)
    frame = scene.num_frames - 1
    if first is not None:
        frame = min(scene.history_steps + round(first / scene.dt) + 5, frame)
    tiles: list[Path] = []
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


__all__ = [
    "case_studies",
    "draw_before_after",
    "markdown",
    "paired_markdown",
    "plot_losses",
    "plot_paired",
    "plot_scores",
    "watch",
    "write_paired",
]
