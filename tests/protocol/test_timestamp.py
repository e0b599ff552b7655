"""The signed "latest" statement (TUF's timestamp role): accepted only fresh, for this class,
from a pinned key, never older than one accepted before and only with the release it names;
and a bus's update channel turns ``stale`` once the newest valid statement lapses."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from link_testing import VEHICLE_CLASS, make_release, signing_key, trusted

from dtccl.protocol.timestamp import (
    FreshnessClock,
    TimestampRejected,
    check_timestamp,
    manifest_digest,
    sign_timestamp,
)

NOW = datetime(2026, 12, 24, 12, 0, 0, tzinfo=UTC)
LIFETIME = timedelta(minutes=10)
RELEASE = make_release("1.1", 11, created=NOW - timedelta(days=1), lifetime=timedelta(days=30))
MANIFEST = RELEASE[0].manifest


def _stamp(manifest=MANIFEST, *, at=NOW, key=0):
    return sign_timestamp(manifest, signing_key(key), now=at, lifetime=LIFETIME)


def _check(signed, *, now=NOW, manifest=MANIFEST, last_issued=None, vehicle_class=VEHICLE_CLASS):
    return check_timestamp(
        signed, trusted_keys=trusted(0), vehicle_class=vehicle_class, manifest=manifest, now=now,
        last_issued=last_issued,
    )  # fmt: skip


def _reason(signed, **kw) -> str:
    with pytest.raises(TimestampRejected) as info:
        _check(signed, **kw)
    assert str(info.value) == f"{info.value.reason}: {info.value.detail}"
    return info.value.reason


def test_a_fresh_statement_names_the_release_it_came_with() -> None:
    ts = _check(_stamp())
    assert (ts.release_counter, ts.manifest_sha256) == (11, manifest_digest(MANIFEST))
    assert ts.expires - ts.issued == LIFETIME


def test_a_statement_is_stale_from_the_second_it_expires() -> None:
    signed = _stamp()
    assert _check(signed, now=NOW + LIFETIME - timedelta(microseconds=1))
    assert _reason(signed, now=NOW + LIFETIME) == "expired"


def test_a_replayed_older_statement_is_refused_even_while_unexpired() -> None:
    old, new = _stamp(at=NOW - timedelta(minutes=5)), _stamp()
    assert _reason(old, last_issued=new.timestamp.issued) == "timestamp_rollback"
    assert _check(new, last_issued=new.timestamp.issued)  # the same one again is fine


def test_a_statement_must_be_for_the_release_and_class_it_came_with() -> None:
    other = make_release("1.2", 12, created=NOW - timedelta(days=1), lifetime=timedelta(days=30))
    assert _reason(_stamp(other[0].manifest)) == "timestamp_mismatch"
    assert _reason(_stamp(), vehicle_class="tram-30m") == "wrong_vehicle_class"


def test_only_a_pinned_key_signs_a_statement() -> None:
    assert _reason(_stamp(key=1)) == "unknown_key"
    signed = _stamp()
    later = signed.timestamp.model_copy(update={"expires": NOW + timedelta(days=365)})
    assert _reason(signed.model_copy(update={"timestamp": later})) == "bad_signature"


def test_the_channel_is_unknown_then_fresh_then_stale() -> None:
    clock = FreshnessClock()
    assert clock.state(NOW) == "unknown"
    clock.accept(_check(_stamp()))
    assert clock.state(NOW + LIFETIME - timedelta(seconds=1)) == "fresh"
    assert clock.state(NOW + LIFETIME) == "stale"
    clock.accept(_check(_stamp(at=NOW + LIFETIME), now=NOW + LIFETIME))
    assert clock.state(NOW + LIFETIME) == "fresh"


def _detail(signed, **kw) -> str:
    with pytest.raises(TimestampRejected) as info:
        _check(signed, **kw)
    return info.value.detail


def test_each_refusal_names_what_it_refused() -> None:
    # A bus's log line must say what was wrong, not just the code (found by mutation testing).
    stranger = _stamp(key=1)
    assert stranger.key_id in _detail(stranger)
    assert "tram-30m" in _detail(_stamp(), vehicle_class="tram-30m")
    assert (NOW + LIFETIME).isoformat() in _detail(_stamp(), now=NOW + LIFETIME)
    later = NOW + timedelta(minutes=1)
    detail = _detail(_stamp(), last_issued=later)
    assert NOW.isoformat() in detail and later.isoformat() in detail
    other = make_release("1.2", 12, created=NOW - timedelta(days=1), lifetime=timedelta(days=30))
    stamp = _stamp(other[0].manifest)
    detail = _detail(stamp)
    assert "release 12" in detail and "release 11" in detail
    assert stamp.timestamp.manifest_sha256[:12] + "…" in detail


def test_the_clock_keeps_the_newest_issue_time_and_the_latest_expiry() -> None:
    clock = FreshnessClock()
    clock.accept(_check(_stamp()))
    assert clock.last_issued == NOW  # what the next statement's rollback check compares to
    short = sign_timestamp(
        MANIFEST, signing_key(0), now=NOW + timedelta(minutes=1), lifetime=timedelta(minutes=2)
    )
    clock.accept(_check(short, now=NOW + timedelta(minutes=1)))
    assert clock.last_issued == NOW + timedelta(minutes=1)
    assert clock.fresh_until == NOW + LIFETIME  # a shorter-lived later statement does not cut it
