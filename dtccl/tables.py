"""Plain-text tables for a terminal: aligned columns, and the metric and bus-rule tables of a
closed-loop summary (``dtccl.evaluation``'s ``summary()`` / ``rules_summary()``)."""

from __future__ import annotations


def format_table(rows: list[list[str]]) -> str:
    """``rows`` (the first: the header) as aligned columns: the first left, the others right."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = [
        "  ".join(
            c.rjust(w) if j else c.ljust(w) for j, (c, w) in enumerate(zip(r, widths, strict=True))
        )
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def bus_rules_table_text(summary: dict | None) -> str:
    """The bus rules (×100, over the runs each applies to; n = how many) per scenario kind."""
    from dtccl.metrics.bus_rules import BUS_RULE_NAMES

    if not summary:
        return ""
    groups = summary.get("groups", {})

    def cell(table: dict, name: str) -> str:
        v, n = table["mean"].get(name), table["count"].get(name, 0)
        return "-" if v is None else f"{100 * v:.1f} ({n})"

    rows = [["bus rule (n)", "all", *groups]]
    for name in BUS_RULE_NAMES:
        rows.append([name, cell(summary, name), *(cell(groups[g], name) for g in groups)])
    return format_table(rows)


def metric_table_text(summary: dict) -> str:
    """Per-metric table (×100): overall and per scenario kind (``aggregate``'s output)."""
    from dtccl.metrics.config import METRIC_NAMES, SCORE

    groups = summary.get("groups", {})
    rows = [["metric", "all", *groups]]
    for name in (*METRIC_NAMES, SCORE):
        row = [name, f"{100 * summary['mean'][name]:.2f}"]
        row += [f"{100 * groups[g]['mean'][name]:.2f}" for g in groups]
        rows.append(row)
    counts = ["scenarios", str(summary["num_scenarios"])]
    counts += [str(groups[g]["num_scenarios"]) for g in groups]
    rows.append(counts)
    return format_table(rows)
