"""The experiment's data: disjoint, labelled splits, saved in the work dir and reused; a work
dir of an older layout is refused."""

from __future__ import annotations

import json

import pytest
from experiment_setup import CORRIDOR

from services.trainer.data import (
    CLIP,
    DATA_FILE,
    DATA_LAYOUT,
    GENERATED,
    TEST,
    TRAIN,
    VALIDATION,
    DataConfig,
    DataLayoutError,
    ExperimentData,
    load_cached_data,
    prepare_experiment_data,
    with_train_clips,
)

KINDS = ("slow_lead_guardrail", "cut_in")


def tiny_config(seed: int = 2) -> DataConfig:
    return DataConfig(
        seed=seed, routes=CORRIDOR, kinds=KINDS, replay_samples=40, round_passes=2,
        min_train_clips_per_kind=1, max_passes_per_kind=4,
        min_validation_clips_per_kind=1, max_validation_passes_per_kind=2,
        validation_generated_per_kind=1, validation_nominal=1,
        min_test_clips_per_kind=1, max_test_passes_per_kind=2,
        test_generated_per_kind=2, test_nominal=2,
    )  # fmt: skip


def _sources(data: ExperimentData) -> dict[str, set[str]]:
    """Per split, the ids of the scenes its scenes come from (a clip: its pass's scene)."""
    out = {TRAIN: {c.metadata.scenario_id for c in data.train_clips}}
    for name, kept in ((VALIDATION, data.validation_clips), (TEST, data.test_clips)):
        sets = data.split(name)
        n = len(kept)
        out[name] = {c.metadata.scenario_id for c in kept}
        out[name] |= {s.id for s in sets.disengagement[n:]} | {s.id for s in sets.nominal}
    return out


def _digests(data: ExperimentData) -> dict[str, set[str]]:
    from dtccl.world.digest import content_digest

    out = {TRAIN: {content_digest(c.scenario) for c in data.train_clips}}
    for name in (VALIDATION, TEST):
        sets = data.split(name)
        out[name] = {content_digest(s) for s in (*sets.disengagement, *sets.nominal)}
    return out


@pytest.fixture(scope="module")
def built(tiny_policy, tmp_path_factory):
    work = tmp_path_factory.mktemp("data")
    logs: list[str] = []
    data = prepare_experiment_data(tiny_policy, tiny_config(), work, log=logs.append)
    return work, data, logs


def test_the_splits_are_disjoint_labelled_and_counted(built):
    _, data, _ = built
    sources, digests = _sources(data), _digests(data)
    for a, b in ((TRAIN, VALIDATION), (TRAIN, TEST), (VALIDATION, TEST)):
        assert not sources[a] & sources[b], f"{a} and {b} share a scene"
        assert not digests[a] & digests[b], f"{a} and {b} share a scene's content"
    summary = data.summary
    assert summary["layout"] == DATA_LAYOUT and summary["kinds"] == list(KINDS)
    for split, cap in ((TRAIN, 4), (VALIDATION, 2), (TEST, 2)):
        for kind in KINDS:
            row = summary["passes"][split][kind]
            assert 1 <= row["passes"] <= cap and row["kept"] <= row["events"]
            assert row["capped"] == (row["kept"] < 1)
            assert row["capped"] == (kind in summary["capped"][split])
    assert summary["splits"][TRAIN] == {k: summary["passes"][TRAIN][k]["kept"] for k in KINDS}
    assert len(data.train_clips) == sum(summary["splits"][TRAIN].values())
    for name, per_kind, nominal in ((VALIDATION, 1, 1), (TEST, 2, 2)):
        sets, info = data.split(name), data.scenes(name)
        n_clips = len(data.validation_clips if name == VALIDATION else data.test_clips)
        assert summary["splits"][name]["generated"] == dict.fromkeys(KINDS, per_kind)
        assert len(sets.disengagement) == n_clips + per_kind * len(KINDS)
        assert len(sets.nominal) == nominal
        assert sets.sources["disengagement"] == (CLIP,) * n_clips + (GENERATED,) * (
            per_kind * len(KINDS)
        )
        assert [i.kind for i in info] == [s.kind for s in (*sets.disengagement, *sets.nominal)]
        assert {i.kind for i in info if i.part == "disengagement"} <= set(KINDS)
        assert list(sets.disengagement_ids) == [i.id for i in info if i.part == "disengagement"]
    assert data.sets is data.test  # the table's name for the reported split


def test_the_data_is_saved_and_reused(built, tiny_policy):
    from dtccl.world.digest import set_digest

    work, data, logs = built
    doc = json.loads((work / DATA_FILE).read_text())
    assert doc["layout"] == DATA_LAYOUT
    saved = sorted(p.stem for p in (work / "clips").rglob("*.mcap"))
    kept = (*data.train_clips, *data.validation_clips, *data.test_clips)
    assert saved == sorted(c.metadata.clip_id for c in kept)
    assert len(list((work / "scenes").rglob("*.json"))) == sum(
        len(data.split(s).nominal) + len(data.split(s).disengagement) for s in (VALIDATION, TEST)
    ) - len(data.validation_clips) - len(data.test_clips)
    assert not any("reused" in line for line in logs)

    logs2: list[str] = []
    again = prepare_experiment_data(tiny_policy, tiny_config(), work, log=logs2.append)
    assert any("reused" in line for line in logs2)
    for name in (VALIDATION, TEST):
        for part in ("disengagement", "nominal"):
            a, b = again.split(name).split(part), data.split(name).split(part)
            assert set_digest(a) == set_digest(b)
        assert again.split(name).sources == data.split(name).sources
        assert again.split(name).ids == data.split(name).ids
    assert [c.metadata.clip_id for c in again.train_clips] == [
        c.metadata.clip_id for c in data.train_clips
    ]
    assert again.summary == data.summary
    key = {"config": tiny_config(seed=3).to_dict(), "policy_version": doc["policy_version"]}
    assert load_cached_data(work, key) is None  # another configuration: built again


def test_a_work_dir_of_the_old_layout_is_refused(tiny_policy, tmp_path):
    old = {"config": {"seed": 0, "train_passes": 320}, "clip_ids": {"train": [], "test": []}}
    (tmp_path / DATA_FILE).write_text(json.dumps(old))
    with pytest.raises(DataLayoutError, match="has no 'layout' field") as err:
        prepare_experiment_data(tiny_policy, tiny_config(), tmp_path)
    assert DATA_LAYOUT in str(err.value) and str(tmp_path) in str(err.value)
    (tmp_path / DATA_FILE).write_text(json.dumps({**old, "layout": "experiment-data/1"}))
    with pytest.raises(DataLayoutError, match="has layout 'experiment-data/1'"):
        prepare_experiment_data(tiny_policy, tiny_config(), tmp_path)
    assert json.loads((tmp_path / DATA_FILE).read_text())["layout"] == "experiment-data/1"


def test_bad_data_configs_are_refused():
    with pytest.raises(ValueError, match="max_passes_per_kind must be >= 0"):
        DataConfig(max_passes_per_kind=-1)
    with pytest.raises(ValueError, match="round_passes must be >= 1"):
        DataConfig(round_passes=0)
    with pytest.raises(ValueError, match="unknown"):
        DataConfig(kinds=("left_turn_typo",))
    with pytest.raises(ValueError, match="test split needs"):
        DataConfig(test_generated_per_kind=0, max_test_passes_per_kind=0)


def test_a_duplicate_scene_is_dropped_from_the_later_split(held_out):
    from services.trainer.data import make_disjoint

    scenes = list(held_out.nominal)
    generated = {VALIDATION: [scenes[0]], TEST: [scenes[0], scenes[1]]}
    nominal = {VALIDATION: [scenes[1]], TEST: []}
    dropped = make_disjoint({TRAIN: [], VALIDATION: [], TEST: []}, generated, nominal)
    assert generated[TEST] == [] and generated[VALIDATION] == [scenes[0]]
    assert nominal[VALIDATION] == [scenes[1]] and dropped == {TEST: 2}


def test_a_small_round_trains_on_a_seeded_sample_of_the_train_clips():
    from services.gate.harness import EvalSets

    sets = EvalSets((), (), ())
    data = ExperimentData(tuple(range(10)), sets, sets, None, {})  # type: ignore[arg-type]
    five = with_train_clips(data, 5, seed=0)
    assert len(five.train_clips) == 5 and set(five.train_clips) <= set(range(10))
    assert five.train_clips == with_train_clips(data, 5, seed=0).train_clips  # seeded
    assert five.train_clips != with_train_clips(data, 5, seed=1).train_clips
    assert with_train_clips(data, None, seed=0) is data
    assert with_train_clips(data, 50, seed=0) is data  # more than there are: all


def test_the_cli_refuses_a_work_dir_of_the_old_layout(tmp_path, capsys):
    from dtccl_cli import main

    work = tmp_path / "work"
    work.mkdir()
    (work / DATA_FILE).write_text(json.dumps({"config": {"seed": 0}, "clip_ids": {}}))
    rc = main(["experiment", "paper-table", "--quick", "--work", str(work),
               "--out", str(tmp_path / "out")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("error: work dir") and "'layout'" in err[-1]
