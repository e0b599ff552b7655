"""The OTA acceptance rules at their exact bounds: the moment of expiry, the byte limit, the
artifact's length in both directions, the version and counter one step either side. Only
``check_manifest`` / ``check_artifact``'s public behaviour (the reason a release is refused)
is asserted, so these hold whatever the functions do inside."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from link_testing import MODEL, VEHICLE_CLASS, make_release, trusted

from dtccl.protocol.release import (
    Installed,
    Reason,
    ReleaseRejected,
    check_artifact,
    check_chunk,
    check_manifest,
)

# Whole seconds: manifests keep times to the second, so ``expires`` is exactly CREATED + 1 day.
CREATED = datetime(2026, 12, 1, 8, 0, 0, tzinfo=UTC)
EXPIRES = CREATED + timedelta(days=1)
INSTALLED = Installed(MODEL, "1.0", 10)


def _check(signed, *, now=CREATED + timedelta(hours=1), max_bytes=64 << 20, installed=INSTALLED):
    return check_manifest(
        signed,
        trusted_keys=trusted(0),
        installed=installed,
        vehicle_class=VEHICLE_CLASS,
        now=now,
        max_bytes=max_bytes,
    )


def _refusal(fn, *args, **kw) -> Reason:
    with pytest.raises(ReleaseRejected) as info:
        fn(*args, **kw)
    return info.value.reason


def test_a_manifest_is_expired_from_the_second_it_expires() -> None:
    signed, _ = make_release("1.1", 11, created=CREATED)
    assert signed.manifest.expires == EXPIRES
    assert _check(signed, now=EXPIRES - timedelta(microseconds=1)).version == "1.1"
    assert _refusal(_check, signed, now=EXPIRES) == Reason.EXPIRED
    assert _refusal(_check, signed, now=EXPIRES + timedelta(seconds=1)) == Reason.EXPIRED


def test_an_artifact_of_exactly_the_limit_may_be_fetched() -> None:
    signed, data = make_release("1.1", 11, created=CREATED)
    n = len(data)
    assert _check(signed, max_bytes=n).length == n
    assert _refusal(_check, signed, max_bytes=n - 1) == Reason.TOO_LARGE


@pytest.mark.parametrize("cut", [1, 512])
def test_a_short_artifact_is_refused_for_its_length(cut: int) -> None:
    # A truncated download (the manifest's sha256 would not match either: length is first).
    signed, data = make_release("1.1", 11, created=CREATED)
    m = _check(signed)
    assert _refusal(check_artifact, data[:-cut], m) == Reason.WRONG_LENGTH
    assert _refusal(check_artifact, b"", m) == Reason.WRONG_LENGTH


def test_a_long_artifact_is_refused_for_its_length_and_the_exact_one_passes() -> None:
    signed, data = make_release("1.1", 11, created=CREATED)
    m = _check(signed)
    assert _refusal(check_artifact, data + b"\0", m) == Reason.WRONG_LENGTH
    check_artifact(data, m)  # exactly the manifest's bytes: accepted
    # Same length, one bit different: the hash refuses it.
    assert _refusal(check_artifact, data[:-1] + bytes([data[-1] ^ 0x80]), m) == Reason.WRONG_HASH


@pytest.mark.parametrize(
    ("version", "counter", "reason"),
    [
        ("1.0.1", 11, None),  # the smallest newer version, the next counter
        ("1.0.0.0", 11, Reason.VERSION_NOT_NEWER),  # the same version, spelled longer
        ("0.99", 11, Reason.VERSION_NOT_NEWER),
        ("1.1", 10, Reason.RELEASE_COUNTER_NOT_NEWER),  # the installed counter again
        ("1.1", 9, Reason.RELEASE_COUNTER_NOT_NEWER),
    ],
)
def test_version_and_counter_must_both_rise(version: str, counter: int, reason) -> None:
    signed, _ = make_release(version, counter, created=CREATED)
    if reason is None:
        assert _check(signed).release_counter == counter
    else:
        assert _refusal(_check, signed) == reason


def test_the_shipped_base_policy_accepts_the_first_release() -> None:
    # A bus on the base policy reports version "0", counter 0: release 1 / counter 1 is newer.
    signed, _ = make_release("1", 1, created=CREATED)
    assert _check(signed, installed=Installed(MODEL)).version == "1"


def test_the_documented_order_decides_which_refusal_is_reported() -> None:
    # Wrong class and expired: the class (rule 2) is reported before expiry (rule 3); an
    # expired replay of an older version reports expiry (3) before the version (4); an
    # oversized older release reports the version (4) before the size (5).
    other_class, _ = make_release("1.1", 11, created=CREATED, vehicle_class="tram-30m")
    assert _refusal(_check, other_class, now=EXPIRES) == Reason.WRONG_VEHICLE_CLASS
    old, _ = make_release("0.9", 9, created=CREATED)
    assert _refusal(_check, old, now=EXPIRES) == Reason.EXPIRED
    assert _refusal(_check, old, max_bytes=1) == Reason.VERSION_NOT_NEWER


def _rejection(fn, *args, **kw) -> ReleaseRejected:
    with pytest.raises(ReleaseRejected) as info:
        fn(*args, **kw)
    e = info.value
    assert str(e) == f"{e.reason.value}: {e.detail}"  # the code, then the sentence
    return e


def test_each_refusal_names_the_values_it_refused() -> None:
    # A bus's log line must say what was wrong, not just the code (found by mutation testing).
    mk = {"created": CREATED}
    cases = [
        (make_release("1.1", 11, vehicle_class="tram-30m", **mk)[0], {}, ["tram-30m", "ebus-12m"]),
        (make_release("1.1", 11, model="other-policy", **mk)[0], {}, ["other-policy", MODEL]),
        (make_release("1.1", 11, **mk)[0], {"now": EXPIRES}, [EXPIRES.isoformat()]),
        (make_release("0.9", 11, **mk)[0], {}, ["0.9", "1.0"]),
        (make_release("1.1", 10, **mk)[0], {}, ["counter 10", "10"]),
        (make_release("1.1", 11, **mk)[0], {"max_bytes": 100}, ["limit of 100"]),
    ]
    for signed, kw, words in cases:
        e = _rejection(_check, signed, **kw)
        assert all(w in e.detail for w in words), (e.reason, e.detail, words)
    signed, data = make_release("1.1", 11, **mk)
    m = _check(signed)
    e = _rejection(check_artifact, data[:-1], m)
    assert f"{len(data) - 1} bytes" in e.detail and str(len(data)) in e.detail
    e = _rejection(check_artifact, data[:-1] + bytes([data[-1] ^ 1]), m)
    assert m.sha256 in e.detail


def test_a_signature_refusal_says_why() -> None:
    signed, _ = make_release("1.1", 11, created=CREATED, key=1)  # a key the bus does not pin
    e = _rejection(_check, signed)
    assert e.reason == Reason.UNKNOWN_KEY and signed.key_id in e.detail


def test_each_piece_is_judged_on_its_exact_length_then_its_own_hash() -> None:
    # The updater takes a reply only if check_chunk passes it (edge_agent/updater.py).
    signed, data = make_release("1.1", 11, created=CREATED)
    m = _check(signed)
    size = m.chunk_bytes
    pieces = [data[i : i + size] for i in range(0, len(data), size)]
    assert len(pieces) == len(m.chunks) >= 2 and len(pieces[-1]) < size  # the last is short
    for i, piece in enumerate(pieces):
        check_chunk(piece, m, i)  # exactly the manifest's piece: accepted
        assert m.chunk_length(i) == len(piece)
        for wrong in (piece[:-1], piece + b"\0"):
            e = _rejection(check_chunk, wrong, m, i)
            assert e.reason == Reason.WRONG_LENGTH
            assert e.detail == f"chunk {i} has {len(wrong)} bytes, the manifest says {len(piece)}"
        flipped = piece[:-1] + bytes([piece[-1] ^ 1])
        e = _rejection(check_chunk, flipped, m, i)
        assert (
            e.reason == Reason.WRONG_HASH and m.chunks[i] in e.detail and f"chunk {i}" in e.detail
        )
    e = _rejection(check_chunk, pieces[1], m, 0)  # a right piece for the wrong index
    assert e.reason == Reason.WRONG_LENGTH
    with pytest.raises(IndexError):
        m.chunk_length(len(m.chunks))
