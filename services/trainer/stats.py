"""Means with 95 % intervals over seeds, the paper's table columns, and paired statistics.

The paired part (docs/STATISTICS.md): per-scene scores of two policies on the same scenes, a
two-level bootstrap (scenes, then seeds) for the interval and p-value of their difference, Holm
across the primary endpoints, McNemar for pass->fail counts on a fixed scene set, and the
difference such a design can detect. Pure numpy/scipy functions over plain arrays and the
experiment's ``doc["per_scene"]``; seeded, so the same inputs give the same numbers."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# The paper's columns and the nuPlan metric behind each (docs/RESULTS.md).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("Score", "score"),
    ("Collisions", "no_ego_at_fault_collisions"),
    ("Drivable", "drivable_area_compliance"),
    ("Direction", "driving_direction_compliance"),
    ("TTC", "time_to_collision_within_bound"),
    ("Comfort", "ego_is_comfortable"),
    ("Speed", "speed_limit_compliance"),
    ("Progress", "ego_progress_along_expert_route"),
)


def mean_ci(values: Sequence[float | None], level: float = 0.95) -> dict[str, object]:
    """``{"mean", "ci95": [lo, hi] | None, "n", "values"}`` of the finite ``values``: a
    Student-t interval over seeds (None with fewer than two values)."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    n = len(xs)
    if n == 0:
        return {"mean": None, "ci95": None, "n": 0, "values": []}
    mean = sum(xs) / n
    if n < 2:
        return {"mean": mean, "ci95": None, "n": n, "values": xs}
    from scipy import stats

    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "n": n, "values": xs}


def fmt_x100(cell: Mapping[str, Any]) -> str:
    """A table cell ×100: ``"56.3 ± 2.1"`` (half-width of the 95 % interval) or ``"56.3"``."""
    mean = cell.get("mean")
    if mean is None:
        return "-"
    ci = cell.get("ci95")
    if not ci:
        return f"{100 * float(mean):.1f}"
    lo, hi = ci
    return f"{100 * float(mean):.1f} ± {100 * (hi - lo) / 2:.1f}"


def relative_gain(new: float | None, old: float | None) -> float | None:
    """``(new - old) / old`` in percent (None when undefined)."""
    if new is None or old is None or old == 0:
        return None
    return 100.0 * (new - old) / old


# --- paired comparisons (docs/STATISTICS.md) ----------------------------------------------

PRETRAINED = "pretrained-il"
STATISTICS = ("difference", "relative")


def _scores(x: object, side: str) -> np.ndarray:
    """``x`` as a float array ``(seeds, scenes)`` (a 1-D input is one seed; None -> NaN)."""
    arr = np.array(x, dtype=float)  # None -> nan
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{side}: expected scores of shape (seeds, scenes), got {arr.shape}")
    return arr


def _paired(a: object, b: object) -> tuple[np.ndarray, np.ndarray, int]:
    """Both sides on the scenes that are valid in every seed of both; the number skipped."""
    xa, xb = _scores(a, "a"), _scores(b, "b")
    if xa.shape[1] != xb.shape[1]:
        raise ValueError(
            f"paired scores need the same scenes: a has {xa.shape[1]}, b has {xb.shape[1]}"
        )
    keep = np.isfinite(xa).all(axis=0) & np.isfinite(xb).all(axis=0)
    if not keep.any():
        raise ValueError("no scene is valid on both sides (every pair has a null score)")
    return xa[:, keep], xb[:, keep], int((~keep).sum())


def _weights(rng: np.random.Generator, n: int, resamples: int) -> np.ndarray:
    """``(resamples, n)`` bootstrap weights: counts of a draw of ``n`` with replacement, / n.

    The count vector of a resample is all a mean needs, and a weighted mean replaces fancy
    indexing, so the whole bootstrap is a few matrix products."""
    draws = rng.integers(0, n, (resamples, n)) + n * np.arange(resamples)[:, None]
    return np.bincount(draws.ravel(), minlength=resamples * n).reshape(resamples, n) / n


def _two_level_means(
    xa: np.ndarray, xb: np.ndarray, rng: np.random.Generator, resamples: int
) -> tuple[np.ndarray, np.ndarray]:
    """Bootstrap means ``(resamples,)`` of each side: scenes drawn once per resample and
    shared by both sides (the pairing), then each side's seeds drawn on their own."""
    scenes = _weights(rng, xa.shape[1], resamples)  # (R, N)
    seeds_a = _weights(rng, xa.shape[0], resamples)  # (R, Sa)
    seeds_b = _weights(rng, xb.shape[0], resamples)  # (R, Sb)
    mean_a = np.einsum("rn,rn->r", seeds_a @ xa, scenes)
    mean_b = np.einsum("rn,rn->r", seeds_b @ xb, scenes)
    return mean_a, mean_b


def _statistic(mean_a: np.ndarray | float, mean_b: np.ndarray | float, statistic: str) -> Any:
    """The difference of means, or the relative gain in % (inf/nan over a zero base)."""
    if statistic == "difference":
        return mean_a - mean_b
    with np.errstate(divide="ignore", invalid="ignore"):
        return 100.0 * (np.asarray(mean_a) - mean_b) / mean_b


def _check_bootstrap_args(resamples: int, level: float, statistic: str) -> None:
    if statistic not in STATISTICS:
        raise ValueError(f"statistic must be one of {STATISTICS}, got {statistic!r}")
    if not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be a positive integer, got {resamples!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")


def paired_bootstrap(
    a: object,
    b: object,
    *,
    resamples: int = 10000,
    seed: int = 0,
    level: float = 0.95,
    statistic: str = "difference",
) -> dict[str, Any]:
    """Two-level paired bootstrap of ``mean(a) - mean(b)`` (or the relative gain in %).

    ``a``: ``(seeds_a, scenes)`` per-scene scores of policy A, ``b``: ``(seeds_b, scenes)``
    of policy B on the *same* scenes in the same order (a 1-D array is one seed; NaN/None is an
    invalid scene and drops that scene from both sides). Each resample draws the scenes with
    replacement (the same indices for both sides), then each side's seeds with replacement.

    Returns ``{"statistic", "estimate", "ci": [lo, hi], "level", "p_value", "se", "mean_a",
    "mean_b", "n_scenes", "n_skipped", "seeds_a", "seeds_b", "resamples", "seed"}``:
    ``estimate`` on the data as given (``(mean_a - mean_b) / mean_b * 100`` for "relative"),
    ``ci`` the percentile interval, ``p_value`` two-sided ``2 min(P(d <= 0), P(d >= 0))``
    floored at ``1 / resamples`` and capped at 1, ``se`` the bootstrap standard deviation.
    For "relative" with ``mean_b == 0`` the estimate, interval and se are None."""
    _check_bootstrap_args(resamples, level, statistic)
    return _bootstrap(a, b, (statistic,), resamples=resamples, seed=seed, level=level)[statistic]


def _bootstrap(
    a: object,
    b: object,
    statistics: Sequence[str],
    *,
    resamples: int,
    seed: int,
    level: float,
) -> dict[str, dict[str, Any]]:
    """:func:`paired_bootstrap`'s result for each of ``statistics`` from one set of draws
    (exactly what separate calls with the same seed give, at the cost of one)."""
    xa, xb, skipped = _paired(a, b)
    rng = np.random.default_rng(seed)
    mean_a, mean_b = _two_level_means(xa, xb, rng, resamples)
    obs_a, obs_b = float(xa.mean()), float(xb.mean())
    # The sign of the relative gain is the sign of the difference (for a positive base), so
    # both statistics share one p-value: the difference's.
    diff = mean_a - mean_b
    p = 2.0 * min(float(np.mean(diff <= 0)), float(np.mean(diff >= 0)))
    p = min(1.0, max(p, 1.0 / resamples))
    tail = 100.0 * (1.0 - level) / 2.0
    results: dict[str, dict[str, Any]] = {}
    for statistic in statistics:
        dist = np.asarray(_statistic(mean_a, mean_b, statistic), dtype=float)
        estimate = float(_statistic(obs_a, obs_b, statistic))
        out: dict[str, Any] = {
            "statistic": statistic,
            "estimate": estimate,
            "ci": None,
            "level": level,
            "p_value": p,
            "se": None,
            "mean_a": obs_a,
            "mean_b": obs_b,
            "n_scenes": int(xa.shape[1]),
            "n_skipped": skipped,
            "seeds_a": int(xa.shape[0]),
            "seeds_b": int(xb.shape[0]),
            "resamples": resamples,
            "seed": seed,
        }
        if np.isfinite(estimate) and np.isfinite(dist).all():
            lo, hi = np.percentile(dist, [tail, 100.0 - tail])
            out["ci"] = [float(lo), float(hi)]
            out["se"] = float(dist.std(ddof=1)) if resamples > 1 else 0.0
        else:
            out["estimate"] = None  # a relative gain over a zero base (data or a resample)
        results[statistic] = out
    return results


def holm(pvalues: Mapping[str, float], alpha: float = 0.05) -> dict[str, dict[str, Any]]:
    """Holm-Bonferroni step-down over the named ``pvalues``.

    Returns ``{name: {"p", "p_holm", "reject", "rank"}}``: ``rank`` 1 for the smallest p,
    ``p_holm = max_{j <= rank} min(1, (m - j + 1) p_(j))`` (monotone in rank, capped at 1),
    ``reject`` when ``p_holm <= alpha`` (the family-wise error rate is at most ``alpha``)."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    for name, p in pvalues.items():
        if not (isinstance(p, int | float) and 0.0 <= float(p) <= 1.0):
            raise ValueError(f"p-value of {name!r} must be a number in [0, 1], got {p!r}")
    order = sorted(pvalues, key=lambda k: float(pvalues[k]))  # stable: ties keep input order
    m = len(order)
    out: dict[str, dict[str, Any]] = {}
    running = 0.0
    for rank, name in enumerate(order, start=1):
        p = float(pvalues[name])
        running = max(running, min(1.0, (m - rank + 1) * p))
        out[name] = {"p": p, "p_holm": running, "reject": running <= alpha, "rank": rank}
    return {name: out[name] for name in pvalues}


def mcnemar(base_pass: object, cand_pass: object) -> dict[str, Any]:
    """Exact McNemar test of two policies' pass/fail on the same scenes (same order).

    Returns ``{"n", "both_pass", "both_fail", "pass_to_fail", "fail_to_pass", "p_value"}``:
    ``pass_to_fail`` (b) scenes the base passes and the candidate fails, ``fail_to_pass`` (c)
    the reverse, ``p_value`` the exact two-sided binomial test of b out of b + c at 1/2
    (1.0 when b + c = 0: no discordant scene, no evidence of a change)."""
    base = np.asarray(base_pass)
    cand = np.asarray(cand_pass)
    if base.ndim != 1 or cand.ndim != 1 or base.shape != cand.shape:
        raise ValueError(
            f"mcnemar needs two 1-D pass arrays on the same scenes, got {base.shape} "
            f"and {cand.shape}"
        )
    if base.dtype != bool or cand.dtype != bool:
        raise ValueError("mcnemar's pass arrays must be booleans (the caller defines a pass)")
    b = int((base & ~cand).sum())
    c = int((~base & cand).sum())
    p = 1.0
    if b + c:
        from scipy.stats import binomtest

        p = float(binomtest(b, b + c, 0.5, alternative="two-sided").pvalue)
    return {
        "n": int(base.size),
        "both_pass": int((base & cand).sum()),
        "both_fail": int((~base & ~cand).sum()),
        "pass_to_fail": b,
        "fail_to_pass": c,
        "p_value": p,
    }


def _detectable_factor(alpha: float, power: float) -> float:
    """``z_{1-alpha/2} + z_{power}``: a two-sided test at ``alpha`` finds a true difference
    of this many standard errors with probability ``power`` (normal approximation)."""
    from scipy.stats import norm

    return float(norm.ppf(1.0 - alpha / 2.0) + norm.ppf(power))


def detectable_difference(
    a: object,
    b: object,
    *,
    power: float = 0.8,
    alpha: float = 0.05,
    resamples: int = 2000,
    seed: int = 0,
) -> dict[str, Any]:
    """The smallest true difference of means that this design detects with ``power``.

    ``a``, ``b`` as in :func:`paired_bootstrap`. The two-level bootstrap's standard deviation
    of the difference is the design's standard error; a two-sided test at ``alpha`` then
    detects ``(z_{1-alpha/2} + z_{power}) * se`` with probability ``power`` (normal
    approximation; :func:`simulated_power` checks it by simulation).

    Returns ``{"difference", "se", "power", "alpha", "n_scenes", "n_skipped", "seeds_a",
    "seeds_b"}``, ``difference`` on the scores' scale (×100 for points)."""
    if not 0.0 < power < 1.0 or not 0.0 < alpha < 1.0:
        raise ValueError(f"power and alpha must lie in (0, 1), got {power!r}, {alpha!r}")
    res = paired_bootstrap(a, b, resamples=resamples, seed=seed)
    se = float(res["se"])
    return {
        "difference": _detectable_factor(alpha, power) * se,
        "se": se,
        "power": power,
        "alpha": alpha,
        **{k: res[k] for k in ("n_scenes", "n_skipped", "seeds_a", "seeds_b")},
    }


def simulated_power(
    a: object,
    b: object,
    effect: float,
    *,
    alpha: float = 0.05,
    simulations: int = 200,
    resamples: int = 1000,
    seed: int = 0,
) -> dict[str, Any]:
    """Probability that the paired bootstrap's ``1 - alpha`` interval excludes 0 when the true
    difference of means is ``effect``, simulated on the observed spread.

    Each simulation draws a new experiment from the data (scenes with replacement, shared;
    each side's seeds with replacement), with A shifted so that its mean difference from B is
    ``effect`` on the observed data, and runs the two-level bootstrap on it.

    Returns ``{"power", "effect", "alpha", "simulations", "resamples", "n_scenes",
    "seeds_a", "seeds_b"}``."""
    if not isinstance(simulations, int) or simulations < 1:
        raise ValueError(f"simulations must be a positive integer, got {simulations!r}")
    _check_bootstrap_args(resamples, 1.0 - alpha, "difference")
    xa, xb, _ = _paired(a, b)
    xa = xa - (xa.mean() - xb.mean()) + effect
    rng = np.random.default_rng(seed)
    n, sa, sb = xa.shape[1], xa.shape[0], xb.shape[0]
    tail = 100.0 * alpha / 2.0
    hits = 0
    for _ in range(simulations):
        scenes = rng.integers(0, n, n)
        da = xa[rng.integers(0, sa, sa)][:, scenes]
        db = xb[rng.integers(0, sb, sb)][:, scenes]
        mean_a, mean_b = _two_level_means(da, db, rng, resamples)
        lo, hi = np.percentile(mean_a - mean_b, [tail, 100.0 - tail])
        hits += int(lo > 0 or hi < 0)
    return {
        "power": hits / simulations,
        "effect": effect,
        "alpha": alpha,
        "simulations": simulations,
        "resamples": resamples,
        "n_scenes": n,
        "seeds_a": sa,
        "seeds_b": sb,
    }


@dataclass(frozen=True)
class Endpoint:
    """One paired comparison: candidate ``a`` against baseline ``b`` on ``split``
    ("disengagement" or "nominal"); the ``primary`` ones share the Holm correction."""

    name: str
    a: str
    b: str
    split: str
    primary: bool = False


def standard_endpoints(variants: Collection[str]) -> list[Endpoint]:
    """The issue-17 endpoints among ``variants``: primary, the contrastive term and the gain
    over Direct IL, for ``dtccl`` and ``dtccl-plus``; secondary, the gain over the pre-trained
    policy, the fairness control ``direct-il + L_stab``, and each candidate's nominal score
    against the pre-trained policy (forgetting)."""
    d, n = "disengagement", "nominal"
    rows = [
        Endpoint("dtccl-plus vs direct-il", "dtccl-plus", "direct-il", d, True),
        Endpoint("dtccl-plus: L_CL", "dtccl-plus", "dtccl-plus w/o L_CL", d, True),
        Endpoint("dtccl vs direct-il", "dtccl", "direct-il", d, True),
        Endpoint("dtccl: L_CL (w2 = 0)", "dtccl", "dtccl w2=0", d, True),
        Endpoint("dtccl-plus vs direct-il + L_stab", "dtccl-plus", "direct-il + L_stab", d),
        Endpoint("dtccl vs direct-il + L_stab", "dtccl", "direct-il + L_stab", d),
        Endpoint("dtccl-plus vs dtccl", "dtccl-plus", "dtccl", d),
    ]
    for cand in ("dtccl-plus", "dtccl", "direct-il + L_stab", "direct-il", "augmented-il"):
        rows.append(Endpoint(f"{cand} vs pretrained-il", cand, PRETRAINED, d))
    for cand in ("dtccl-plus", "dtccl", "direct-il + L_stab", "direct-il", "augmented-il"):
        rows.append(Endpoint(f"{cand} nominal vs pretrained-il", cand, PRETRAINED, n))
    return [e for e in rows if e.a in variants and e.b in variants]


def _as_endpoint(e: Endpoint | Sequence[Any]) -> Endpoint:
    if isinstance(e, Endpoint):
        return e
    if isinstance(e, str) or len(e) not in (4, 5):
        raise ValueError(
            f"an endpoint is (name, variant_a, variant_b, split[, primary]), got {e!r}"
        )
    return Endpoint(*e)


def check_per_scene(
    doc: Mapping[str, Any], split_set: str = "test"
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``doc["per_scene"]``'s scenes of ``split_set`` (split -> scene list) and runs (variant
    -> seed -> run), checked: scene ids unique per split, each scene with a kind and a source
    ("clip" or "generated"), every run of every variant and seed with each split and one
    score, at-fault flag (a bool) and takeover count per scene. A ValueError names the first
    thing missing or mismatched."""
    per = doc.get("per_scene")
    if not isinstance(per, Mapping) or "scenes" not in per or "runs" not in per:
        raise ValueError(
            "doc['per_scene'] lacks 'scenes' and 'runs' (an experiment JSON from an older "
            "layout, which stored per-scene scores of the pre-trained policy only)"
        )
    if split_set not in per["scenes"]:
        raise ValueError(
            f"per_scene.scenes has no split set {split_set!r} (has {sorted(per['scenes'])})"
        )
    scenes = per["scenes"][split_set]
    if not scenes:
        raise ValueError(f"per_scene.scenes.{split_set} has no split")
    for split, listed in scenes.items():
        ids = [sc.get("id") for sc in listed]
        if len(set(ids)) != len(ids):
            raise ValueError(f"per_scene.scenes.{split_set}.{split} repeats a scene id")
        for sc in listed:
            if "kind" not in sc or sc.get("source") not in ("clip", "generated"):
                raise ValueError(
                    f"per_scene.scenes.{split_set}.{split}: scene {sc.get('id')!r} needs a "
                    f"'kind' and a 'source' of 'clip' or 'generated', got {sc!r}"
                )
    runs: dict[str, Any] = {}
    for variant, seeds in per["runs"].items():
        if not seeds:
            raise ValueError(f"per_scene.runs[{variant!r}] has no seed")
        for seed, run in seeds.items():
            where = f"per_scene.runs[{variant!r}][{seed!r}]"
            if split_set not in run:
                raise ValueError(f"{where} has no split set {split_set!r}")
            for split, listed in scenes.items():
                got = run[split_set].get(split)
                if got is None:
                    raise ValueError(f"{where}.{split_set} has no split {split!r}")
                for key in ("score", "at_fault", "takeovers"):
                    if key not in got:
                        raise ValueError(f"{where}.{split_set}.{split} has no {key!r}")
                    if len(got[key]) != len(listed):
                        raise ValueError(
                            f"{where}.{split_set}.{split}.{key} has {len(got[key])} values "
                            f"for {len(listed)} scenes"
                        )
                if not all(isinstance(x, bool | np.bool_) for x in got["at_fault"]):
                    raise ValueError(f"{where}.{split_set}.{split}.at_fault must be booleans")
        runs[variant] = seeds
    return scenes, runs


def _matrix(
    runs: Mapping[str, Any], variant: str, split_set: str, split: str, key: str
) -> tuple[list[str], np.ndarray]:
    """``(seeds, scenes)`` array of ``key`` for ``variant`` (seeds in numeric order)."""
    seeds = sorted(runs[variant], key=lambda s: (len(s), s))
    dtype = bool if key == "at_fault" else float  # a null score or takeover count -> NaN
    rows = [runs[variant][s][split_set][split][key] for s in seeds]
    return seeds, np.array(rows, dtype=dtype)


def passes(score: np.ndarray, at_fault: np.ndarray, pass_score: float) -> np.ndarray:
    """A scene passes with no at-fault collision and a score of at least ``pass_score``."""
    with np.errstate(invalid="ignore"):
        return (~at_fault) & (score >= pass_score)


def _both(a: np.ndarray, b: np.ndarray, **kw: Any) -> dict[str, Any]:
    """The difference and relative bootstraps, from the same resamples."""
    return _bootstrap(a, b, STATISTICS, **kw)


def _subsets(listed: Sequence[Mapping[str, Any]], field: str) -> dict[str, np.ndarray]:
    values = [str(s.get(field)) for s in listed]
    return {v: np.array([x == v for x in values]) for v in sorted(set(values))}


def _sub_rows(
    xa: np.ndarray, xb: np.ndarray, masks: Mapping[str, np.ndarray], **kw: Any
) -> dict[str, Any]:
    rows: dict[str, Any] = {}
    for label, mask in masks.items():
        if mask.all():
            continue  # one kind (or source) only: the row would repeat the endpoint's
        sa, sb = xa[:, mask], xb[:, mask]
        valid = np.isfinite(sa).all(axis=0) & np.isfinite(sb).all(axis=0)
        if not valid.any():
            rows[label] = {"skipped": f"no valid scene of {int(mask.sum())}"}
            continue
        rows[label] = _both(sa, sb, **kw)
    return rows


def paired_comparisons(
    doc: Mapping[str, Any],
    *,
    endpoints: Sequence[Endpoint | Sequence[Any]],
    split_set: str = "test",
    resamples: int = 10000,
    seed: int = 0,
    level: float = 0.95,
    alpha: float = 0.05,
    power: float = 0.8,
    pass_score: float = 0.5,
) -> dict[str, Any]:
    """Every endpoint's paired statistics on ``doc["per_scene"]`` (docs/STATISTICS.md).

    ``endpoints``: :class:`Endpoint` or ``(name, variant_a, variant_b, split[, primary])``.
    Returns ``{"split_set", "resamples", "seed", "level", "alpha", "power", "pass_score",
    "endpoints", "holm", "forgetting", "takeovers"}``:

    - ``endpoints``: one dict per endpoint, in order: ``{"name", "a", "b", "split",
      "primary", "difference", "relative"`` (two :func:`paired_bootstrap` results)``,
      "p_holm"`` (None unless primary)``, "significant"`` (primary: Holm rejects at
      ``alpha``; otherwise the ``level`` interval excludes 0, unadjusted)``,
      "detectable_difference"`` (at ``power``, from the bootstrap se)``, "per_kind",
      "per_source"}`` (kind / source -> ``{"difference", "relative"}`` or ``{"skipped"}``).
    - ``holm``: :func:`holm` over the primary endpoints' p-values.
    - ``forgetting``: per variant other than the pre-trained one, on the nominal split:
      ``{"seeds": {seed: {"mcnemar": mcnemar(...), "pass_to_fail": [scene ids],
      "fail_to_pass": [ids], "new_at_fault": [ids], "n_skipped"}}, "pass_to_fail",
      "fail_to_pass", "new_at_fault"`` (sums over seeds)``, "seeds_with_new_at_fault",
      "seeds_mcnemar_significant"}``. A pass: no at-fault collision and score >= pass_score;
      scenes invalid for either policy are skipped.
    - ``takeovers``: variant -> split -> ``mean_ci`` over seeds of the mean would-be
      takeovers per scene."""
    scenes, runs = check_per_scene(doc, split_set)
    eps = [_as_endpoint(e) for e in endpoints]
    names = [e.name for e in eps]
    if len(set(names)) != len(names):
        raise ValueError(f"endpoint names must be unique, got {names}")
    for e in eps:
        for v in (e.a, e.b):
            if v not in runs:
                raise ValueError(
                    f"endpoint {e.name!r}: unknown variant {v!r} (per_scene.runs has "
                    f"{sorted(runs)})"
                )
        if e.split not in scenes:
            raise ValueError(
                f"endpoint {e.name!r}: split {e.split!r} not in per_scene.scenes.{split_set} "
                f"(has {sorted(scenes)})"
            )
    _check_bootstrap_args(resamples, level, "difference")
    kw: dict[str, Any] = {"resamples": resamples, "seed": seed, "level": level}
    rows = []
    for e in eps:
        _, xa = _matrix(runs, e.a, split_set, e.split, "score")
        _, xb = _matrix(runs, e.b, split_set, e.split, "score")
        row: dict[str, Any] = {"name": e.name, "a": e.a, "b": e.b, "split": e.split}
        row["primary"] = e.primary
        row.update(_both(xa, xb, **kw))
        se = row["difference"]["se"]
        row["detectable_difference"] = _detectable_factor(alpha, power) * se
        row["per_kind"] = _sub_rows(xa, xb, _subsets(scenes[e.split], "kind"), **kw)
        row["per_source"] = _sub_rows(xa, xb, _subsets(scenes[e.split], "source"), **kw)
        rows.append(row)
    adjusted = holm({r["name"]: r["difference"]["p_value"] for r in rows if r["primary"]}, alpha)
    for r in rows:
        lo, hi = r["difference"]["ci"]
        r["p_holm"] = adjusted[r["name"]]["p_holm"] if r["primary"] else None
        r["significant"] = adjusted[r["name"]]["reject"] if r["primary"] else lo > 0 or hi < 0
    return {
        "split_set": split_set,
        "resamples": resamples,
        "seed": seed,
        "level": level,
        "alpha": alpha,
        "power": power,
        "pass_score": pass_score,
        "endpoints": rows,
        "holm": adjusted,
        "forgetting": _forgetting(scenes, runs, split_set, pass_score, alpha),
        "takeovers": {
            v: {s: _takeovers(runs, v, split_set, s) for s in scenes} for v in sorted(runs)
        },
    }


def _takeovers(runs: Mapping[str, Any], variant: str, split_set: str, split: str):
    _, t = _matrix(runs, variant, split_set, split, "takeovers")
    with np.errstate(invalid="ignore"):
        per_seed = [float(np.nanmean(row)) if np.isfinite(row).any() else None for row in t]
    return mean_ci(per_seed)


def _forgetting(
    scenes: Mapping[str, Any],
    runs: Mapping[str, Any],
    split_set: str,
    pass_score: float,
    alpha: float,
) -> dict[str, Any]:
    """Nominal scenes the pre-trained policy passes and each candidate seed fails, and the
    at-fault collisions the candidate adds (empty when there is no nominal split)."""
    split = "nominal"
    if split not in scenes:
        return {}
    if PRETRAINED not in runs:
        raise ValueError(f"forgetting needs the {PRETRAINED!r} run in per_scene.runs")
    ids = np.array([str(s["id"]) for s in scenes[split]])
    _, base_score = _matrix(runs, PRETRAINED, split_set, split, "score")
    _, base_fault = _matrix(runs, PRETRAINED, split_set, split, "at_fault")
    if base_score.shape[0] != 1:
        raise ValueError(f"{PRETRAINED!r} must have one seed, has {base_score.shape[0]}")
    out: dict[str, Any] = {}
    for variant in sorted(v for v in runs if v != PRETRAINED):
        seeds, score = _matrix(runs, variant, split_set, split, "score")
        _, fault = _matrix(runs, variant, split_set, split, "at_fault")
        per_seed: dict[str, Any] = {}
        for s, sc, fa in zip(seeds, score, fault, strict=True):
            valid = np.isfinite(sc) & np.isfinite(base_score[0])
            base_pass = passes(base_score[0], base_fault[0], pass_score)[valid]
            cand_pass = passes(sc, fa, pass_score)[valid]
            kept = ids[valid]
            new_fault = fa & ~base_fault[0] & valid
            per_seed[s] = {
                "mcnemar": mcnemar(base_pass, cand_pass),
                "pass_to_fail": kept[base_pass & ~cand_pass].tolist(),
                "fail_to_pass": kept[~base_pass & cand_pass].tolist(),
                "new_at_fault": ids[new_fault].tolist(),
                "n_skipped": int((~valid).sum()),
            }
        out[variant] = {
            "seeds": per_seed,
            "pass_to_fail": sum(len(r["pass_to_fail"]) for r in per_seed.values()),
            "fail_to_pass": sum(len(r["fail_to_pass"]) for r in per_seed.values()),
            "new_at_fault": sum(len(r["new_at_fault"]) for r in per_seed.values()),
            "seeds_with_new_at_fault": sum(bool(r["new_at_fault"]) for r in per_seed.values()),
            "seeds_mcnemar_significant": sum(
                r["mcnemar"]["p_value"] <= alpha for r in per_seed.values()
            ),
        }
    return out


__all__ = [
    "COLUMNS",
    "PRETRAINED",
    "Endpoint",
    "check_per_scene",
    "detectable_difference",
    "fmt_x100",
    "holm",
    "mcnemar",
    "mean_ci",
    "paired_bootstrap",
    "paired_comparisons",
    "passes",
    "relative_gain",
    "simulated_power",
    "standard_endpoints",
]
