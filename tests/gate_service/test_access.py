"""Who may call the REST services (TestClient over a real SQLite registry): reads need a
viewer token where reads are not open, writes an operator token everywhere; the browser's
login cookie; failed tokens throttled; the policy set from the bind address."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from starlette.requests import Request

from services.gate.app import create_app
from services.gate.config import GateAppSettings
from services.http_server import bind_access, is_loopback
from services.registry.access import Access

pytestmark = pytest.mark.timeout(60)


def _app(world, tmp_path, **settings):
    return create_app(GateAppSettings(data_dir=tmp_path, **settings), registry=world.registry,
                      monitor=world.monitor)  # fmt: skip


@pytest.fixture
def closed(world, tmp_path):
    """The gate as it runs on a network: every read needs a token."""
    with TestClient(_app(world, tmp_path, read_token_required=True)) as c:
        yield c


@pytest.fixture
def tokens(world):
    """(viewer, operator) secrets."""
    _, viewer = world.registry.create_api_token("vera", "viewer", actor="test")
    _, operator = world.registry.create_api_token("otto", "operator", actor="test")
    return viewer, operator


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


READS = ("/models", "/models/planner/versions", "/promotions", "/fleet", "/fleet/versions",
         "/dashboard/disengagements.png", "/models/planner/aliases/champion")  # fmt: skip


def test_every_read_needs_a_viewer_token_where_reads_are_closed(closed, tokens) -> None:
    viewer, operator = tokens
    for path in READS:
        r = closed.get(path)
        assert r.status_code == 401, path
        assert r.headers["WWW-Authenticate"] == "Bearer"
        assert r.json()["detail"] == "this needs a viewer token (Authorization: Bearer <token>)"
        assert closed.get(path, headers=bearer(viewer)).status_code == 200, path
        assert closed.get(path, headers=bearer(operator)).status_code == 200, path
    r = closed.get("/models", headers=bearer("not-a-token"))
    assert r.status_code == 401 and r.json()["detail"] == "unknown token"
    r = closed.get("/models", headers={"Authorization": f"Basic {viewer}"})
    assert r.status_code == 401  # only bearer tokens
    # Health stays open: the orchestrator probes it without a token.
    assert closed.get("/healthz").status_code == 200
    assert closed.get("/readyz").status_code == 200


def test_a_revoked_or_rotated_token_stops_at_once(closed, tokens, world) -> None:
    viewer, _ = tokens
    _, fresh = world.registry.rotate_api_token("vera", actor="test")
    assert closed.get("/models", headers=bearer(viewer)).json()["detail"] == (
        "token 'vera' is expired"
    )
    assert closed.get("/models", headers=bearer(fresh)).status_code == 200
    world.registry.revoke_api_token("vera", actor="test")
    r = closed.get("/models", headers=bearer(fresh))
    assert r.status_code == 401 and r.json()["detail"] == "token 'vera' is revoked"


def test_an_operator_moves_an_alias_and_it_is_audited(closed, tokens, world) -> None:
    viewer, operator = tokens
    move = {"version": 1, "reason": "v2 misbehaves on the depot loop"}
    path = "/models/planner/aliases/champion"
    r = closed.put(path, json=move, headers=bearer(viewer))
    assert r.status_code == 403
    assert r.json()["detail"] == "token 'vera' is a viewer; this needs operator"
    assert closed.put(path, json=move).status_code == 401
    r = closed.put(path, json=move, headers=bearer(operator))
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["version"] == 1 and body["promotion"]["actor"] == "operator:otto"
    assert body["promotion"]["from_version"] == 2 and body["promotion"]["reason"] == move["reason"]
    assert closed.get(path, headers=bearer(viewer)).json()["version"] == 1
    # The same move again changes nothing and logs no promotion (but is audited).
    again = closed.put(path, json=move, headers=bearer(operator)).json()
    assert again["promotion"] is None
    # Roll back: the champion returns to the version before the last move.
    r = closed.post(path + "/rollback", json={"reason": "false alarm"}, headers=bearer(operator))
    assert r.status_code == 200 and r.json()["version"] == 2
    assert r.json()["promotion"]["from_version"] == 1
    r = closed.post("/models/planner/aliases/nope/rollback", json={"reason": "x"},
                    headers=bearer(operator))  # fmt: skip
    assert r.status_code == 404 and "nothing to roll back to" in r.json()["detail"]
    # Bad moves: named, nothing changed.
    r = closed.put(path, json={"version": 99, "reason": "x"}, headers=bearer(operator))
    assert r.status_code == 404
    r = closed.put("/models/planner/aliases/Bad!", json=move, headers=bearer(operator))
    assert r.status_code == 422 and "alias 'Bad!'" in r.json()["detail"]
    r = closed.put(path, json={"version": 1}, headers=bearer(operator))
    assert r.status_code == 422  # a move needs its reason
    # The audit log: operators only, every action named with who did it.
    assert closed.get("/audit", headers=bearer(viewer)).status_code == 403
    items = closed.get("/audit", headers=bearer(operator)).json()["items"]
    assert [(e["actor"], e["action"], e["target"]) for e in items[:3]] == [
        ("otto", "alias.rollback", "planner/champion"),
        ("otto", "alias.set", "planner/champion"),
        ("otto", "alias.set", "planner/champion"),
    ]
    assert [e["action"] for e in items[3:]] == ["token.create", "token.create"]
    promotions = world.registry.promotions().items
    assert [p.actor for p in promotions[:2]] == ["operator:otto", "operator:otto"]


def test_the_browser_signs_in_with_a_cookie(closed, tokens) -> None:
    viewer, _ = tokens
    r = closed.get("/", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login"
    form = closed.get("/login")
    assert form.status_code == 200 and "name=token type=password" in form.text
    r = closed.post("/login", data={"token": "wrong"}, follow_redirects=False)
    assert (
        r.status_code == 401
        and "unknown token" in r.text
        and "dtccl_token" not in r.headers.get("set-cookie", "")
    )
    r = closed.post("/login", data={"token": viewer}, follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/"
    cookie = r.headers["set-cookie"]
    assert "dtccl_token=" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
    # The page and what its script fetches now answer with the cookie alone.
    page = closed.get("/")
    assert page.status_code == 200 and "DTCCL gate dashboard" in page.text
    assert closed.get("/fleet").status_code == 200
    r = closed.post("/logout", follow_redirects=False)
    assert r.status_code == 303
    closed.cookies.clear()
    assert closed.get("/fleet").status_code == 401
    big = closed.post("/login", content=b"token=" + b"x" * 5000,
                      headers={"Content-Type": "application/x-www-form-urlencoded"})  # fmt: skip
    assert big.status_code == 413


def test_failed_tokens_are_throttled_per_client(world, tmp_path, tokens) -> None:
    viewer, _ = tokens
    app = _app(world, tmp_path, read_token_required=True, auth_max_failures=3, auth_window_s=60)
    with TestClient(app) as c:
        for _ in range(3):
            assert c.get("/models", headers=bearer("guess")).status_code == 401
        r = c.get("/models", headers=bearer(viewer))
        assert r.status_code == 429 and 1 <= int(r.headers["Retry-After"]) <= 60
        assert "too many failed authentications" in r.json()["detail"]


def test_reads_are_open_in_process_and_on_loopback_but_writes_are_not(world, tmp_path) -> None:
    app = _app(world, tmp_path)  # no setting: decided by where the service is served
    assert app.state.access.open_reads is None
    with TestClient(app) as c:  # in process: no network can reach it
        assert c.get("/models").status_code == 200
        assert c.get("/").status_code == 200
        r = c.put("/models/planner/aliases/champion", json={"version": 1, "reason": "x"})
        assert r.status_code == 401
        assert r.json()["detail"] == "this needs an operator token (Authorization: Bearer <token>)"


@pytest.mark.parametrize(
    ("host", "open_reads"),
    [("127.0.0.1", True), ("::1", True), ("localhost", True), ("127.0.0.9", True),
     ("0.0.0.0", False), ("::", False), ("10.1.2.3", False), ("gate.example", False)],
)  # fmt: skip
def test_the_bind_address_decides_unless_the_settings_do(world, tmp_path, host, open_reads) -> None:
    app = _app(world, tmp_path)
    bind_access(app, host)
    assert app.state.access.open_reads is open_reads
    assert is_loopback(host) is open_reads
    forced = _app(world, tmp_path, read_token_required=False)
    bind_access(forced, host)
    assert forced.state.access.open_reads is True  # the setting wins
    closed = _app(world, tmp_path, read_token_required=True)
    bind_access(closed, host)
    assert closed.state.access.open_reads is False


def _request(peer: str) -> Request:
    return Request({"type": "http", "client": (peer, 5000), "headers": [], "app": None})


def test_an_app_served_elsewhere_opens_reads_to_loopback_peers_only() -> None:
    access = Access()
    assert access.reads_open(_request("127.0.0.1")) and access.reads_open(_request("::1"))
    assert not access.reads_open(_request("10.0.0.5"))
    assert not access.reads_open(_request("192.168.1.20"))
    assert Access(open_reads=False).reads_open(_request("127.0.0.1")) is False


def test_ingest_reads_need_a_viewer_token_too(tmp_path) -> None:
    from services.ingest.app import create_app as ingest_app
    from services.ingest.config import IngestSettings
    from services.registry import Registry, upgrade_database

    url = f"sqlite:///{tmp_path / 'r.db'}"
    upgrade_database(url)
    registry = Registry(url)
    try:
        _, viewer = registry.create_api_token("vera", "viewer", actor="test")
        settings = IngestSettings(data_dir=tmp_path, read_token_required=True)
        with TestClient(ingest_app(settings, registry=registry)) as c:
            for path in ("/clips", "/clips/some-clip", "/models", "/fleet"):
                assert c.get(path).status_code == 401, path
            assert c.get("/clips", headers=bearer(viewer)).json()["total"] == 0
            assert c.get("/clips/some-clip", headers=bearer(viewer)).status_code == 404
            # A bus token is not a REST token: it uploads, it does not read.
            _, bus_token = registry.register_bus("bus-07")
            assert c.get("/clips", headers=bearer(bus_token)).status_code == 401
    finally:
        registry.dispose()
