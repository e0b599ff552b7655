"""The gate web app over a real SQLite registry (TestClient): the registry's routes mounted,
``/fleet`` with liveliness and statuses, per-version tallies, the page and the plot."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from services.gate.app import create_app
from services.gate.config import GateAppSettings

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def client(world, tmp_path):
    app = create_app(GateAppSettings(data_dir=tmp_path), registry=world.registry,
                     monitor=world.monitor)  # fmt: skip
    with TestClient(app) as c:
        yield c


def test_the_registry_routes_are_mounted(client) -> None:
    assert client.get("/models").json() == [
        {"name": "planner", "aliases": {"champion": 2, "rejected": 3}}
    ]
    versions = client.get("/models/planner/versions").json()
    assert [v["version"] for v in versions["items"]] == [3, 2, 1]
    assert client.get("/models/planner/versions/2").json()["lineage"] == [2, 1]
    promotions = client.get("/promotions").json()["items"]
    assert [(p["alias"], p["to_version"], p["actor"]) for p in promotions] == [
        ("rejected", 3, "gate"),
        ("candidate", None, "gate"),
        ("champion", 2, "gate"),
        ("candidate", 2, "train"),
        ("champion", 1, "bootstrap"),
    ]
    r = client.get("/models/planner/versions/9")
    assert r.status_code == 404 and r.json() == {"detail": "no version 9 of model 'planner'"}
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"status": "ready"}


def test_fleet_has_liveliness_statuses_and_unregistered_buses(client) -> None:
    fleet = {b["id"]: b for b in client.get("/fleet").json()}
    assert list(fleet) == ["bus-07", "bus-08", "bus-09", "bus-42"]
    b7 = fleet["bus-07"]
    assert (b7["online"], b7["running_version"], b7["km"], b7["takeovers"]) == (
        True, "planner@2", 30.0, 3,
    )  # fmt: skip
    # what the bus said of its clips: recorded, acknowledged, dropped (the compose round's
    # nothing-lost check reads them)
    assert (b7["events"], b7["clips_acked"], b7["clips_dropped"]) == (3, 0, 0)
    assert fleet["bus-08"]["online"] is False and fleet["bus-08"]["km"] == 20.0
    assert fleet["bus-09"]["online"] is False and fleet["bus-09"]["km"] is None
    assert fleet["bus-42"]["description"] == "(not registered)" and fleet["bus-42"]["online"]
    # the registry's own /fleet (a list of BusOut) is replaced, not duplicated
    spec = client.get("/openapi.json").json()["paths"]["/fleet"]["get"]
    schema = spec["responses"]["200"]["content"]["application/json"]["schema"]
    assert schema["items"]["$ref"].endswith("/BusViewOut")


def test_a_bus_whose_update_channel_went_stale_is_shown_so(world, tmp_path) -> None:
    from gate_service_setup import status

    world.monitor.observe(status("bus-08", 25.0, 1, "2", 5).model_copy(update={"updates": "stale"}))
    app = create_app(GateAppSettings(data_dir=tmp_path), registry=world.registry,
                     monitor=world.monitor)  # fmt: skip
    with TestClient(app) as c:
        fleet = {b["id"]: b for b in c.get("/fleet").json()}
        assert fleet["bus-08"]["updates"] == "stale"
        assert fleet["bus-07"]["updates"] == "unknown"  # a status that never had one
        assert fleet["bus-09"]["updates"] is None  # no status yet
        html = c.get("/").text
    assert "<th>updates</th>" in html
    row = html.split("id='bus-bus-08'")[1].split("</tr>")[0]
    assert row.endswith("<td class=bad>stale</td>")


def test_fleet_versions_tally_km_and_disengagements(client) -> None:
    got = {t["version"]: t for t in client.get("/fleet/versions").json()}
    assert got["planner@1"] == {"version": "planner@1", "buses": 0, "km": 10.0,
                                "takeovers": 2, "events": 2, "per_100km": 20.0}  # fmt: skip
    # bus-07's 20 km / 1 takeover since its switch, bus-08's and bus-42's whole runs
    assert (got["planner@2"]["km"], got["planner@2"]["takeovers"]) == (45.0, 2)
    assert got["planner@2"]["buses"] == 3


def test_without_a_link_online_is_unknown(world, tmp_path) -> None:
    app = create_app(GateAppSettings(data_dir=tmp_path), registry=world.registry)
    with TestClient(app) as c:
        fleet = c.get("/fleet").json()
        assert [b["online"] for b in fleet] == [None, None, None]
        assert c.get("/fleet/versions").json() == []
        assert "no Zenoh link" in c.get("/").text
        assert c.get("/dashboard/disengagements.png").content[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_page_lists_versions_figures_promotions_and_the_plot(client) -> None:
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    for v in (1, 2, 3):
        assert f"id='v-planner-{v}'" in html
    # The reasons and checks decide() wrote (tests/gate_service/conftest.py), escaped.
    assert "promoted: disengagement score +8.00" in html
    assert "rejected: disengagement_gain 62.20 vs 62.00 (gain &gt;= 0.01)" in html
    assert "disengagement_gain: 0.700 vs 0.620" in html
    assert "nominal_drop: 0.905 vs 0.910" in html
    assert "bootstrap" in html and "/dashboard/disengagements.png" in html
    assert "http://" not in html and "https://" not in html  # nothing from the internet
    png = client.get("/dashboard/disengagements.png")
    assert png.headers["content-type"] == "image/png"
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n" and len(png.content) > 5000


def test_the_version_rows_carry_the_gate_decisions(world) -> None:
    from services.gate.service import version_rows

    rows = {r.version: r for r in version_rows(world.registry)}
    assert (rows[2].decision, rows[3].decision, rows[1].decision) == ("promoted", "rejected", "")
    assert rows[2].aliases == ("champion",) and rows[2].parent_version == 1
    names = ["valid", "disengagement_gain", "nominal_drop", "collisions_disengagement",
             "collisions_nominal"]  # fmt: skip
    assert [c.name for c in rows[2].checks] == [c.name for c in rows[3].checks] == names
    assert all(c.passed for c in rows[2].checks)
    assert [c.name for c in rows[3].checks if not c.passed] == ["disengagement_gain"]
    gain = rows[3].checks[1]
    assert (gain.passed, gain.candidate, gain.incumbent, gain.bound) == (
        False, 0.622, 0.62, "gain >= 0.01",
    )  # fmt: skip
    assert rows[3].reason == "rejected: disengagement_gain 62.20 vs 62.00 (gain >= 0.01)"


def test_an_unmigrated_registry_is_a_503_naming_the_fix(tmp_path) -> None:
    """A dashboard started before anyone migrated the database answers 503 with the reason
    on every route (the page, the registry's routes, /fleet, /readyz), never a 500."""
    url = f"sqlite:///{tmp_path / 'empty.db'}"
    app = create_app(GateAppSettings(data_dir=tmp_path, database_url=url))
    with TestClient(app, raise_server_exceptions=False) as c:
        assert c.get("/healthz").status_code == 200
        for path in ("/readyz", "/", "/models", "/promotions", "/fleet"):
            r = c.get(path)
            assert r.status_code == 503, (path, r.status_code, r.text[:200])
            assert "migrate" in r.text and "registry" in r.text, (path, r.text[:200])
