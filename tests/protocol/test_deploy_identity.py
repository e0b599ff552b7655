"""The fleet's identities and the router configs generated from them: the CLI, the compose
router's committed config (one generator), the zenohd image pinned to the Python zenoh."""

from __future__ import annotations

import json
import re
import stat
from importlib.metadata import version
from pathlib import Path

import pytest

from dtccl.protocol.acl import access_control
from dtccl.protocol.identity import common_name, read_roster
from dtccl_cli import main
from dtccl_cli.identity import router_config_text

ROOT = Path(__file__).resolve().parents[2]


def test_the_compose_router_runs_the_python_sides_zenoh() -> None:
    compose = (ROOT / "docker-compose.yml").read_text()
    (tag,) = re.findall(r"image:\s*eclipse/zenoh:(\S+)", compose)
    assert tag == version("eclipse-zenoh")


def test_the_compose_router_config_is_the_generators() -> None:
    """deploy/zenoh/router.json5 is `dtccl fleet router-config --ca deploy/zenoh --certs
    /etc/zenoh/certs` of the committed roster (regenerate it after enrolling a bus)."""
    committed = (ROOT / "deploy" / "zenoh" / "router.json5").read_text()
    assert committed == router_config_text(
        ROOT / "deploy" / "zenoh", "/etc/zenoh/certs", ["tls/0.0.0.0:7447"]
    )
    config = json.loads(committed.split("\n", 3)[3])
    assert config["access_control"]["default_permission"] == "deny"
    assert config["transport"]["link"]["tls"]["enable_mtls"] is True
    assert config["transport"]["link"]["protocols"] == ["tls"]
    assert {s["id"] for s in config["access_control"]["subjects"]} == {
        "dtccl:ingest", "dtccl:gate", "bus-01", "bus-02", "bus-03",
    }  # fmt: skip
    compose = (ROOT / "docker-compose.yml").read_text()
    assert "tcp/zenoh" not in compose and compose.count("tls/zenoh:7447") == 2


def test_a_bus_may_put_only_under_its_own_id() -> None:
    acl = access_control({"bus-07": "ebus-12m"})
    puts = [r for r in acl["rules"] if r["id"] == "bus:bus-07:put"]
    assert puts[0]["key_exprs"] == [
        "dtccl/fleet/bus-07/clips/*", "dtccl/fleet/bus-07/status", "dtccl/fleet/bus-07/updates",
    ]  # fmt: skip
    assert all(r["permission"] == "allow" for r in acl["rules"])  # deny is the default
    for r in acl["rules"]:  # no bus rule lets data in under another bus or class
        if r["id"].startswith("bus:") and r["flows"] == ["ingress"]:
            assert all("bus-07" in k or "ebus-12m" in k for k in r["key_exprs"]), r


def test_enroll_writes_private_keys_and_the_roster(tmp_path, capsys) -> None:
    ca, out = tmp_path / "ca", tmp_path / "bus"
    assert main(["fleet", "ca", "--out", str(ca)]) == 0
    assert main(["fleet", "enroll", "bus-42", "--ca", str(ca), "--out", str(out),
                 "--vehicle-class", "ebus-18m", "--json"]) == 0  # fmt: skip
    out_text = capsys.readouterr().out
    assert json.loads(out_text[out_text.index("{") :])["name"] == "bus-42"
    assert common_name(out / "bus-42.pem") == "bus-42"
    assert stat.S_IMODE((out / "bus-42.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((ca / "ca.key").stat().st_mode) == 0o600
    assert read_roster(ca) == {"bus-42": "ebus-18m"}
    assert main(["fleet", "enroll", "--cloud", "router", "--ca", str(ca), "--out",
                 str(tmp_path / "r")]) == 0  # fmt: skip
    assert common_name(tmp_path / "r" / "router.pem") == "dtccl:router"
    cfg = tmp_path / "router.json5"
    assert main(["fleet", "router-config", "--ca", str(ca), "--out", str(cfg)]) == 0
    assert "bus-42" in cfg.read_text()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fleet", "enroll", "bus/7", "--ca", "{ca}", "--out", "{tmp}/x"], "not a valid id"),
        (["fleet", "enroll", "--ca", "{ca}", "--out", "{tmp}/x"], "either a BUS_ID or --cloud"),
        (["fleet", "enroll", "b1", "--ca", "{tmp}/nothing", "--out", "{tmp}/x"], "missing"),
        (["fleet", "ca", "--out", "{ca}"], "already holds a CA"),
    ],
)
def test_identity_user_errors_exit_2_with_one_line(tmp_path, capsys, argv, message) -> None:
    ca = tmp_path / "ca"
    assert main(["fleet", "ca", "--out", str(ca)]) == 0
    capsys.readouterr()
    assert main([a.format(ca=ca, tmp=tmp_path) for a in argv]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("error: ") and message in line
