"""A user's world by command: import a network (SUMO or an OSM extract), add a bus line,
check it, drive it; bad input leaves the world as it was; the shipped routes and default
splits are untouched. Networks are made here by the eclipse-sumo wheel's netgenerate (a
3 x 3 grid of 300 m two-lane roads, each lane two vertices) and netconvert (a hand-written
OSM extract with a bus route relation)."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
from pathlib import Path

import pytest
from cli_setup import run_cli

from dtccl.world.catalogue.user_world import WORLD_ENV
from dtccl.world.map.sumo_wheel import sumo_game_dir
from dtccl_cli import EXIT_USER_ERROR

TINY_OSM = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="hand">
  <bounds minlat="60.1600" minlon="24.9300" maxlat="60.1700" maxlon="24.9500"/>
  <node id="1" lat="60.1650" lon="24.9300"/>
  <node id="2" lat="60.1650" lon="24.9350"/>
  <node id="3" lat="60.1650" lon="24.9400"/>
  <node id="4" lat="60.1650" lon="24.9450"/>
  <node id="5" lat="60.1650" lon="24.9500"/>
  <node id="10" lat="60.16505" lon="24.9375"><tag k="highway" v="bus_stop"/>
    <tag k="public_transport" v="platform"/><tag k="name" v="Stop A"/></node>
  <node id="11" lat="60.16505" lon="24.9425"><tag k="highway" v="bus_stop"/>
    <tag k="public_transport" v="platform"/><tag k="name" v="Stop B"/></node>
  <way id="100"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="primary"/>
    <tag k="lanes" v="4"/><tag k="maxspeed" v="50"/></way>
  <way id="101"><nd ref="3"/><nd ref="4"/><nd ref="5"/><tag k="highway" v="primary"/>
    <tag k="lanes" v="4"/><tag k="maxspeed" v="50"/></way>
  <relation id="1000">
    <member type="node" ref="10" role="platform"/><member type="node" ref="11" role="platform"/>
    <member type="way" ref="100" role=""/><member type="way" ref="101" role=""/>
    <tag k="type" v="route"/><tag k="route" v="bus"/><tag k="ref" v="55"/>
  </relation>
</osm>
"""


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("nets") / "grid.net.xml"
    exe = sumo_game_dir().parent.parent / "bin" / "netgenerate"
    subprocess.run(
        [
            str(exe),
            "--grid",
            "--grid.number",
            "3",
            "--grid.length",
            "300",
            "--default.lanenumber",
            "2",
            "--default.speed",
            "13.9",
            "--no-turnarounds",
            "true",
            "--tls.guess",
            "true",
            "-o",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    return out


@pytest.fixture
def world(tmp_path, monkeypatch) -> Path:
    monkeypatch.delenv(WORLD_ENV, raising=False)
    yield tmp_path / "world"


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_import_add_check_and_drive_a_grid_line(grid_net, world, capsys, monkeypatch):
    w = ["--world", str(world)]
    code, doc, _ = run_cli(capsys, "world", "import", str(grid_net), *w, "--json")
    assert code == 0 and doc["network"] == "grid"
    index = json.loads((world / "world.json").read_text())
    assert index["networks"][0]["sha256"] == hashlib.sha256(grid_net.read_bytes()).hexdigest()
    code, doc, _ = run_cli(
        capsys, "routes", "add", "grid-north", "--network", "grid", "--edges", "B0B1", "B1B2",
        *w, "--json",
    )  # fmt: skip
    assert code == 0 and doc["lanes"] == 3
    assert {p["kind"] for p in doc["places"]} >= {"cut_in", "red_light"}
    code, doc, _ = run_cli(capsys, "routes", *w, "--json")
    mine = [r for r in doc["routes"] if r["world"]]
    assert [r["name"] for r in mine] == ["grid-north"] and mine[0]["length_m"] > 500
    assert len(doc["routes"]) > 1  # the shipped routes stay listed
    # Checked per segment: the right turn at B1 is too tight for the 12 m bus, and says so.
    code, doc, _ = run_cli(
        capsys, "routes", "check", "--network", "grid", "--edges", "B0B1", "B1C1", *w, "--json"
    )
    assert code == 1 and not doc["feasible"]
    (bad,) = [g for g in doc["segments"] if not g["ok"]]
    assert bad["connector"] and bad["lane"].startswith(":B1_")
    assert re.search(r"bends at radius \d+\.\d m < 10\.0 m at s=\d+ m", bad["reasons"][0])
    code, doc, _ = run_cli(capsys, "routes", "check", "grid-north", *w, "--json")
    assert code == 0 and doc["feasible"]
    # Driven with the world selected: the split covers the world's route, and the cut-in car
    # is there although every lane is two vertices 300 m apart.
    monkeypatch.setenv(WORLD_ENV, str(world))
    code, doc, _ = run_cli(capsys, "scenarios", "check", "--split", "cut_in", "--scenarios", "1",
                        "--json")  # fmt: skip
    assert code == 0 and doc["kinds"]["cut_in"] == {"scenes": 1, "with_cue": 1, "without": []}


def test_bad_input_is_one_error_line_and_leaves_the_world_alone(grid_net, world, tmp_path, capsys):
    w = ["--world", str(world)]
    assert run_cli(capsys, "world", "import", str(grid_net), *w)[0] == 0
    not_a_net = tmp_path / "notes.net.xml"
    not_a_net.write_text("<notes><note>hello</note></notes>")
    no_bus = tmp_path / "nobus.net.xml"
    # The same grid where edge B1B2 forbids buses.
    no_bus.write_text(re.sub(r'(<lane id="B1B2_\d")', r'\1 disallow="bus"', grid_net.read_text()))
    assert run_cli(capsys, "world", "import", str(no_bus), "--name", "nobus", *w)[0] == 0
    before = _snapshot(world)
    rou = tmp_path / "lines.rou.xml"
    rou.write_text('<routes><vehicle id="v0" line="7" depart="0"><route edges="B0B1"/>'
                   "</vehicle></routes>")  # fmt: skip
    cases = [
        (["world", "import", str(not_a_net), *w], str(not_a_net)),
        (["world", "import", str(grid_net), *w], "exists already"),
        (
            ["routes", "add", "r", "--network", "grid", "--line", "9", "--from", str(rou), *w],
            "no line '9' (lines: 7, v0)",
        ),
        (
            ["routes", "add", "r", "--network", "grid", "--edges", "B0B1", "NOPE", *w],
            "edge 'NOPE'",
        ),
        (
            ["routes", "add", "r", "--network", "nobus", "--edges", "B0B1", "B1B2", *w],
            "edge 'B1B2': no lane the bus may use",
        ),
        (
            ["routes", "add", "r", "--network", "grid", "--edges", "B0B1", "B1C1", *w],
            "bends at radius",
        ),
    ]
    for argv, named in cases:  # each fails, and the world is as it was
        code, out, err = run_cli(capsys, *argv)
        assert code == EXIT_USER_ERROR and out == "", argv
        assert err.count("\n") == 1 and err.startswith("error: ") and named in err, err
        assert _snapshot(world) == before, argv
    code, _, err = run_cli(capsys, "routes", "add", "r", "--network", "grid", "--line", "7",
                          "--from", str(rou), *w)  # fmt: skip
    assert code == 0, err


def test_an_osm_extract_converts_reproducibly_with_its_bus_lines(tmp_path, capsys):
    osm = tmp_path / "tiny.osm"
    osm.write_text(TINY_OSM)
    digests = []
    for k in range(2):
        world = tmp_path / f"w{k}"
        code, doc, err = run_cli(capsys, "world", "import", str(osm), "--name", "tiny",
                              "--world", str(world), "--json")  # fmt: skip
        assert code == 0, err
        digests.append(doc["sha256"])
    assert digests[0] == digests[1]  # same extract, same network bytes
    code, doc, err = run_cli(capsys, "routes", "add", "bus55", "--network", "tiny", "--line", "55",
                          "--world", str(world), "--json")  # fmt: skip
    assert code == 0, err
    assert doc["stops"] == ["10", "11"]  # the relation's platforms, as netconvert placed them
    assert "bus_stop_departure" in {p["kind"] for p in doc["places"]}


def test_the_shipped_routes_and_default_splits_do_not_move(grid_net, world, capsys, monkeypatch):
    from dtccl.generation.generator import split_specs
    from dtccl.world.catalogue.routes import ROUTES_FILE

    def digests() -> tuple[str, ...]:
        return (
            hashlib.sha256(ROUTES_FILE.read_bytes()).hexdigest()[:16],
            *(
                hashlib.sha256(repr(split_specs(s, 32, 0)).encode()).hexdigest()[:16]
                for s in ("nominal", "hotspot")
            ),
        )

    # As main had them before user worlds existed (measured on 8efe764).
    shipped = ("c3b1ed5db8ef34de", "5a50996c9cd8c43c", "0cbeeb97bf36da0c")
    assert digests() == shipped
    w = ["--world", str(world)]
    assert run_cli(capsys, "world", "import", str(grid_net), *w)[0] == 0
    assert run_cli(capsys, "routes", "add", "g", "--network", "grid", "--edges", "B0B1", *w)[0] == 0
    assert digests() == shipped  # no world selected: nothing changed
    monkeypatch.setenv(WORLD_ENV, str(world))
    assert {s.route for s in split_specs("nominal", 4, 0)} == {"g"}
    from dtccl.world.catalogue.routes import list_routes

    names = [r.name for r in list_routes()]
    assert (
        hashlib.sha256(repr(split_specs("hotspot", 32, 0, names)).encode()).hexdigest()[:16]
        == shipped[2]
    )
