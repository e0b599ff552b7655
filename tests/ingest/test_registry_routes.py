"""The registry's read-only routes as mounted by the ingest app: models, versions with
lineage, aliases, the promotion log and the fleet."""

from __future__ import annotations

from registry_setup import add_versions


def test_models_versions_promotions_fleet(api, clip_bytes):
    reg, c = api.registry, api.client
    clip_id = api.post(clip_bytes(0)).json()["clip"]["id"]
    _, v2 = add_versions(reg, 2)
    v3 = reg.register_model_version(
        model_name="planner",
        artifact_sha256="d" * 64,
        config={"method": "dtccl"},
        metrics={"score": 0.8},
        parent_id=v2.id,
        clip_ids=[clip_id],
    )
    reg.set_alias("planner", "champion", 1, actor="bootstrap", reason="base policy")
    reg.set_alias("planner", "candidate", 3, actor="trainer", reason="fine-tuned")
    reg.promote("planner", 3, actor="gate", reason="gain 0.03", decision={"promote": True})
    reg.record_bus_report("bus-07", running_version="planner@3")

    assert c.get("/models").json() == [{"name": "planner", "aliases": {"champion": 3}}]
    page = c.get("/models/planner/versions", params={"limit": 2}).json()
    assert page["total"] == 3 and [v["version"] for v in page["items"]] == [3, 2]
    got = c.get("/models/planner/versions/3").json()
    assert got["lineage"] == [3, 2, 1] and got["clip_ids"] == [clip_id]
    assert got["parent_version"] == 2 and got["aliases"] == ["champion"]
    assert got["config"] == {"method": "dtccl"} and got["artifact_sha256"] == v3.artifact_sha256
    assert c.get("/models/planner/aliases/champion").json()["version"] == 3
    missing = c.get("/models/planner/versions/9")
    assert missing.status_code == 404
    assert missing.json() == {"detail": "no version 9 of model 'planner'"}
    assert c.get("/models/planner/aliases/candidate").status_code == 404
    log = c.get("/promotions").json()
    assert log["total"] == 4
    assert [(p["alias"], p["from_version"], p["to_version"]) for p in log["items"]] == [
        ("candidate", 3, None),
        ("champion", 1, 3),
        ("candidate", None, 3),
        ("champion", None, 1),
    ]
    assert log["items"][1]["decision"] == {"promote": True}
    fleet = {b["id"]: b for b in c.get("/fleet").json()}
    assert fleet["bus-07"]["running_version"] == "planner@3"
    assert fleet["bus-08"]["running_version"] is None
    assert "token" not in str(fleet)  # no token (nor its hash) leaves the registry
