"""Release keys rotated and revoked under a pinned root key (``dtccl.protocol.keyring``), as a
bus's updater sees them on its link: the root-signed list every announcement carries is
checked before the manifest and the statement; a newer one replaces the release keys and is
kept in the models dir, so an older one is refused after a restart too."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import pytest
from link_testing import (
    BASE_POLICY,
    MODEL,
    ROOT,
    VEHICLE_CLASS,
    key_list,
    make_release,
    signing_key,
    trusted,
    wait_for,
)

from dtccl.protocol.link import MemoryHub, ZenohLink
from dtccl.protocol.publisher import ModelPublisher
from dtccl.protocol.router import InProcessRouter
from dtccl.protocol.timestamp import sign_timestamp
from edge_agent.models import ModelStore
from edge_agent.updater import Updater


def _updater(link, root: Path, **kw) -> Updater:
    args = {
        "bus_id": "bus-001",
        "vehicle_class": VEHICLE_CLASS,
        "trusted_keys": trusted(0),  # DTCCL_TRUSTED_KEYS: the keys until the first list
        "root_keys": trusted(ROOT),  # DTCCL_ROOT_KEYS
        "max_bytes": 64 << 20,
        "fetch_timeout_s": 5.0,
    }
    return Updater(link, ModelStore(root, MODEL, BASE_POLICY), **(args | kw))


def _loads(path: Path) -> str:
    return f"policy at {path.name}"


def _outcomes(u: Updater) -> list[tuple[str, str, str]]:
    return [(r.outcome, r.reason, r.version) for r in u.reports]


def test_rotate_then_revoke_and_refuse_an_older_list_after_a_restart(tmp_path) -> None:
    hub = MemoryHub()
    signer = [0]  # the gate's current release key (it signs the "latest" statements too)
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS, timestamper=lambda m: sign_timestamp(
        m, signing_key(signer[0]), now=datetime.now(UTC)))  # fmt: skip
    u = _updater(hub.link(), tmp_path)
    pub.key_list = key_list(1, 0)
    pub.publish(*make_release("1.1", 11, key=0))
    u.process()
    assert u.swap(_loads) == "policy at base-policy-1.1"
    assert u.key_list.version == 1 and u.counters["key_lists"] == 1

    # rotation: list 2 adds key 1 and revokes key 0; the gate signs with key 1 from now on
    pub.key_list, signer[0] = key_list(2, 1), 1
    pub.publish(*make_release("1.2", 12, key=1))
    u.process()
    assert u.swap(_loads) == "policy at base-policy-1.2"
    assert set(u.trusted_keys) == set(trusted(1)) and u.counters["key_lists"] == 2
    # the statements were signed by key 0, then by key 1: each checked with the keys then held
    assert u.counters["timestamps"] >= 2 and u.counters["timestamps_refused"] == 0
    kept = (tmp_path / "release-keys.json").read_text()
    assert '"version":2' in kept

    # the revoked key's release is refused, and so is a replay of the old list with it
    pub.publish(*make_release("1.3", 13, key=0))
    u.process()
    pub.key_list = key_list(1, 0)
    pub.publish(*make_release("1.4", 14, key=0))
    u.process()
    assert _outcomes(u)[-2:] == [
        ("rejected", "unknown_key", "1.3"),
        ("rejected", "unknown_key", "1.4"),
    ]
    assert u.counters["key_lists_refused"] == 1 and u.key_list.version == 2

    # a restart: the kept list 2 is the release keys again, not DTCCL_TRUSTED_KEYS (key 0)
    u.close()
    u2 = _updater(hub.link(), tmp_path)
    assert u2.key_list.version == 2 and set(u2.trusted_keys) == set(trusted(1))
    pub.publish(*make_release("1.5", 15, key=0))  # still with the replayed list 1
    u2.process()
    assert _outcomes(u2) == [("rejected", "unknown_key", "1.5")]
    assert u2.counters["key_lists_refused"] == 1
    pub.key_list = key_list(2, 1)
    pub.publish(*make_release("1.6", 16, key=1))
    u2.process()
    assert u2.swap(_loads) == "policy at base-policy-1.6"
    assert u2.counters["key_lists"] == 0  # list 2 again: held already, nothing to take


def test_a_list_signed_by_a_release_key_is_refused(tmp_path) -> None:
    """Whoever holds a release key (0, trusted) cannot make itself or others release keys:
    only the pinned root signs lists."""
    hub = MemoryHub()
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS, key_list=key_list(5, 0, 2, root=0))
    u = _updater(hub.link(), tmp_path)
    pub.publish(*make_release("1.1", 11, key=2))
    u.process()
    assert u.counters["key_lists_refused"] == 1 and u.key_list is None
    assert _outcomes(u) == [("rejected", "unknown_key", "1.1")]
    assert not (tmp_path / "release-keys.json").exists()


def test_a_release_refused_for_its_key_installs_once_a_list_adds_the_key(tmp_path) -> None:
    hub = MemoryHub()
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS)
    u = _updater(hub.link(), tmp_path)
    release = make_release("1.1", 11, key=1)
    pub.publish(*release)  # before the gate has the new list
    u.process()
    assert _outcomes(u) == [("rejected", "unknown_key", "1.1")]
    pub.key_list = key_list(1, 0, 1)
    pub.publish(*release)  # the same signed release, now with the list naming key 1
    u.process()
    assert u.swap(_loads) == "policy at base-policy-1.1"


def test_a_staged_release_of_a_revoked_key_is_never_swapped_in(tmp_path) -> None:
    hub = MemoryHub()
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS, key_list=key_list(1, 0, 1))
    u = _updater(hub.link(), tmp_path)
    release = make_release("1.1", 11, key=0)
    pub.publish(*release)
    u.process()
    assert u.staged is not None
    unpacked = u.staged.path
    assert unpacked.is_dir() and any(unpacked.iterdir())
    pub.key_list = key_list(2, 1)  # key 0 revoked before the bus reached a safe point
    pub.publish(*release)
    u.process()
    assert u.staged is None and u.swap(_loads) is None
    assert not unpacked.exists()  # the refused release's files do not stay on the bus
    assert Path(u.store.state.current.path).exists()  # the one it drives stays
    assert _outcomes(u) == [("rejected", "unknown_key", "1.1")]
    assert "revoked by key list 2" in u.reports[-1].detail
    assert u.store.state.current.release.version == "0"


def test_without_a_root_key_lists_are_ignored(tmp_path) -> None:
    """Backwards compatible: a bus with no DTCCL_ROOT_KEYS trusts DTCCL_TRUSTED_KEYS only."""
    hub = MemoryHub()
    pub = ModelPublisher(hub.link(), VEHICLE_CLASS, key_list=key_list(2, 1))  # "revokes" 0
    u = _updater(hub.link(), tmp_path, root_keys=None)
    pub.publish(*make_release("1.1", 11, key=0))
    u.process()
    assert u.swap(_loads) == "policy at base-policy-1.1"
    assert u.key_list is None and u.counters["key_lists"] == u.counters["key_lists_refused"] == 0


def test_a_damaged_kept_list_falls_back_to_the_configured_keys(tmp_path) -> None:
    (tmp_path / "release-keys.json").write_text('{"key_list": ')
    u = _updater(MemoryHub().link(), tmp_path)
    assert u.key_list is None and set(u.trusted_keys) == set(trusted(0))
    assert u.counters["key_lists_refused"] == 1


@pytest.mark.timeout(60)
def test_a_rotated_keys_release_installs_over_zenoh(tmp_path) -> None:
    """Over real Zenoh sessions on loopback: the list and the release by the key it adds
    travel in one announcement; the bus takes the list first, then installs."""
    with InProcessRouter() as r:
        cloud, bus = ZenohLink.connect([r.endpoint]), ZenohLink.connect([r.endpoint])
        assert cloud.wait_connected(20) and bus.wait_connected(20)
        pub = ModelPublisher(cloud, VEHICLE_CLASS, key_list=key_list(3, 1))  # 0 revoked
        u = _updater(bus, tmp_path)
        try:
            pub.publish(*make_release("1.1", 11, key=1))

            def staged() -> bool:
                u.process()
                return u.staged is not None

            assert wait_for(staged, 20.0)
            assert u.swap(_loads) == "policy at base-policy-1.1"
            assert u.key_list.version == 3 and set(u.trusted_keys) == set(trusted(1))
        finally:
            u.close()
            pub.close()
            bus.close()
            cloud.close()
