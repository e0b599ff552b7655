"""Pictures of learning: training curves and learned-vs-expert score bars (matplotlib PNG)."""

from __future__ import annotations

from pathlib import Path

from dtccl.atomic import atomic_file


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as f:
        fig.savefig(f, format="png", dpi=110)


def plot_training_curves(history: list[dict], path: str | Path) -> Path:
    """Train / validation loss and validation ADE / FDE per epoch."""
    plt = _figure()
    path = Path(path)
    epochs = [r["epoch"] for r in history]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.8))
    for split, style in (("train", "-o"), ("val", "-s")):
        ax0.plot(epochs, [r[split]["loss"] for r in history], style, label=f"{split} loss")
    ax0.set_xlabel("epoch")
    ax0.set_ylabel("smooth-L1 + CE")
    ax0.set_yscale("log")
    ax0.legend()
    ax0.grid(alpha=0.3)
    for key in ("ade", "fde"):
        if key in history[0]["val"]:
            ax1.plot(epochs, [r["val"][key] for r in history], "-o", label=f"val {key.upper()}")
    ax1.set_xlabel("epoch")
    ax1.set_ylabel("m (target mode)")
    ax1.legend()
    ax1.grid(alpha=0.3)
    fig.suptitle("imitation pretraining")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def plot_score_by_kind(tables: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """Grouped bars of the composite score (×100) per scenario kind, one bar per planner.

    ``tables``: planner name -> ``aggregate`` output (with ``groups``).
    """
    import numpy as np

    plt = _figure()
    path = Path(path)
    kinds: list[str] = []
    for table in tables.values():
        kinds += [k for k in table.get("groups", {}) if k not in kinds]
    kinds.append("all")
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(kinds) + 2), 4))
    width = 0.8 / max(1, len(tables))
    x = np.arange(len(kinds))
    for j, (name, table) in enumerate(tables.items()):
        groups = table.get("groups", {})
        vals = [
            100
            * (
                table["mean"]["score"]
                if k == "all"
                else groups.get(k, {}).get("mean", {}).get("score", np.nan)
            )
            for k in kinds
        ]
        bars = ax.bar(x + (j - (len(tables) - 1) / 2) * width, vals, width, label=name)
        ax.bar_label(bars, fmt="%.0f", fontsize=7)
    ax.set_xticks(x, kinds, rotation=20, ha="right")
    ax.set_ylabel("nuPlan composite score (×100)")
    ax.set_ylim(0, 105)
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path
