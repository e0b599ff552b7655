"""The release publisher over real Zenoh on loopback: a promoted tiny checkpoint is packed,
signed with the release key, announced and served; the edge agent's updater verifies and
installs it; a redelivered publish re-announces without re-signing; a restarted publisher
serves the latest release again; a wrong artifact or a missing key is refused."""

from __future__ import annotations

import hashlib
from datetime import timedelta
from pathlib import Path

import pytest
from link_testing import BASE_POLICY, wait_for

from dtccl.protocol.artifact import pack_checkpoint
from dtccl.protocol.link import ZenohLink
from dtccl.protocol.manifest import (
    generate_keypair,
    load_private_key,
    load_trusted_keys,
    utc_now,
)
from services.gate.publish import PublishError, ReleasePublisher, ReleaseSettings

pytestmark = pytest.mark.timeout(60)
VEHICLE_CLASS = "ebus-12m"


@pytest.fixture
def keys(tmp_path):
    return generate_keypair(tmp_path / "keys", "release")


def _link(router) -> ZenohLink:
    link = ZenohLink.connect([router.endpoint])
    assert link.wait_connected(20)
    return link


def _promoted(tmp_path, registry_version: int = 1):
    """A registered, promoted version whose artifact is the packed tiny checkpoint."""
    from services.registry import Registry, upgrade_database

    url = f"sqlite:///{tmp_path / 'registry.db'}"
    upgrade_database(url)
    reg = Registry(url)
    artifact = tmp_path / "artifact.tar"
    artifact.write_bytes(pack_checkpoint(BASE_POLICY))
    for _ in range(registry_version):
        v = reg.register_model_version(
            model_name="planner",
            artifact_sha256=hashlib.sha256(artifact.read_bytes()).hexdigest(),
            config={},
            metrics={},
        )
    reg.promote("planner", v.version, actor="gate", reason="promoted")
    return reg, reg.get_model_version("planner", v.version), artifact


def _updater(link, tmp_path, public_key: Path):
    from edge_agent.models import ModelStore
    from edge_agent.updater import Updater

    store = ModelStore(tmp_path / "bus-models", "planner", BASE_POLICY)
    updater = Updater(
        link, store, bus_id="bus-07", vehicle_class=VEHICLE_CLASS,
        trusted_keys=load_trusted_keys([public_key]), max_bytes=64 << 20, fetch_timeout_s=5.0,
    )  # fmt: skip
    return store, updater


def test_a_promoted_version_is_signed_announced_and_installed_by_a_bus(
    router, tmp_path, keys
) -> None:
    private, public = keys
    reg, version, artifact = _promoted(tmp_path)
    settings = ReleaseSettings(release_key=private, data_dir=tmp_path, vehicle_class=VEHICLE_CLASS)
    with _link(router) as cloud, _link(router) as bus:
        store, updater = _updater(bus, tmp_path, public)
        publisher = ReleasePublisher.from_settings(settings, cloud)
        try:
            a = publisher.publish(version, artifact)  # announced to the subscribed bus
            m = a.release.manifest
            assert (m.model, m.version, m.release_counter, m.vehicle_class) == (
                "planner", "1", 1, VEHICLE_CLASS,
            )  # fmt: skip
            assert m.sha256 == version.artifact_sha256
            assert wait_for(lambda: (updater.process(), updater.staged)[1] is not None)
            assert updater.swap(lambda p: f"policy:{Path(p).name}") is not None
            assert store.state.current.release.version == "1"
            assert [r.outcome for r in updater.reports] == ["installed"]
            # installed: the files are the checkpoint's
            installed = Path(store.state.current.path)
            assert (installed / "model.safetensors").read_bytes() == (
                BASE_POLICY / "model.safetensors"
            ).read_bytes()
            # a redelivered gate task: same signed manifest, announced again, ignored by the bus
            again = publisher.publish(version, artifact)
            assert again.release == a.release
            updater.process()
            assert [r.outcome for r in updater.reports] == ["installed"]
        finally:
            publisher.close()
            updater.close()
        release = tmp_path / "releases" / "planner" / "1"
        assert (release / "artifact.tar").read_bytes() == artifact.read_bytes()
        # a restarted gate serves the latest release to a bus that asks on start
        restarted = ReleasePublisher.from_settings(settings, cloud)
        try:
            _, late = _updater(bus, tmp_path / "late-bus", public)
            assert wait_for(lambda: (late.process(), late.staged)[1] is not None)
            assert late.staged.manifest == a.release.manifest
        finally:
            restarted.close()
            late.close()
    reg.dispose()


def test_a_checkpoint_directory_is_packed_and_a_foreign_artifact_refused(
    router, tmp_path, keys
) -> None:
    private, _ = keys
    reg, version, _ = _promoted(tmp_path)
    with _link(router) as cloud:
        publisher = ReleasePublisher(
            cloud, load_private_key(private), tmp_path / "releases",
            vehicle_class=VEHICLE_CLASS, lifetime=timedelta(days=1), model="base-policy",
        )  # fmt: skip
        try:
            a = publisher.publish(version, BASE_POLICY)  # a directory: packed, same bytes
            assert a.release.manifest.model == "base-policy"  # the buses' model name
            other = tmp_path / "other.tar"
            other.write_bytes(b"x" * 100)
            v2 = reg.register_model_version(
                model_name="planner", artifact_sha256="d" * 64, config={}, metrics={}
            )
            with pytest.raises(PublishError, match="is not the registered"):
                publisher.publish(v2, other)
            assert not (tmp_path / "releases" / "base-policy" / "2").exists()
            v3 = reg.register_model_version(
                model_name="planner", artifact_sha256=version.artifact_sha256, config={},
                metrics={},
            )  # fmt: skip
            publisher.publish(v3, BASE_POLICY)
            publisher.publish(version, BASE_POLICY)  # v1 redelivered: served, not "latest"
            assert publisher.models.latest.release.manifest.version == "3"
        finally:
            publisher.close()
    reg.dispose()


def test_no_release_key_no_publisher(tmp_path, monkeypatch) -> None:
    from dtccl.protocol.link import MemoryHub

    monkeypatch.delenv("DTCCL_RELEASE_KEY", raising=False)
    with pytest.raises(ValueError, match="DTCCL_RELEASE_KEY is not set"):
        ReleasePublisher.from_settings(ReleaseSettings(data_dir=tmp_path), MemoryHub().link())


def test_the_worker_hook_opens_its_session_on_first_publish(router, tmp_path, keys) -> None:
    from dtccl.protocol.keys import announce_key, artifact_key
    from dtccl.protocol.messages import ModelAnnouncement, decode
    from services.gate.publish import ZenohReleasePublisher

    private, _ = keys
    reg, version, artifact = _promoted(tmp_path)
    hook = ZenohReleasePublisher(
        ReleaseSettings(release_key=private, data_dir=tmp_path, zenoh_connect=[router.endpoint])
    )
    got: list[ModelAnnouncement] = []
    try:
        with _link(router) as bus:
            bus.subscribe(announce_key(VEHICLE_CLASS), lambda s: got.append(
                decode(ModelAnnouncement, s.payload)))  # fmt: skip
            assert hook._link is None  # nothing opened before the first promotion
            assert wait_for(lambda: (hook.publish(version, artifact), got)[1] != [], 10)
            assert got[0].release.manifest.version == "1"
            m = got[0].release.manifest
            pieces = [
                bus.query(artifact_key(VEHICLE_CLASS, m.model, m.version, i))[0].payload
                for i in range(len(m.chunks))
            ]
            assert b"".join(pieces) == artifact.read_bytes()
    finally:
        hook.close()
        reg.dispose()


def test_a_rotated_release_key_signs_what_a_bus_pinning_the_root_installs(router, tmp_path) -> None:
    """End to end over Zenoh: the bus pins the root key and was given the old release key;
    the gate signs with a new key and attaches list 2 (DTCCL_RELEASE_KEYS: new key in, old
    key revoked); the bus takes the list first, installs the release, keeps the list."""
    from dtccl.protocol.keyring import sign_key_list
    from edge_agent.models import ModelStore
    from edge_agent.updater import Updater
    from services.gate.publish import ZenohReleasePublisher

    folder = tmp_path / "keys"
    (root, root_pub), (_, old_pub), (new, new_pub) = (
        generate_keypair(folder, name) for name in ("root", "old", "new")
    )
    listed = sign_key_list(
        [load_trusted_keys([new_pub]).popitem()[1]], load_private_key(root),
        version=2, now=utc_now(),
    )  # fmt: skip
    keys_file = tmp_path / "release-keys.json"
    keys_file.write_text(listed.model_dump_json())
    reg, version, artifact = _promoted(tmp_path)
    settings = ReleaseSettings(
        release_key=new, release_keys=keys_file, data_dir=tmp_path, vehicle_class=VEHICLE_CLASS
    )
    with _link(router) as cloud, _link(router) as bus:
        store = ModelStore(tmp_path / "bus-models", "planner", BASE_POLICY)
        updater = Updater(
            bus, store, bus_id="bus-07", vehicle_class=VEHICLE_CLASS,
            trusted_keys=load_trusted_keys([old_pub]), root_keys=load_trusted_keys([root_pub]),
            max_bytes=64 << 20, fetch_timeout_s=5.0,
        )  # fmt: skip
        publisher = ReleasePublisher.from_settings(settings, cloud)
        try:
            a = publisher.publish(version, artifact)
            assert a.release_keys is None  # the list travels on the wire, stamped per send
            assert wait_for(lambda: (updater.process(), updater.staged)[1] is not None)
            assert updater.swap(lambda p: f"policy:{Path(p).name}") is not None
            assert store.state.current.release.version == "1"
            assert updater.key_list.version == 2
            assert set(updater.trusted_keys) == set(load_trusted_keys([new_pub]))
            assert updater.counters["timestamps"] >= 1  # signed by the new key, taken
            kept = store.load_release_keys()
            assert kept == listed
        finally:
            publisher.close()
            updater.close()
    reg.dispose()
    # the gate refuses to start with a list that does not name its release key
    old_key = folder / "old.key"
    wrong = settings.model_copy(update={"release_key": old_key})
    with pytest.raises(ValueError, match="does not list the release key"):
        ZenohReleasePublisher(wrong)
