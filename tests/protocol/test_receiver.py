"""The reference clip receiver: validate, store once, ack; bad input counted, never fatal."""

from __future__ import annotations

import pytest
from link_testing import sha, wait_for, write_clips

from dtccl.protocol.keys import ack_key, acks_of, clip_key
from dtccl.protocol.link import MemoryHub, Sample, ZenohLink
from dtccl.protocol.messages import CLIP_ENCODING, ClipAck, ClipHeader, decode, encode
from dtccl.protocol.receiver import ClipReceiver, FileClipStore, MemoryClipStore


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    (path,) = write_clips(tmp_path_factory.mktemp("clips"), "bus-001", 1)
    return path.read_bytes()


def _send(link, bus: str, key_id: str, data: bytes, **header) -> None:
    h = ClipHeader(bus_id=bus, clip_id=key_id, sha256=sha(data), length=len(data))
    h = h.model_copy(update=header)
    link.put(clip_key(bus, key_id), data, attachment=encode(h), encoding=CLIP_ENCODING, block=True)


def _acks(link, bus: str) -> list[ClipAck]:
    got: list[ClipAck] = []
    link.subscribe(acks_of(bus), lambda s: got.append(decode(ClipAck, s.payload)))
    return got


def test_a_clip_is_validated_stored_once_and_acked(tmp_path, clip) -> None:
    hub = MemoryHub()
    cloud, bus = hub.link(), hub.link()
    store = FileClipStore(tmp_path / "store")
    receiver = ClipReceiver(cloud, store)
    acks = _acks(bus, "bus-001")
    _send(bus, "bus-001", "bus-001-c00000", clip)
    _send(bus, "bus-001", "bus-001-c00000", clip, attempt=2)  # a resend: acked again
    assert [(a.clip_id, a.status) for a in acks] == [
        ("bus-001-c00000", "stored"),
        ("bus-001-c00000", "duplicate"),
    ]
    assert acks[0].sha256 == sha(clip)
    assert store.path("bus-001", "bus-001-c00000").read_bytes() == clip
    assert receiver.counters == {"received": 2, "stored": 1, "duplicate": 1}
    assert not list((tmp_path / "store").rglob("*.tmp"))


def test_bad_clips_are_rejected_with_a_reason(tmp_path, clip) -> None:
    hub = MemoryHub()
    cloud, bus = hub.link(), hub.link()
    ClipReceiver(cloud, FileClipStore(tmp_path / "store"))
    acks = _acks(bus, "bus-001")
    _send(bus, "bus-001", "bus-001-c00000", clip, length=len(clip) + 1)  # damaged: retry
    _send(bus, "bus-001", "bus-001-c00000", clip, sha256="0" * 64)  # damaged: retry
    _send(bus, "bus-001", "bus-001-c00001", b"not an mcap file")  # invalid: no retry
    _send(bus, "bus-001", "bus-001-other", clip)  # the file says bus-001-c00000
    _send(bus, "bus-001", "bus-001-c00002", clip, clip_id="bus-001-c00009")  # header != key
    got = [(a.status, a.retry) for a in acks]
    assert got == [("rejected", True)] * 2 + [("rejected", False)] * 3
    assert "header says" in acks[0].reason and "sha256" in acks[1].reason
    assert "invalid clip file" in acks[2].reason
    assert "the key says bus-001/bus-001-other" in acks[3].reason
    assert "header names" in acks[4].reason
    # each echoes the sha256 its header claimed: the bus acts only on that
    assert [a.sha256 for a in acks] == [sha(clip), "0" * 64, sha(b"not an mcap file")] + [
        sha(clip)
    ] * 2
    assert not list((tmp_path / "store").rglob("*.mcap"))


@pytest.mark.parametrize(
    ("key", "attachment"),
    [
        ("dtccl/fleet/bus-001/clips/c1", None),  # no header
        ("dtccl/fleet/bus-001/clips/c1", b"{garbage"),
        ("dtccl/fleet/bus-001/clips/c1", b'{"protocol": 7}'),
    ],
)
def test_unreadable_headers_are_counted_and_answered_without_a_sha256(key, attachment) -> None:
    """The bus learns why (the reason), but an ack without a sha256 cannot make it delete
    anything (docs/PROTOCOL.md, "Acks"); nothing is stored."""
    hub = MemoryHub()
    cloud, bus = hub.link(), hub.link()
    store = MemoryClipStore()
    receiver = ClipReceiver(cloud, store)
    acks = _acks(bus, "bus-001")
    bus.put(key, b"x", attachment=attachment)
    assert receiver.counters["malformed"] == 1 and receiver.counters["rejected"] == 0
    (ack,) = acks
    assert ack.status == "rejected" and ack.sha256 is None and not ack.retry
    assert ack.reason.startswith("malformed clip header: ClipHeader:")
    assert store.clips == {} and cloud.callback_errors == 0


def test_a_bad_key_is_counted_too() -> None:
    hub = MemoryHub()
    receiver = ClipReceiver(hub.link(), MemoryClipStore(), key="dtccl/fleet/**")
    hub.link().put("dtccl/fleet/bus-001/clips/bad*id", b"x")
    hub.link().put("dtccl/fleet/bus-001/status", b"x")
    assert receiver.counters["malformed"] == 2


@pytest.mark.timeout(60)
def test_over_real_zenoh(router, tmp_path, clip) -> None:
    with ZenohLink.connect([router.endpoint]) as cloud, ZenohLink.connect([router.endpoint]) as bus:
        store = MemoryClipStore()
        receiver = ClipReceiver(cloud, store)
        got: list[Sample] = []
        bus.subscribe(acks_of("bus-001"), got.append)
        assert cloud.wait_connected(10) and bus.wait_connected(10)

        def sent() -> bool:
            _send(bus, "bus-001", "bus-001-c00000", clip)
            return wait_for(lambda: bool(got), 0.5)

        assert wait_for(sent, 20.0, 0.0)
        ack = decode(ClipAck, got[0].payload)
        assert got[0].key == ack_key("bus-001", "bus-001-c00000")
        assert ack.status in ("stored", "duplicate")
        assert store.clips[("bus-001", "bus-001-c00000")][1] == clip
        assert receiver.counters["stored"] == 1


def test_a_receiver_with_workers_handles_clips_off_the_callback_thread(clip) -> None:
    hub = MemoryHub()
    cloud, bus = hub.link(), hub.link()
    store = MemoryClipStore()
    receiver = ClipReceiver(cloud, store, workers=2)
    acks = _acks(bus, "bus-001")
    for i in range(20):
        _send(bus, "bus-001", f"bus-001-c{i:05d}", clip)
    assert wait_for(lambda: len(acks) == 20, 20.0)
    receiver.close()
    assert receiver.counters["stored"] == 20 and len(store.clips) == 20
