"""The experiment's data: kept clips saved as MCAP and reused when the configuration matches."""

from __future__ import annotations

from experiment_setup import CORRIDOR

from services.trainer.data import DATA_FILE, DataConfig, cached_data, prepare_data


def test_prepare_data_saves_and_reuses_its_clips(tiny_policy, tmp_path):
    config = DataConfig(
        seed=2, train_passes=6, test_passes=6, nominal_scenarios=2, replay_samples=40,
        routes=CORRIDOR,
    )  # fmt: skip
    logs: list[str] = []
    first = prepare_data(tiny_policy, config, tmp_path, log=logs.append)
    assert (tmp_path / DATA_FILE).exists()
    saved = sorted(p.stem for p in (tmp_path / "clips").rglob("*.mcap"))
    ids = sorted(c.metadata.clip_id for c in (*first.train_clips, *first.test_clips))
    assert saved == ids and ids, "the kept clips are on disk"
    assert first.sets.disengagement_ids == tuple(c.metadata.clip_id for c in first.test_clips)
    assert not any("reused" in line for line in logs)

    logs.clear()
    again = prepare_data(tiny_policy, config, tmp_path, log=logs.append)
    assert any("reused" in line for line in logs)
    assert again.sets.disengagement_ids == first.sets.disengagement_ids
    for a, b in zip(again.test_clips, first.test_clips, strict=True):
        assert (a.scenario.ego_log == b.scenario.ego_log).all()
    assert again.summary == first.summary
    other = {"config": {"seed": 3}, "policy_version": "x", "reactive": True}
    assert cached_data(tmp_path, other) is None


def test_a_small_round_trains_on_a_seeded_sample_of_the_train_clips():
    from services.gate.harness import EvalSets
    from services.trainer.data import ExperimentData, with_train_clips

    data = ExperimentData(tuple(range(10)), (), EvalSets((), (), ()), None, {})  # type: ignore[arg-type]
    five = with_train_clips(data, 5, seed=0)
    assert len(five.train_clips) == 5 and set(five.train_clips) <= set(range(10))
    assert five.train_clips == with_train_clips(data, 5, seed=0).train_clips  # seeded
    assert five.train_clips != with_train_clips(data, 5, seed=1).train_clips
    assert with_train_clips(data, None, seed=0) is data
    assert with_train_clips(data, 50, seed=0) is data  # more than there are: all
