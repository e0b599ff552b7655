"""The paired statistics of the paper-table experiment (docs/STATISTICS.md): the two-level
bootstrap, Holm, McNemar, the detectable difference, ``paired_comparisons`` over a synthetic
``doc["per_scene"]``, and their report sections."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from scipy.stats import binomtest

from services.trainer import report
from services.trainer.stats import (
    COLUMNS,
    Endpoint,
    check_per_scene,
    detectable_difference,
    holm,
    mcnemar,
    paired_bootstrap,
    paired_comparisons,
    simulated_power,
    standard_endpoints,
)

# --- paired_bootstrap -----------------------------------------------------------------------


def test_identical_inputs_give_zero_difference_and_a_zero_interval():
    b = np.random.default_rng(1).uniform(0, 1, (1, 40))
    a = np.repeat(b, 3, axis=0)  # three seeds that drive exactly like b
    res = paired_bootstrap(a, b, resamples=2000)
    assert res["estimate"] == pytest.approx(0.0, abs=1e-12)
    assert res["ci"] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert res["p_value"] == 1.0  # no evidence either way
    assert (res["n_scenes"], res["n_skipped"], res["seeds_a"], res["seeds_b"]) == (40, 0, 3, 1)


def test_a_constant_shift_gives_an_interval_of_exactly_that_shift():
    b = np.random.default_rng(2).uniform(0, 0.8, (1, 60))
    res = paired_bootstrap(np.repeat(b + 0.125, 4, axis=0), b, resamples=3000, seed=5)
    assert res["estimate"] == pytest.approx(0.125, abs=1e-12)
    assert res["ci"] == pytest.approx([0.125, 0.125], abs=1e-12)
    assert res["p_value"] == pytest.approx(1 / 3000)  # every resample > 0: the floor
    rel = paired_bootstrap(b + 0.125, b, resamples=3000, seed=5, statistic="relative")
    assert rel["estimate"] == pytest.approx(100 * 0.125 / b.mean(), rel=1e-12)
    assert rel["p_value"] == res["p_value"]


def test_the_seed_level_is_resampled():
    """A's two seeds differ from B by 0 and by 0.2 on every scene: resampling scenes changes
    nothing, resampling A's seeds gives 0, 0.1, 0.2 with probability 1/4, 1/2, 1/4."""
    b = np.random.default_rng(3).uniform(0, 0.7, (1, 30))
    a = np.concatenate([b, b + 0.2])
    res = paired_bootstrap(a, b, resamples=20000, seed=0)
    assert res["estimate"] == pytest.approx(0.1)
    assert res["ci"] == pytest.approx([0.0, 0.2], abs=1e-12)
    assert res["p_value"] == pytest.approx(0.5, abs=0.02)  # 2 · P(d <= 0) = 2 · 1/4
    assert res["se"] == pytest.approx(math.sqrt(0.1**2 / 2), rel=0.03)


def test_the_scene_level_matches_the_standard_error_of_a_paired_mean():
    rng = np.random.default_rng(4)
    b = rng.uniform(0, 1, (1, 200))
    a = np.clip(b + rng.normal(0.05, 0.3, b.shape), 0, 1)
    res = paired_bootstrap(a, b, resamples=20000, seed=1)
    d = (a - b)[0]
    assert res["se"] == pytest.approx(d.std(ddof=0) / math.sqrt(d.size), rel=0.03)
    assert res["estimate"] == pytest.approx(d.mean(), abs=1e-12)


def _reference_bootstrap(a, b, resamples, seed):
    """The two-level bootstrap written as a loop of index draws."""
    rng = np.random.default_rng(seed)
    n, out = a.shape[1], []
    for _ in range(resamples):
        scenes = rng.integers(0, n, n)
        sa = rng.integers(0, a.shape[0], a.shape[0])
        sb = rng.integers(0, b.shape[0], b.shape[0])
        out.append(a[sa][:, scenes].mean() - b[sb][:, scenes].mean())
    return np.percentile(out, [2.5, 97.5])


def test_the_vectorised_bootstrap_agrees_with_a_loop_of_index_draws():
    rng = np.random.default_rng(6)
    base = rng.uniform(0, 1, 80)
    a = np.clip(base + rng.normal(0.05, 0.2, (5, 80)), 0, 1)
    b = np.clip(base + rng.normal(0.0, 0.2, (3, 80)), 0, 1)
    fast = paired_bootstrap(a, b, resamples=20000, seed=0)["ci"]
    slow = _reference_bootstrap(a, b, 20000, seed=99)
    assert fast == pytest.approx(slow, abs=0.004)


def test_invalid_scenes_are_skipped_on_both_sides():
    rng = np.random.default_rng(7)
    a, b = rng.uniform(0, 1, (3, 25)), rng.uniform(0, 1, (1, 25))
    a_null = a.tolist()
    a_null[1][4] = None  # one seed's run was invalid on scene 4
    b_nan = b.copy()
    b_nan[0, 9] = np.nan
    res = paired_bootstrap(a_null, b_nan, resamples=1000, seed=3)
    keep = [j for j in range(25) if j not in (4, 9)]
    ref = paired_bootstrap(a[:, keep], b[:, keep], resamples=1000, seed=3)
    assert res["n_skipped"] == 2 and ref["n_skipped"] == 0
    assert {k: v for k, v in res.items() if k != "n_skipped"} == {
        k: v for k, v in ref.items() if k != "n_skipped"
    }


def test_the_bootstrap_is_deterministic_with_its_seed():
    rng = np.random.default_rng(8)
    a, b = rng.uniform(0, 1, (5, 50)), rng.uniform(0, 1, (5, 50))
    assert paired_bootstrap(a, b, resamples=500, seed=11) == paired_bootstrap(
        a, b, resamples=500, seed=11
    )
    assert (
        paired_bootstrap(a, b, resamples=500, seed=11)["ci"]
        != (paired_bootstrap(a, b, resamples=500, seed=12)["ci"])
    )


def test_a_relative_gain_over_a_zero_base_is_undefined():
    res = paired_bootstrap([[0.5, 0.2]], [[0.0, 0.0]], resamples=100, statistic="relative")
    assert res["estimate"] is None and res["ci"] is None
    assert res["p_value"] == pytest.approx(1 / 100)


@pytest.mark.parametrize(
    ("a", "b", "kw", "match"),
    [
        ([[0.1, 0.2]], [[0.1, 0.2, 0.3]], {}, "same scenes: a has 2, b has 3"),
        ([[None, 0.2]], [[0.1, None]], {}, "no scene is valid"),
        ([[0.1]], [[0.1]], {"statistic": "ratio"}, "statistic must be one of"),
        ([[0.1]], [[0.1]], {"resamples": 0}, "resamples must be a positive integer"),
        ([[0.1]], [[0.1]], {"level": 1.5}, "level must lie in"),
        ([[[0.1]]], [[0.1]], {}, r"a: expected scores of shape \(seeds, scenes\)"),
    ],
)
def test_bootstrap_bad_input_is_refused(a, b, kw, match):
    with pytest.raises(ValueError, match=match):
        paired_bootstrap(a, b, **kw)


# --- Holm, McNemar ---------------------------------------------------------------------------


def test_holm_on_known_pvalues():
    out = holm({"a": 0.01, "b": 0.04, "c": 0.03, "d": 0.005}, alpha=0.05)
    assert list(out) == ["a", "b", "c", "d"]  # the caller's order
    assert {k: v["rank"] for k, v in out.items()} == {"d": 1, "a": 2, "c": 3, "b": 4}
    # d: 4·0.005; a: 3·0.01; c: 2·0.03; b: max(0.06, 1·0.04) — monotone
    adjusted = {k: v["p_holm"] for k, v in out.items()}
    assert adjusted == pytest.approx({"d": 0.02, "a": 0.03, "c": 0.06, "b": 0.06})
    assert {k: v["reject"] for k, v in out.items()} == {
        "a": True,
        "b": False,
        "c": False,
        "d": True,
    }


def test_holm_caps_at_one_and_handles_one_and_no_endpoint():
    out = holm({"x": 0.6, "y": 0.7})
    assert [out["x"]["p_holm"], out["y"]["p_holm"]] == [1.0, 1.0]
    assert holm({"only": 0.03}) == {"only": {"p": 0.03, "p_holm": 0.03, "reject": True, "rank": 1}}
    assert holm({}) == {}
    with pytest.raises(ValueError, match="p-value of 'bad'"):
        holm({"bad": 1.5})


def test_mcnemar_on_hand_counts():
    # 7 scenes pass -> fail, 1 fail -> pass, 10 both pass, 2 both fail
    base = np.array([True] * 7 + [False] + [True] * 10 + [False] * 2)
    cand = np.array([False] * 7 + [True] + [True] * 10 + [False] * 2)
    out = mcnemar(base, cand)
    assert {k: out[k] for k in ("n", "both_pass", "both_fail", "pass_to_fail", "fail_to_pass")} == {
        "n": 20,
        "both_pass": 10,
        "both_fail": 2,
        "pass_to_fail": 7,
        "fail_to_pass": 1,
    }
    assert out["p_value"] == pytest.approx(18 / 256, abs=1e-12)  # 2 · P(X >= 7 | 8, 1/2)
    assert out["p_value"] == pytest.approx(binomtest(7, 8, 0.5).pvalue, abs=1e-15)
    assert mcnemar(base, base)["p_value"] == 1.0  # no discordant scene
    with pytest.raises(ValueError, match="same scenes"):
        mcnemar(base, cand[:-1])
    with pytest.raises(ValueError, match="booleans"):
        mcnemar(base.astype(int), cand)


# --- power -----------------------------------------------------------------------------------


def _spread(scenes=120, seeds=5, seed=0):
    """Scores with a per-scene difficulty, per-seed noise and a few zero (collision) scenes."""
    rng = np.random.default_rng(seed)
    hard = rng.uniform(0.2, 1.0, scenes)
    a = np.clip(hard + rng.normal(0, 0.15, (seeds, scenes)), 0, 1)
    b = np.clip(hard + rng.normal(0, 0.15, (seeds, scenes)), 0, 1)
    a[rng.uniform(size=a.shape) < 0.1] = 0.0
    return a, b


def test_the_detectable_difference_has_about_its_power_when_simulated():
    a, b = _spread()
    mde = detectable_difference(a, b, resamples=2000)
    assert mde["difference"] == pytest.approx((1.959964 + 0.841621) * mde["se"], rel=1e-5)
    at_mde = simulated_power(a, b, mde["difference"], simulations=150, resamples=400)
    assert 0.65 <= at_mde["power"] <= 0.95
    none = simulated_power(a, b, 0.0, simulations=150, resamples=400)
    assert none["power"] <= 0.12  # about alpha: a null effect is rarely "found"
    big = simulated_power(a, b, 4 * mde["difference"], simulations=50, resamples=400)
    assert big["power"] == 1.0


def test_more_scenes_detect_a_smaller_difference():
    small = detectable_difference(*_spread(scenes=40), resamples=2000)["difference"]
    large = detectable_difference(*_spread(scenes=200), resamples=2000)["difference"]
    assert large < small
    assert large == pytest.approx(small * math.sqrt(40 / 200), rel=0.3)


# --- paired_comparisons on a synthetic per_scene doc -----------------------------------------

KINDS = ("red_light", "cut_in")


def _scenes(n, prefix, kinds):
    return [
        {
            "id": f"{prefix}-{j}",
            "kind": kinds[j % len(kinds)],
            "source": "clip" if j < 4 else "generated",
        }
        for j in range(n)
    ]


def _run(score_d, score_n, fault_n=None, takeovers=1):
    def split(score, fault):
        return {
            "score": list(score),
            "at_fault": list(fault if fault is not None else [False] * len(score)),
            "takeovers": [takeovers] * len(score),
        }

    return {
        "test": {
            "disengagement": split(score_d, None),
            "nominal": split(score_n, fault_n),
        },
        "validation": {
            "disengagement": split(score_d[:3], None),
            "nominal": split(score_n[:3], None),
        },
    }


def _doc(seeds=3, n_dis=12, n_nom=10):
    """pretrained-il (one seed), direct-il, dtccl, dtccl w2=0 (``seeds`` seeds)."""
    rng = np.random.default_rng(0)
    base_d = rng.uniform(0.1, 0.5, n_dis)
    base_n = np.full(n_nom, 0.9)
    runs = {"pretrained-il": {"0": _run(base_d, base_n, takeovers=2)}}
    for name, gain in (("direct-il", 0.1), ("dtccl", 0.3), ("dtccl w2=0", 0.25)):
        runs[name] = {}
        for s in range(seeds):
            nom = base_n.copy()
            fault = [False] * n_nom
            if name == "dtccl" and s == 1:
                nom[2] = 0.0  # a new at-fault collision on nominal scene 2
                fault[2] = True
                nom[5] = 0.3  # and a low score (fail) without a collision
            runs[name][str(s)] = _run(base_d + gain + 0.01 * s, nom, fault, takeovers=s)
    return {
        "per_scene": {
            "scenes": {
                st: {
                    "disengagement": _scenes(n, "d", KINDS),
                    "nominal": _scenes(m, "n", ("nominal",)),
                }
                for st, n, m in (("test", n_dis, n_nom), ("validation", 3, 3))
            },
            "runs": runs,
        }
    }


ENDPOINTS = [
    ("dtccl vs direct-il", "dtccl", "direct-il", "disengagement", True),
    Endpoint("dtccl: L_CL (w2 = 0)", "dtccl", "dtccl w2=0", "disengagement", primary=True),
    ("dtccl vs pretrained-il", "dtccl", "pretrained-il", "disengagement"),
    ("dtccl nominal", "dtccl", "pretrained-il", "nominal"),
]


def test_paired_comparisons_endpoints_holm_and_kinds():
    doc = _doc()
    out = paired_comparisons(doc, endpoints=ENDPOINTS, resamples=2000, seed=0)
    rows = {r["name"]: r for r in out["endpoints"]}
    assert list(rows) == [e[0] if isinstance(e, tuple) else e.name for e in ENDPOINTS]
    # dtccl's seeds are direct-il's + 0.2 seed by seed: the estimate is that shift
    top = rows["dtccl vs direct-il"]
    assert top["difference"]["estimate"] == pytest.approx(0.2, abs=1e-12)
    # (their seeds differ by 0.01 each, resampled on each side: within 0.2 ± 0.02)
    assert 0.18 <= top["difference"]["ci"][0] < 0.2 < top["difference"]["ci"][1] <= 0.22
    assert top["difference"]["n_scenes"] == 12 and top["difference"]["seeds_a"] == 3
    # Holm over the two primary endpoints only
    assert set(out["holm"]) == {"dtccl vs direct-il", "dtccl: L_CL (w2 = 0)"}
    assert top["p_holm"] == pytest.approx(min(1.0, 2 * top["difference"]["p_value"]))
    assert top["significant"] is True
    assert rows["dtccl vs pretrained-il"]["p_holm"] is None
    assert rows["dtccl vs pretrained-il"]["difference"]["seeds_b"] == 1
    # per-kind rows: the bootstrap on the subset
    kinds = top["per_kind"]
    assert set(kinds) == set(KINDS)
    runs = doc["per_scene"]["runs"]
    idx = [j for j in range(12) if KINDS[j % 2] == "red_light"]
    a = np.array([runs["dtccl"][s]["test"]["disengagement"]["score"] for s in "012"])[:, idx]
    b = np.array([runs["direct-il"][s]["test"]["disengagement"]["score"] for s in "012"])[:, idx]
    assert kinds["red_light"]["difference"] == paired_bootstrap(a, b, resamples=2000, seed=0)
    assert kinds["red_light"]["relative"] == paired_bootstrap(
        a, b, resamples=2000, seed=0, statistic="relative"
    )
    assert top["per_source"]["clip"]["difference"]["n_scenes"] == 4
    assert top["detectable_difference"] == pytest.approx(2.8016 * top["difference"]["se"], rel=1e-4)


def test_forgetting_counts_per_seed():
    out = paired_comparisons(_doc(), endpoints=ENDPOINTS[:1], resamples=200, pass_score=0.5)
    f = out["forgetting"]
    assert set(f) == {"direct-il", "dtccl", "dtccl w2=0"}  # every candidate, not pretrained-il
    seeds = f["dtccl"]["seeds"]
    assert seeds["1"]["pass_to_fail"] == ["n-2", "n-5"]
    assert seeds["1"]["new_at_fault"] == ["n-2"]
    assert seeds["1"]["mcnemar"]["pass_to_fail"] == 2
    assert seeds["1"]["mcnemar"]["p_value"] == pytest.approx(binomtest(2, 2, 0.5).pvalue)
    assert seeds["0"]["pass_to_fail"] == [] and seeds["0"]["mcnemar"]["p_value"] == 1.0
    assert (f["dtccl"]["pass_to_fail"], f["dtccl"]["new_at_fault"]) == (2, 1)
    assert f["dtccl"]["seeds_with_new_at_fault"] == 1
    assert f["direct-il"]["new_at_fault"] == 0


def test_forgetting_skips_invalid_scenes():
    doc = _doc()
    doc["per_scene"]["runs"]["dtccl"]["1"]["test"]["nominal"]["score"][2] = None
    row = paired_comparisons(doc, endpoints=[], resamples=100)["forgetting"]["dtccl"]["seeds"]["1"]
    assert row["n_skipped"] == 1
    assert row["pass_to_fail"] == ["n-5"] and row["new_at_fault"] == []
    assert row["mcnemar"]["n"] == 9


def test_takeovers_per_scene_per_variant_and_split():
    out = paired_comparisons(_doc(), endpoints=[], resamples=100)
    t = out["takeovers"]
    assert t["pretrained-il"]["nominal"]["mean"] == 2.0
    assert t["pretrained-il"]["nominal"]["ci95"] is None  # one seed
    assert t["dtccl"]["disengagement"]["values"] == [0.0, 1.0, 2.0]  # seed s: s per scene
    assert t["dtccl"]["disengagement"]["mean"] == pytest.approx(1.0)


def test_validation_split_set_is_separate():
    out = paired_comparisons(_doc(), endpoints=ENDPOINTS[:1], split_set="validation", resamples=100)
    assert out["endpoints"][0]["difference"]["n_scenes"] == 3


def test_paired_comparisons_is_deterministic():
    doc = _doc()
    one = paired_comparisons(doc, endpoints=ENDPOINTS, resamples=300, seed=4)
    assert one == paired_comparisons(copy.deepcopy(doc), endpoints=ENDPOINTS, resamples=300, seed=4)


def _broken(edit):
    doc = _doc()
    edit(doc["per_scene"])
    return doc


@pytest.mark.parametrize(
    ("doc", "endpoints", "match"),
    [
        (
            _doc(),
            [("x", "dtccl-plus", "direct-il", "disengagement")],
            "unknown variant 'dtccl-plus'",
        ),
        (_doc(), [("x", "dtccl", "direct-il", "hotspot")], "split 'hotspot' not in"),
        (
            _broken(lambda p: p["runs"]["dtccl"]["2"]["test"]["disengagement"]["score"].pop()),
            [],
            r"runs\['dtccl'\]\['2'\].test.disengagement.score has 11 values for 12 scenes",
        ),
        (
            _broken(lambda p: p["runs"]["direct-il"]["0"]["test"].pop("nominal")),
            [],
            r"runs\['direct-il'\]\['0'\].test has no split 'nominal'",
        ),
        (
            _broken(lambda p: p["runs"]["dtccl"]["0"]["test"]["nominal"].pop("at_fault")),
            [],
            "has no 'at_fault'",
        ),
        (
            _broken(lambda p: p["runs"].pop("pretrained-il")),
            [],
            "forgetting needs the 'pretrained-il'",
        ),
        (
            {"per_scene": {"disengagement_ids": [], "pretrained-il": {}}},
            [],
            "older layout",
        ),
        (_doc(), [ENDPOINTS[0], ENDPOINTS[0]], "endpoint names must be unique"),
        (
            _broken(
                lambda p: p["runs"]["dtccl"]["0"]["test"]["nominal"]["at_fault"].__setitem__(0, 1)
            ),
            [],
            "at_fault must be booleans",
        ),
        (
            _broken(lambda p: p["scenes"]["test"]["nominal"][1].__setitem__("id", "n-0")),
            [],
            "test.nominal repeats a scene id",
        ),
        (
            _broken(lambda p: p["scenes"]["test"]["disengagement"][0].pop("source")),
            [],
            "scene 'd-0' needs a 'kind' and a 'source'",
        ),
        (_doc(), [], "no split set 'val'"),
        (_doc(), [("too", "short")], "an endpoint is"),
    ],
)
def test_paired_comparisons_bad_input_is_refused(doc, endpoints, match):
    split_set = "val" if "'val'" in match else "test"
    with pytest.raises(ValueError, match=match):
        paired_comparisons(doc, endpoints=endpoints, split_set=split_set, resamples=100)


def test_check_per_scene_returns_the_checked_scenes_and_runs():
    scenes, runs = check_per_scene(_doc(), "validation")
    assert [len(scenes[s]) for s in ("disengagement", "nominal")] == [3, 3]
    assert set(runs) == {"pretrained-il", "direct-il", "dtccl", "dtccl w2=0"}


def test_the_result_is_plain_json():
    paired = paired_comparisons(_doc(), endpoints=ENDPOINTS, resamples=200)
    back = json.loads(json.dumps(paired, allow_nan=False))
    assert back == paired
    assert report.paired_markdown(back) == report.paired_markdown(paired)
    nominal = next(r for r in paired["endpoints"] if r["split"] == "nominal")
    assert nominal["per_kind"] == {}  # one kind only: no row repeating the endpoint
    assert set(nominal["per_source"]) == {"clip", "generated"}


def test_standard_endpoints_keep_the_present_variants():
    eps = standard_endpoints({"pretrained-il", "direct-il", "dtccl", "dtccl w2=0"})
    primary = [e.name for e in eps if e.primary]
    assert primary == ["dtccl vs direct-il", "dtccl: L_CL (w2 = 0)"]
    assert all(e.a in {"direct-il", "dtccl"} for e in eps)
    assert any(e.split == "nominal" for e in eps)


# --- report ----------------------------------------------------------------------------------


def _table_doc():
    cell = {"mean": 0.5, "ci95": [0.4, 0.6], "n": 3, "values": [0.4, 0.5, 0.6]}
    row = {
        "ablation": False,
        "failed": [],
        "disengagement": {m: cell for m in (m for _, m in COLUMNS)},
        "nominal": {"score": cell},
    }
    return {
        "table": {"pretrained-il": row, "dtccl": row},
        "headline": {
            "dtccl_vs_pretrained_pct": 10.0,
            "dtccl_vs_direct_il_pct": None,
            "dtccl_nominal_drop_points": 0.5,
        },
        "config": {"seeds": 3},
    }


def test_report_renders_the_paired_sections_and_keeps_the_old_table(tmp_path):
    doc = _table_doc()
    old = report.markdown(doc)
    cells = " | ".join(["50.0 ± 10.0"] * 9)
    assert old == "\n".join(  # a doc without "paired": the table as before, nothing added
        [
            "| Method | Score | Collisions | Drivable | Direction | TTC | Comfort | Speed | "
            "Progress | Nominal score | Seeds | Anchors |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
            f"| pretrained-il | {cells} | - | - |",
            f"| dtccl | {cells} | - | - |",
            "",
            "Anchors: triplets per augmentation draw (mean over seeds). "
            "DTCCL vs pre-trained: +10.0 % disengagement score (paper: +56 %); vs Direct IL: - "
            "(paper: +35 %); nominal score drop: 0.50 points (goal <= 1).",
        ]
    )
    paired = paired_comparisons(_doc(), endpoints=ENDPOINTS, resamples=500)
    md = report.markdown({**doc, "paired": paired})
    old_lines, md_lines = old.split("\n"), md.split("\n")
    for o, m in zip(old_lines[:4], md_lines[:4], strict=True):  # the same table, more columns
        assert m.startswith(o[:-1])
    assert "| Takeovers/scene (disengagement) | Takeovers/scene (nominal) |" in md
    top = paired["endpoints"][0]["difference"]
    lo, hi = (100 * v for v in top["ci"])
    assert (
        f"| **dtccl vs direct-il** (primary) | disengagement | +20.0 [{lo:+.1f}, {hi:+.1f}] |" in md
    )
    assert "| dtccl vs direct-il | kind red_light |" in md
    assert f"- **dtccl vs direct-il**: +20.0 points [{lo:+.1f}, {hi:+.1f}], Holm p " in md
    assert "a difference (the 95 % interval excludes 0 after Holm)." in md
    assert "| dtccl | 1 | 2 | 0 | 0.5 | 1 (n-2) | 0 |" in md  # forgetting: seed 1
    assert "| dtccl | all | 2 | 0 | 0 seed(s) p ≤ 0.05 | 1 in 1 seed(s) | |" in md
    assert "| pretrained-il | 2.00 | 2.00 |" in md  # takeovers per scene


def test_report_says_what_a_null_primary_endpoint_rules_out():
    doc = _doc()
    runs = doc["per_scene"]["runs"]
    runs["dtccl w2=0"] = copy.deepcopy(runs["dtccl"])  # the contrastive term changes nothing
    paired = paired_comparisons(doc, endpoints=ENDPOINTS[:2], resamples=500)
    row = paired["endpoints"][1]
    assert row["significant"] is False and row["p_holm"] == 1.0
    lo, hi = (100 * v for v in row["difference"]["ci"])
    mde = 100 * row["detectable_difference"]
    assert (
        f"- **dtccl: L_CL (w2 = 0)**: +0.0 points [{lo:+.1f}, {hi:+.1f}], Holm p 1: no "
        f"difference shown; the 95 % interval rules out effects outside [{lo:+.1f}, {hi:+.1f}] "
        f"points, and this design detects {mde:.1f} points with 80 % power."
    ) in report.paired_markdown(paired)


def test_write_paired_writes_the_forest_plot(tmp_path):
    paired = paired_comparisons(_doc(), endpoints=ENDPOINTS, resamples=200)
    assert report.write_paired({"table": {}}, tmp_path) == []
    (png,) = report.write_paired({"paired": paired}, tmp_path)
    assert png == tmp_path / "paper-table-paired.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["paper-table-paired.png"]  # no temp left


def test_write_all_adds_the_forest_plot_when_the_doc_has_paired(tmp_path):
    from types import SimpleNamespace

    config = SimpleNamespace(case_studies=False)
    doc = _table_doc()
    plain = report.write_all(doc, [], {}, None, tmp_path / "a", config, None)
    assert set(plain) == {"scores"}
    doc["paired"] = paired_comparisons(_doc(), endpoints=ENDPOINTS, resamples=200)
    figures = report.write_all(doc, [], {}, None, tmp_path / "b", config, None)
    assert figures["paired"] == [str(tmp_path / "b" / "paper-table-paired.png")]
