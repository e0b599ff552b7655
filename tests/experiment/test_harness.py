"""The gate's harness: held-out sets of mixed lengths, and candidates that cannot be judged."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dtccl.evaluation import evaluate_planner
from dtccl.planners.expert import ExpertPlanner
from dtccl.planners.learned.checkpoint import WEIGHTS_FILE
from services.gate.harness import (
    DISENGAGEMENT,
    NOMINAL,
    EvalSets,
    evaluate_policy,
    gate,
    nonfinite_weights,
    run_split,
)


def test_run_split_keeps_order_across_lengths(held_out):
    scenes = [*held_out.disengagement, *held_out.nominal]
    assert len({(s.num_frames, s.history_steps) for s in scenes}) >= 2  # mixed batches
    mixed = run_split(ExpertPlanner(), scenes)
    one_by_one = [evaluate_planner(ExpertPlanner(), [s], reactive=True).scores[0] for s in scenes]
    assert [m.score for m in mixed] == pytest.approx([s.score for s in one_by_one], abs=1e-9)


def test_evaluate_policy_tables(held_out):
    ev = evaluate_policy(ExpertPlanner(), held_out)
    for split in (DISENGAGEMENT, NOMINAL):
        assert ev.tables[split]["num_scenarios"] == len(held_out.split(split))
        assert len(ev.scores[split]) == len(held_out.split(split))
        assert 0.0 <= ev.means()[split]["score"] <= 1.0
    assert set(ev.as_dict()) == {DISENGAGEMENT, NOMINAL}
    with pytest.raises(ValueError, match="nominal set is empty"):
        evaluate_policy(ExpertPlanner(), EvalSets(held_out.disengagement, ()))


def _copy_policy(src, dst, poison=False):
    import shutil

    from safetensors.numpy import load_file, save_file

    shutil.copytree(src, dst)
    if poison:
        tensors = load_file(str(dst / WEIGHTS_FILE))
        name = sorted(tensors)[0]
        tensors[name] = np.full_like(tensors[name], np.nan)
        save_file(tensors, str(dst / WEIGHTS_FILE))
    return dst


def test_nan_weight_candidate_is_rejected_before_it_drives(tiny_policy, held_out, tmp_path):
    from dtccl.planners.learned.planner import LearnedPlanner

    incumbent = evaluate_policy(LearnedPlanner.from_checkpoint(tiny_policy), held_out)
    bad = _copy_policy(tiny_policy, tmp_path / "nan", poison=True)
    assert len(nonfinite_weights(bad)) == 1
    out = gate(bad, incumbent, held_out)
    assert not out.decision.promote and out.candidate is None
    assert "non-finite weights in 1 tensor" in out.decision.reason
    missing = gate(tmp_path / "absent", incumbent, held_out)
    assert not missing.decision.promote and "unreadable" in missing.decision.reason


def test_identical_candidate_gains_nothing(tiny_policy, held_out, tmp_path):
    from dtccl.planners.learned.planner import LearnedPlanner

    incumbent = evaluate_policy(LearnedPlanner.from_checkpoint(tiny_policy), held_out)
    same = _copy_policy(tiny_policy, tmp_path / "same")
    out = gate(same, incumbent, held_out)
    assert out.candidate is not None
    assert out.candidate.scores == incumbent.scores  # deterministic closed loop
    checks = {c.name: c for c in out.decision.checks}
    assert not out.decision.promote and not checks["disengagement_gain"].passed
    assert checks["nominal_drop"].passed and checks["valid"].passed
    assert all(math.isfinite(v) for v in out.candidate.scores[NOMINAL])


def test_a_cached_split_gives_the_figures_of_a_fresh_run(held_out):
    from services.gate.eval_cache import EvaluationCache

    cache = EvaluationCache(4)
    fresh = evaluate_policy(ExpertPlanner(), held_out)
    first = evaluate_policy(ExpertPlanner(), held_out, cache=cache, policy_key="expert")
    again = evaluate_policy(ExpertPlanner(), held_out, cache=cache, policy_key="expert")
    assert first.cached == () and again.cached == (DISENGAGEMENT, NOMINAL)
    assert again.as_dict() == first.as_dict() == fresh.as_dict()
    assert again.scores == fresh.scores and again.tables == fresh.tables

    # One scene fewer: the disengagement split is driven again, the nominal one is not.
    fewer = EvalSets(held_out.disengagement[:1], held_out.nominal, held_out.disengagement_ids[:1])
    part = evaluate_policy(ExpertPlanner(), fewer, cache=cache, policy_key="expert")
    assert part.cached == (NOMINAL,) and len(part.scores[DISENGAGEMENT]) == 1
    assert part.scores[DISENGAGEMENT][0] == fresh.scores[DISENGAGEMENT][0]
    # Another policy never reads this one's figures.
    other = evaluate_policy(ExpertPlanner(), held_out, cache=cache, policy_key="other")
    assert other.cached == ()
    assert len(cache) == 4 and cache.hits == 3

    with pytest.raises(ValueError, match="needs the policy's key"):
        evaluate_policy(ExpertPlanner(), held_out, cache=cache)


def test_the_cache_forgets_the_least_recently_used():
    from services.gate.eval_cache import EvaluationCache, SplitKey

    cache = EvaluationCache(2)
    keys = [SplitKey(f"p{i}", "scenes", True, 64, 1) for i in range(3)]
    cache.put(keys[0], "a")
    cache.put(keys[1], "b")
    assert cache.get(keys[0]) == "a"  # now the most recent
    cache.put(keys[2], "c")
    assert cache.get(keys[1]) is None and cache.get(keys[0]) == "a" and cache.get(keys[2]) == "c"
    with pytest.raises(ValueError, match="max_entries"):
        EvaluationCache(0)
