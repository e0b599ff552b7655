"""Pictures: PNGs of the right size that show the bus and the lights' colours, GIFs with frames."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image

from dtccl import render
from dtccl.render import (
    BUS_COLOR,
    LIGHT_COLORS,
    draw_map_simple,
    render_gif,
    render_grid,
    render_scenario,
)
from dtccl.world.map.types import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW


def pixels(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float64)


def count_near(img: np.ndarray, color: str, tol: float = 30.0) -> int:
    rgb = np.array(to_rgb(color)) * 255
    return int((np.linalg.norm(img - rgb, axis=-1) < tol).sum())


def run_of(s) -> np.ndarray:
    """A driven run from "now" that drifts 1 m left of the expert."""
    run = s.ego_log[s.history_steps :].copy()
    run[:, 1] += np.linspace(0.0, 1.0, len(run))
    return run


def test_png_size_and_content(tiny_map, tiny_scenario, tmp_path):
    s = tiny_scenario
    run = run_of(s)
    k = 40
    plan = np.stack([run[k, 0] + np.arange(1, 81) * 0.8, np.full(80, run[k, 1]), np.zeros(80)], 1)
    out = render_scenario(
        tiny_map,
        s,
        tmp_path / "sub" / "scene.png",
        ego_states=run,
        planned=plan,
        frame=s.history_steps + k,
        metrics={"score": 0.8123, "ego_is_comfortable": True},
    )
    assert out == tmp_path / "sub" / "scene.png" and out.stat().st_size > 10_000
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (800, 800)
    img = pixels(out)
    assert img.std() > 20  # not a blank image
    # The bus footprint: 12 m x 2.55 m at 800 px / 120 m ~ 1,400 px in the bus colour.
    assert count_near(img, BUS_COLOR) > 600
    assert [p.name for p in tmp_path.joinpath("sub").iterdir()] == ["scene.png"]


@pytest.mark.parametrize(("frame", "on"), [(95, LIGHT_YELLOW), (130, LIGHT_RED)])
def test_light_colour_follows_the_frame(tiny_map, tiny_scenario, tmp_path, frame, on):
    # The tiny light is yellow from frame 80 and red from 110; the plain map draws no colours.
    out = render_scenario(
        tiny_map, tiny_scenario, tmp_path / "l.png", frame=frame, draw_map_fn=draw_map_simple
    )
    img = pixels(out)
    for state in (LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED):
        n = count_near(img, LIGHT_COLORS[state])
        assert n > 40 if state == on else n < 5, (state, n)


def test_draw_map_fn_gets_the_window(tiny_map, tiny_scenario, tmp_path):
    calls = []

    def fake_draw_map(ax, road_map, bounds=None):
        calls.append((road_map.name, bounds))

    render_scenario(tiny_map, tiny_scenario, tmp_path / "a.png", draw_map_fn=fake_draw_map)
    assert len(calls) == 1
    name, (x0, y0, x1, y1) = calls[0]
    assert name == "tiny"
    assert 120 < x1 - x0 < 160  # the ~120 m window plus a margin
    bus = tiny_scenario.ego_log[tiny_scenario.history_steps]
    assert x0 < bus[0] < x1 and y0 < bus[1] < y1


def test_falls_back_when_render_map_is_missing(tiny_map, tiny_scenario, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "dtccl.world.render", None)  # import raises ImportError
    assert render.map_drawer(None) is draw_map_simple
    out = render_scenario(tiny_map, tiny_scenario, tmp_path / "f.png", title="fallback")
    assert pixels(out).std() > 20


def test_no_figures_leak(tiny_map, tiny_scenario, tmp_path):
    import matplotlib.pyplot as plt

    before = plt.get_fignums()
    render_scenario(tiny_map, tiny_scenario, tmp_path / "a.png")
    assert plt.get_fignums() == before


def test_bad_ego_states(tiny_map, tiny_scenario, tmp_path):
    with pytest.raises(ValueError, match=r"ego_states has shape \(5,\)"):
        render_scenario(tiny_map, tiny_scenario, tmp_path / "a.png", ego_states=np.zeros(5))
    assert list(tmp_path.iterdir()) == []


def test_gif_has_a_frame_every_few_steps(tiny_map, tiny_scenario, tmp_path):
    s = tiny_scenario
    run = run_of(s)
    plans = np.repeat(run[:-1, None, :3], 80, 1)  # (F - 1, 80, 3): standing still
    out = render_gif(
        tiny_map, s, run, tmp_path / "run.gif", every=40, planned_seq=plans, size_px=240
    )
    with Image.open(out) as im:
        assert im.format == "GIF" and im.size == (240, 240)
        assert im.n_frames == 5  # steps 0, 40, 80, 120 and the last state (150)
        assert im.info["duration"] == 4000  # real time: 40 steps x 0.1 s
        im.seek(im.n_frames - 1)
        assert np.asarray(im.convert("RGB")).std() > 20
    assert [p.name for p in tmp_path.iterdir()] == ["run.gif"]


def test_grid(tiny_map, tiny_scenario, tmp_path):
    s = tiny_scenario
    out = render_grid(
        tiny_map,
        [s, s, s],
        tmp_path / "grid.png",
        ego_states=[None, run_of(s), None],
        ncols=2,
        tile_px=200,
    )
    with Image.open(out) as im:
        assert im.size == (400, 400)
    with pytest.raises(ValueError, match="one per scenario"):
        render_grid([tiny_map], [s, s], tmp_path / "g.png")
