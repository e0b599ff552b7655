"""REST tokens and the audit log in the registry, on SQLite and on PostgreSQL: create, the
secret shown once and stored hashed, rotation with and without an overlap, revocation,
expiry, the audit rows, and the refusals by name."""

from __future__ import annotations

import hashlib
import time
from datetime import timedelta

import pytest
from sqlalchemy import text

from services.registry.access_tokens import role_allows
from services.registry.errors import AuthError, NotFoundError


def test_a_token_is_shown_once_and_stored_as_its_hash(registry) -> None:
    entry, secret = registry.create_api_token("alice", "viewer", actor="cli")
    assert entry.name == "alice" and entry.role == "viewer" and entry.expires_at is None
    with registry.engine.connect() as conn:
        stored = conn.execute(text("SELECT token_sha256 FROM api_tokens")).scalars().all()
    assert stored == [hashlib.sha256(secret.encode()).hexdigest()]
    assert len(secret) >= 43  # 32 random bytes
    who = registry.authenticate_api_token(secret)
    assert (who.name, who.role) == ("alice", "viewer") and who.last_used_at is not None
    with pytest.raises(AuthError, match="unknown token"):
        registry.authenticate_api_token(secret + "x")
    with pytest.raises(AuthError, match="unknown token"):
        registry.authenticate_api_token("")
    with pytest.raises(AuthError, match="unknown token"):
        registry.authenticate_api_token("a\x00b")  # PostgreSQL text cannot hold NUL


def test_a_name_holds_one_live_token(registry) -> None:
    registry.create_api_token("alice", "viewer", actor="cli")
    with pytest.raises(ValueError, match="token 'alice' exists already: rotate or revoke it"):
        registry.create_api_token("alice", "operator", actor="cli")
    registry.revoke_api_token("alice", actor="cli")
    _, again = registry.create_api_token("alice", "operator", actor="cli")  # after a revoke
    assert registry.authenticate_api_token(again).role == "operator"


def test_rotation_stops_the_old_secret_now_or_after_the_overlap(registry) -> None:
    _, first = registry.create_api_token("grafana", "viewer", actor="ops")
    new, second = registry.rotate_api_token("grafana", actor="ops")
    assert new.role == "viewer" and second != first
    with pytest.raises(AuthError, match="token 'grafana' is expired"):
        registry.authenticate_api_token(first)
    assert registry.authenticate_api_token(second).name == "grafana"
    # With an overlap both work until it ends.
    _, third = registry.rotate_api_token("grafana", actor="ops", overlap_s=0.6)
    assert registry.authenticate_api_token(second).name == "grafana"
    assert registry.authenticate_api_token(third).name == "grafana"
    time.sleep(0.7)
    with pytest.raises(AuthError, match="expired"):
        registry.authenticate_api_token(second)
    assert registry.authenticate_api_token(third).name == "grafana"
    rows = registry.list_api_tokens()
    assert [r.name for r in rows] == ["grafana"] * 3
    assert [r.expires_at is None for r in rows] == [False, False, True]
    with pytest.raises(NotFoundError, match="no live token named 'nobody'"):
        registry.rotate_api_token("nobody", actor="ops")
    for name in ("a\x00b",):  # PostgreSQL text cannot hold NUL: not found, not a DB error
        with pytest.raises(NotFoundError):
            registry.rotate_api_token(name, actor="ops")
        with pytest.raises(NotFoundError):
            registry.revoke_api_token(name, actor="ops")


def test_revocation_stops_every_secret_of_a_name_for_good(registry) -> None:
    _, old = registry.create_api_token("ci", "operator", actor="cli")
    _, new = registry.rotate_api_token("ci", actor="cli", overlap_s=600)
    assert registry.revoke_api_token("ci", actor="cli") == 2  # both were live
    for secret in (old, new):
        with pytest.raises(AuthError, match="token 'ci' is revoked"):
            registry.authenticate_api_token(secret)
    with pytest.raises(NotFoundError, match="no live token named 'ci'"):
        registry.revoke_api_token("ci", actor="cli")
    with pytest.raises(NotFoundError):
        registry.rotate_api_token("ci", actor="cli")


def test_a_token_with_an_end_stops_at_it(registry) -> None:
    entry, secret = registry.create_api_token("temp", "viewer", actor="cli", expires_in_s=0.5)
    assert entry.expires_at - entry.created_at == timedelta(seconds=0.5)
    assert registry.authenticate_api_token(secret).name == "temp"
    time.sleep(0.6)
    with pytest.raises(AuthError, match="token 'temp' is expired"):
        registry.authenticate_api_token(secret)
    # An expired name may be created anew.
    registry.create_api_token("temp", "viewer", actor="cli")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"name": "a b", "role": "viewer"}, "token name 'a b': use letters"),
        ({"name": "", "role": "viewer"}, "token name '': use letters"),
        ({"name": "x" * 101, "role": "viewer"}, "max 100"),
        ({"name": "alice", "role": "admin"}, "role 'admin': use one of viewer, operator"),
        ({"name": "alice", "role": "viewer", "expires_in_s": -1.0}, "expires_in_s must be"),
        ({"name": "alice", "role": "viewer", "expires_in_s": 1e12}, "expires_in_s must be"),
    ],
)
def test_bad_tokens_are_refused_by_what_is_wrong(registry, kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        registry.create_api_token(actor="cli", **kwargs)
    assert registry.list_api_tokens() == () and registry.audit_log().total == 0


def test_every_token_change_is_audited_newest_first(registry) -> None:
    registry.create_api_token("alice", "viewer", actor="cli", expires_in_s=3600)
    registry.rotate_api_token("alice", actor="ops", overlap_s=60)
    registry.revoke_api_token("alice", actor="sec")
    page = registry.audit_log()
    assert page.total == 3
    assert [(e.actor, e.action, e.target) for e in page.items] == [
        ("sec", "token.revoke", "alice"),
        ("ops", "token.rotate", "alice"),
        ("cli", "token.create", "alice"),
    ]
    assert page.items[0].detail == {"tokens": 2}
    assert page.items[2].detail["role"] == "viewer" and page.items[2].detail["expires_at"]
    assert [e.action for e in registry.audit_log(limit=1, offset=1).items] == ["token.rotate"]
    with pytest.raises(ValueError):
        registry.audit_log(limit=0)


def test_an_operator_may_do_what_a_viewer_may() -> None:
    assert role_allows("operator", "viewer") and role_allows("operator", "operator")
    assert role_allows("viewer", "viewer") and not role_allows("viewer", "operator")


def test_an_operator_move_and_its_audit_row_are_one_transaction(registry) -> None:
    from registry_setup import add_versions

    add_versions(registry, 2)
    registry.promote("planner", 1, actor="bootstrap", reason="base")
    moved = registry.operator_set_alias("planner", "champion", 2, operator="bob", reason="ok")
    assert moved is not None and moved.actor == "operator:bob" and moved.to_version == 2
    assert registry.operator_set_alias("planner", "champion", 2, operator="bob", reason="x") is None
    back = registry.operator_roll_back("planner", "champion", operator="bob", reason="bad")
    assert (back.from_version, back.to_version) == (2, 1)
    assert [(e.action, e.detail.get("moved")) for e in registry.audit_log().items] == [
        ("alias.rollback", None),
        ("alias.set", False),
        ("alias.set", True),
    ]
    with pytest.raises(NotFoundError, match="nothing to roll back to"):
        registry.operator_roll_back("planner", "candidate", operator="bob", reason="x")
    # A refused move leaves no audit row behind.
    before = registry.audit_log().total
    with pytest.raises(ValueError, match="alias 'Bad Alias'"):
        registry.operator_set_alias("planner", "Bad Alias", 1, operator="bob", reason="x")
    with pytest.raises(NotFoundError):
        registry.operator_set_alias("planner", "champion", 9, operator="bob", reason="x")
    assert registry.audit_log().total == before
