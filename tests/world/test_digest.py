"""Content digests: equal content, equal digest; any changed value, another digest."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dtccl.world.digest import content_digest, set_digest


@pytest.fixture(scope="module")
def scenes():
    from dtccl.generation.generator import generate_scenarios, split_specs

    specs = split_specs("nominal", 2, 3, ["corridor-main"])
    return generate_scenarios(specs), generate_scenarios(specs)


def test_the_same_build_has_the_same_digest(scenes):
    a, b = scenes
    assert a[0] is not b[0]
    assert [content_digest(s) for s in a] == [content_digest(s) for s in b]
    assert content_digest(a[0]) != content_digest(a[1])
    assert set_digest(a) == set_digest(b) != set_digest(a[::-1])  # order counts


def test_one_changed_sample_changes_the_digest(scenes):
    s = scenes[0][0]
    xy = s.agents.xy.copy()
    xy[0, -1, 0] = np.nextafter(xy[0, -1, 0], np.inf)  # the smallest change a float can take
    moved = dataclasses.replace(s, agents=dataclasses.replace(s.agents, xy=xy))
    assert content_digest(moved) != content_digest(s)
    other = np.int16 if s.light_states.dtype != np.int16 else np.int32
    lights = dataclasses.replace(s, light_states=s.light_states.astype(other))
    assert np.array_equal(lights.light_states, s.light_states)
    assert content_digest(lights) != content_digest(s)  # same values, another dtype


def test_values_of_other_types_differ_and_unknown_types_are_refused():
    assert len({content_digest(v) for v in (1, 1.0, True, "1", (1,), [1, 1], None)}) == 7
    with pytest.raises(TypeError, match="cannot digest a set"):
        content_digest({1, 2})
